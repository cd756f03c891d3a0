"""MCAP recording of a run: our swarm.* JSON channels and the Foxglove view beside them.

The swarm.* channels (JSON messages with jsonschema schemas) are what ``read_recording`` reads back
(``swarm report``). Beside them, ``deploy.viewer.scene`` adds Foxglove's well-known schemas (3D
scene, frame tree ``map -> robot_<i>``, camera images, log): see that module for the topics. With
``live_port`` every message also goes to a live WebSocket viewer (``deploy.viewer.live``).

swarm.* channels (log time = the step's simulated time):
    /metadata        once: run metadata (config, map id and buildings, seed, fusion, ...)
    /link_event      one per link event, before the step it applies to
    /truth           per step: poses, labels, alive, adjacency edges, components
    /graph           per step: the communication graph (edges, components)
    /particles       at snapshot steps: robot 0's particles (<= 1000)
    /estimate        per robot with an estimate per step
    /gossip_counters per step, written LAST: it closes the step

View messages of a step come after /truth .. /estimate and before /gossip_counters.
Messages are written unchunked and the file is flushed after every step, so a killed process
leaves a file that ``read_recording`` reads up to its last whole step (a step counts once its
/gossip_counters message is read).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from deploy.runs.run_log import STATUSES, RunLog, RunLogBuilder
from deploy.step import MISSING_LABEL, StepRecord
from deploy.viewer.live import LiveView

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_IDS = {"type": "array", "items": _INT}
_POSE = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_EDGES = {"type": "array", "items": {"type": "array", "items": _INT, "minItems": 2, "maxItems": 2}}


def _schema(title: str, properties: dict, required: list[str]) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required,
    }


SCHEMAS: dict[str, dict] = {
    "/metadata": _schema("swarm.RunMetadata", {"metadata": {"type": "object"}}, ["metadata"]),
    "/link_event": _schema(
        "swarm.LinkEvent",
        {
            "step": _INT,
            "action": {"type": "string", "enum": ["cut", "restore", "partition", "heal"]},
            "pair": _IDS,
            "groups": {"type": "array", "items": _IDS},
        },
        ["step", "action"],
    ),
    "/truth": _schema(
        "swarm.Truth",
        {
            "step": _INT,
            "time_s": _NUM,
            "poses": {"type": "array", "items": _POSE},
            "labels": _IDS,
            "alive": {"type": "array", "items": {"type": "boolean"}},
            "edges": _EDGES,
            "components": {"type": "array", "items": _IDS},
        },
        ["step", "time_s", "poses", "labels", "alive", "edges", "components"],
    ),
    "/graph": _schema(
        "swarm.CommGraph",
        {
            "step": _INT,
            "n_robots": _INT,
            "edges": _EDGES,
            "components": {"type": "array", "items": _IDS},
        },
        ["step", "n_robots", "edges", "components"],
    ),
    "/particles": _schema(
        "swarm.Particles",
        {"step": _INT, "robot_id": _INT, "particles": {"type": "array", "items": _POSE}},
        ["step", "robot_id", "particles"],
    ),
    "/estimate": _schema(
        "swarm.Estimate",
        {
            "step": _INT,
            "robot_id": _INT,
            "pose": _POSE,
            "covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
            "own_label": _INT,
            "fused_label": _INT,
            "fused_owners": _IDS,
            "status": {"type": "string", "enum": list(STATUSES)},
        },
        ["step", "robot_id", "pose", "covariance", "own_label", "fused_label", "fused_owners"],
    ),
    "/gossip_counters": _schema(
        "swarm.GossipCounters",
        {"step": _INT, "counters": {"type": "object", "additionalProperties": _INT}},
        ["step", "counters"],
    ),
}


def _edges(adjacency: np.ndarray) -> list[list[int]]:
    i, j = np.nonzero(np.triu(np.asarray(adjacency, dtype=bool), k=1))
    return [[int(a), int(b)] for a, b in zip(i, j)]


class Recorder:
    """Writes a run to an MCAP file step by step (and live, with ``live_port``). Use as a context
    manager.

    ``images``: record each robot's camera frame (``write_step(..., images=...)``) as
    foxglove.RawImage. ``live_port``: serve every channel on ws://127.0.0.1:PORT (``LiveViewError``
    if it cannot).
    """

    def __init__(
        self, path: str | Path, metadata: dict, *, images: bool = True, live_port: int | None = None
    ) -> None:
        # lazy import: loads foxglove only when needed
        from deploy.viewer.scene import TOPIC_BUILDINGS, SceneEncoder, ViewChannel

        self.path = Path(path)
        self.metadata = dict(metadata)
        self.scene = SceneEncoder(self.metadata, images=images)
        self.live = None
        if live_port is not None:
            self.live = LiveView(live_port, static_topics=(TOPIC_BUILDINGS,))
        self._file = open(self.path, "wb")  # noqa: SIM115  (open for the recorder's lifetime; close())
        self._writer = Writer(self._file, compression=CompressionType.NONE, use_chunking=False)
        self._writer.start(profile="", library="swarm-localization")
        self._channels = {}
        swarm = [
            ViewChannel(topic, schema["title"], "jsonschema", json.dumps(schema).encode(), "json")
            for topic, schema in SCHEMAS.items()
        ]
        for channel in swarm + self.scene.channels:
            schema_id = self._writer.register_schema(
                name=channel.schema_name, encoding=channel.schema_encoding, data=channel.schema_data
            )
            self._channels[channel.topic] = self._writer.register_channel(
                topic=channel.topic, message_encoding=channel.message_encoding, schema_id=schema_id
            )
            if self.live is not None:
                self.live.add_channel(
                    channel.topic,
                    channel.schema_name,
                    channel.schema_encoding,
                    channel.schema_data,
                    channel.message_encoding,
                )
        self._sequence = 0
        self._closed = False
        self._write("/metadata", 0.0, {"metadata": self.metadata})
        self._static = self.scene.static_messages()
        for topic, data in self._static:
            self._write_bytes(topic, 0.0, data)
        self._file.flush()

    def _write(self, topic: str, time_s: float, payload: dict) -> None:
        self._write_bytes(
            topic, time_s, json.dumps(payload, allow_nan=False, separators=(",", ":")).encode()
        )

    def _write_bytes(self, topic: str, time_s: float, data: bytes) -> None:
        stamp_ns = int(round(time_s * 1e9))
        self._writer.add_message(
            self._channels[topic],
            log_time=stamp_ns,
            data=data,
            publish_time=stamp_ns,
            sequence=self._sequence,
        )
        self._sequence += 1
        if self.live is not None:
            self.live.log(topic, data, stamp_ns)

    def write_step(self, record: StepRecord, images: dict | None = None) -> None:
        """All channels of one step, then flush (the step is whole on disk afterwards).

        ``images``: {robot id: (H, W, 3) uint8 camera frame} of this step (left out if the recorder
        was made with ``images=False``)."""
        if self._closed:
            raise ValueError(f"{self.path}: recorder is closed")
        if self.live is not None and self.live.take_static_request():
            for topic, data in self._static:  # a viewer joined: the city again (live only)
                self.live.log(topic, data, int(round(float(record.time_s) * 1e9)))
        k, t = int(record.step), float(record.time_s)
        for event in record.link_events:
            self._write("/link_event", t, dict(event))
        edges = _edges(record.adjacency)
        components = [[int(r) for r in c] for c in record.components]
        self._write(
            "/truth",
            t,
            {
                "step": k,
                "time_s": t,
                "poses": np.asarray(record.true_poses, float).tolist(),
                "labels": np.asarray(record.true_labels).astype(int).tolist(),
                "alive": np.asarray(record.alive, bool).tolist(),
                "edges": edges,
                "components": components,
            },
        )
        self._write(
            "/graph",
            t,
            {"step": k, "n_robots": len(record.alive), "edges": edges, "components": components},
        )
        if record.particles is not None:
            self._write(
                "/particles",
                t,
                {
                    "step": k,
                    "robot_id": 0,
                    "particles": np.asarray(record.particles, float).tolist(),
                },
            )
        for i in range(len(record.alive)):
            pose = np.asarray(record.est_poses[i], float)
            if np.isnan(pose).any():
                continue
            self._write(
                "/estimate",
                t,
                {
                    "step": k,
                    "robot_id": i,
                    "pose": pose.tolist(),
                    "covariance": np.asarray(record.est_covariances[i], float).reshape(9).tolist(),
                    "own_label": int(record.own_labels[i]),
                    "fused_label": int(record.fused_labels[i]),
                    "fused_owners": [int(o) for o in record.fused_owners[i]],
                    "status": record.status[i] if record.status is not None else "tracking",
                },
            )
        for topic, data in self.scene.step_messages(record, images):
            self._write_bytes(topic, t, data)
        self._write(
            "/gossip_counters",
            t,
            {
                "step": k,
                "counters": {
                    str(key): int(value) for key, value in sorted(record.gossip_counters.items())
                },
            },
        )
        self._file.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._file.close()
            if self.live is not None:
                self.live.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_recording(path: str | Path) -> RunLog:
    """Rebuild the RunLog from an MCAP file alone; a truncated file yields its whole steps."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: recording not found")
    channels: dict[int, str] = {}
    messages: list[tuple[str, dict]] = []
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and channels.get(record.channel_id) in SCHEMAS:
                    messages.append((channels[record.channel_id], json.loads(record.data)))
        except (McapError, EOFError, ValueError, struct.error):
            pass  # truncated: keep what was read whole; partial steps are dropped below
    if not messages or messages[0][0] != "/metadata":
        raise ValueError(f"{path}: not a swarm recording (no /metadata message at the start)")
    return _assemble(messages[0][1]["metadata"], messages[1:])


def _assemble(metadata: dict, messages: list[tuple[str, dict]]) -> RunLog:
    n = int(metadata["n_robots"])
    builder = RunLogBuilder(metadata)
    pending_events: list[dict] = []
    current: StepRecord | None = None
    for topic, payload in messages:
        if topic == "/link_event":
            pending_events.append(payload)
        elif topic == "/truth":
            adjacency = np.zeros((n, n), dtype=bool)
            for i, j in payload["edges"]:
                adjacency[i, j] = adjacency[j, i] = True
            current = StepRecord(
                step=payload["step"],
                time_s=payload["time_s"],
                true_poses=np.array(payload["poses"], dtype=float).reshape(n, 3),
                true_labels=np.array(payload["labels"], dtype=np.int64),
                alive=np.array(payload["alive"], dtype=bool),
                adjacency=adjacency,
                components=payload["components"],
                est_poses=np.full((n, 3), np.nan),
                est_covariances=np.full((n, 3, 3), np.nan),
                own_labels=np.full(n, MISSING_LABEL, dtype=np.int64),
                fused_labels=np.full(n, MISSING_LABEL, dtype=np.int64),
                fused_owners=[[] for _ in range(n)],
                link_events=pending_events,
                status=[""] * n,
            )
            pending_events = []
        elif current is None:
            continue
        elif topic == "/particles":
            current.particles = np.array(payload["particles"], dtype=float).reshape(-1, 3)
        elif topic == "/estimate":
            i = payload["robot_id"]
            current.est_poses[i] = payload["pose"]
            current.est_covariances[i] = np.array(payload["covariance"], dtype=float).reshape(3, 3)
            current.own_labels[i] = payload["own_label"]
            current.fused_labels[i] = payload["fused_label"]
            current.fused_owners[i] = payload["fused_owners"]
            current.status[i] = payload.get("status", "tracking")
        elif topic == "/gossip_counters":
            current.gossip_counters = payload["counters"]
            builder.add(current)  # the step is whole
            current = None
    return builder.build()
