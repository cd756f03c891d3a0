"""A run's steps as Foxglove messages (well-known schemas, protobuf encoding, from foxglove-sdk).

One frame tree, ENU, SI units: ``map`` (the city's metric frame, x east, y north, z up) ->
``robot_<i>`` (robot i's TRUE pose, from the world: only the recorder and the viewer see it).

Topics (``SceneEncoder.channels``; log time = the step's simulated time):
    /scene/buildings    foxglove.SceneUpdate     once (static): extruded footprints in the landmark
                                                 colours, labelled "<id> <name>"; robot bodies
                                                 (frame-locked to robot_<i>)
    /tf                 foxglove.FrameTransforms per step: map -> robot_<i> (ground truth)
    /robot_<i>/estimate foxglove.PoseInFrame     per step and robot with an estimate (frame map)
    /scene/estimates    foxglove.SceneUpdate     per step: estimate arrows, truth (solid) and
                                                 estimate trails of the last TRAIL_STEPS steps,
                                                 one colour per robot
    /scene/covariance   foxglove.SceneUpdate     per step: 2-D 95 % ellipse of each estimate's
                                                 xy covariance
    /scene/comm_graph   foxglove.SceneUpdate     per step: the communication graph G(k) as lines
    /robot_0/particles  foxglove.PointCloud      at the run's particle snapshot steps (x, y, z, yaw)
    /robot_<i>/image    foxglove.RawImage        per step and alive robot: its camera frame
                                                 (rgb8); optional
    /log                foxglove.Log             link events, graph splits/merges, robot status
                                                 changes
    /position_error     swarm.PositionErrors     per step: ||estimate - truth|| per robot [m]
                                                 (JSON, for plots)

Each per-step SceneUpdate first deletes every entity of its topic, then sends the step's entities,
so a viewer shows exactly the current step (also after seeking).
"""

from __future__ import annotations

import itertools
import json
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    PointCloud,
    Pose,
    PoseInFrame,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from deploy.step import StepRecord
from deploy.viewer.colours import robot_colour_rgb

FRAME_MAP = "map"
PARTICLE_ROBOT = 0  # the robot whose particles the run snapshots (deploy.runs.run_log)
TRAIL_STEPS = 30  # trail length in the 3D scene [steps]
ELLIPSE_CHI2_95 = 5.991  # chi-square 95 % quantile, 2 degrees of freedom
ELLIPSE_POINTS = 24
DEFAULT_BUILDING_HEIGHT_M = 10.0  # recordings whose metadata has no building heights
DEFAULT_BUILDING_RGB = (170, 170, 170)
ROBOT_BODY_M = (0.8, 0.5, 0.4)  # length, width, height of the box drawn for a robot [m]

TOPIC_BUILDINGS = "/scene/buildings"
TOPIC_TF = "/tf"
TOPIC_ESTIMATES_SCENE = "/scene/estimates"
TOPIC_COVARIANCE = "/scene/covariance"
TOPIC_GRAPH = "/scene/comm_graph"
TOPIC_PARTICLES = f"/robot_{PARTICLE_ROBOT}/particles"
TOPIC_LOG = "/log"
TOPIC_POSITION_ERROR = "/position_error"

POSITION_ERROR_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "swarm.PositionErrors",
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "time_s": {"type": "number"},
        "errors_m": {"type": "array", "items": {"type": ["number", "null"]}},
    },
    "required": ["step", "time_s", "errors_m"],
}


def robot_frame(robot_id: int) -> str:
    return f"robot_{int(robot_id)}"


def estimate_topic(robot_id: int) -> str:
    return f"/robot_{int(robot_id)}/estimate"


def image_topic(robot_id: int) -> str:
    return f"/robot_{int(robot_id)}/image"


def robot_status(record: StepRecord, robot_id: int) -> str:
    """What the view logs as robot i's status at this step (a change is one /log line).

    "removed", "no_estimate", else the estimate's own status (global | tracking | lost) where the
    StepRecord carries one (``StepRecord.status``, a list per robot: issue 8), else "estimating"."""
    if not record.alive[robot_id]:
        return "removed"
    if np.isnan(np.asarray(record.est_poses[robot_id], dtype=float)).any():
        return "no_estimate"
    statuses = getattr(record, "status", None)  # the field arrives with issue 8's estimate status
    return statuses[robot_id] if statuses is not None and statuses[robot_id] else "estimating"


@dataclass(frozen=True)
class ViewChannel:
    """One channel of the view: its topic, schema and message encoding (MCAP and WebSocket
    alike)."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


def _protobuf_channel(topic: str, message_type) -> ViewChannel:
    schema = message_type.get_schema()
    return ViewChannel(topic, schema.name, schema.encoding, bytes(schema.data), "protobuf")


def _stamp(time_s: float) -> Timestamp:
    ns = int(round(time_s * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _yaw_quaternion(yaw_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw_rad), w=math.cos(0.5 * yaw_rad))


def _pose(x: float, y: float, z: float = 0.0, yaw_rad: float = 0.0) -> Pose:
    return Pose(
        position=Vector3(x=float(x), y=float(y), z=float(z)),
        orientation=_yaw_quaternion(float(yaw_rad)),
    )


def _colour(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def _points(xyz: np.ndarray) -> list[Point3]:
    return [Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in np.asarray(xyz, dtype=float)]


def _points_xy(xy: np.ndarray) -> list[Point3]:
    """Points at z = 0 (protobuf leaves zeros out: the primitive's pose lifts them)."""
    return [Point3(x=float(x), y=float(y)) for x, y in np.asarray(xy, dtype=float)]


_UNIT_CIRCLE = np.column_stack(
    [
        np.cos(np.linspace(0.0, 2.0 * math.pi, ELLIPSE_POINTS, endpoint=False)),
        np.sin(np.linspace(0.0, 2.0 * math.pi, ELLIPSE_POINTS, endpoint=False)),
    ]
)


def covariance_ellipses_xy(
    means_xy: np.ndarray, covariances: np.ndarray, circle: np.ndarray = _UNIT_CIRCLE
) -> tuple[np.ndarray, np.ndarray]:
    """Outlines (n, P, 2) of the 95 % ellipses of n 2-D Gaussians and a mask (n,) of the usable
    ones.

    ``covariances`` (n, >=2, >=2): the xy block is used. Unusable (non-finite) ones get NaN
    outlines."""
    means = np.asarray(means_xy, dtype=float)[:, :2]
    cov = np.asarray(covariances, dtype=float)[:, :2, :2]
    usable = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(means).all(axis=1)
    outlines = np.full((len(means), len(circle), 2), np.nan)
    if usable.any():
        block = cov[usable]
        variances, axes = np.linalg.eigh(0.5 * (block + np.swapaxes(block, 1, 2)))
        radii = np.sqrt(np.maximum(variances, 0.0) * ELLIPSE_CHI2_95)  # (m, 2)
        # point = mean + axes @ (radii * circle): columns of axes are the principal directions
        outlines[usable] = means[usable, None, :] + np.einsum(
            "mij,mpj->mpi", axes, radii[:, None, :] * circle
        )
    return outlines, usable


def covariance_ellipse_xy(
    mean_xy: np.ndarray, covariance: np.ndarray, points: int = ELLIPSE_POINTS
) -> np.ndarray | None:
    """(points, 2) outline of the 95 % ellipse of one 2-D Gaussian; None if the covariance is
    unusable."""
    angle = np.linspace(0.0, 2.0 * math.pi, points, endpoint=False)
    outlines, usable = covariance_ellipses_xy(
        np.asarray(mean_xy, dtype=float)[None, :2],
        np.asarray(covariance, dtype=float)[None],
        np.column_stack([np.cos(angle), np.sin(angle)]),
    )
    return outlines[0] if usable[0] else None


def _extruded_building(building: dict) -> SceneEntity:
    """Walls and roof of a footprint extruded to its height, outlined, labelled."""
    import shapely

    footprint = np.asarray(building["footprint"], dtype=float)
    height = float(building.get("height_m", DEFAULT_BUILDING_HEIGHT_M))
    rgb = tuple(c / 255.0 for c in building.get("rgb", DEFAULT_BUILDING_RGB))
    ring = np.vstack([footprint, footprint[:1]])
    walls = []
    for (xa, ya), (xb, yb) in itertools.pairwise(ring):
        a0, b0, a1, b1 = (xa, ya, 0.0), (xb, yb, 0.0), (xa, ya, height), (xb, yb, height)
        walls += [a0, b0, b1, a0, b1, a1]
    roof = []
    for triangle in shapely.constrained_delaunay_triangles(shapely.Polygon(footprint)).geoms:
        roof += [(x, y, height) for x, y in np.asarray(triangle.exterior.coords)[:3]]
    outline = np.column_stack([ring, np.full(len(ring), height)])
    centre = footprint.mean(axis=0)
    identity = _pose(0.0, 0.0)
    return SceneEntity(
        frame_id=FRAME_MAP,
        id=f"building_{building['id']}",
        triangles=[
            TriangleListPrimitive(
                pose=identity,
                points=_points(np.array(walls)),
                color=_colour(tuple(0.8 * c for c in rgb), 0.9),
            ),
            TriangleListPrimitive(
                pose=identity, points=_points(np.array(roof)), color=_colour(rgb, 0.95)
            ),
        ],
        lines=[
            LinePrimitive(
                type=LinePrimitiveLineType.LineStrip,
                pose=identity,
                thickness=0.15,
                points=_points(outline),
                color=_colour((0.2, 0.2, 0.2)),
            )
        ],
        texts=[
            TextPrimitive(
                pose=_pose(centre[0], centre[1], height + 2.0),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_colour((0.1, 0.1, 0.1)),
                text=f"{building['id']} {building.get('name', '')}".strip(),
            )
        ],
    )


class SceneEncoder:
    """Turns a run's metadata and StepRecords into (topic, encoded message) pairs for
    ``channels``."""

    def __init__(self, metadata: dict, images: bool = True) -> None:
        self.metadata = metadata
        self.n = int(metadata["n_robots"])
        self.images = bool(images)
        self.channels: list[ViewChannel] = [
            _protobuf_channel(TOPIC_BUILDINGS, SceneUpdate),
            _protobuf_channel(TOPIC_TF, FrameTransforms),
            *[_protobuf_channel(estimate_topic(i), PoseInFrame) for i in range(self.n)],
            _protobuf_channel(TOPIC_ESTIMATES_SCENE, SceneUpdate),
            _protobuf_channel(TOPIC_COVARIANCE, SceneUpdate),
            _protobuf_channel(TOPIC_GRAPH, SceneUpdate),
            _protobuf_channel(TOPIC_PARTICLES, PointCloud),
            *(
                [_protobuf_channel(image_topic(i), RawImage) for i in range(self.n)]
                if self.images
                else []
            ),
            _protobuf_channel(TOPIC_LOG, Log),
            ViewChannel(
                TOPIC_POSITION_ERROR,
                POSITION_ERROR_SCHEMA["title"],
                "jsonschema",
                json.dumps(POSITION_ERROR_SCHEMA).encode(),
                "json",
            ),
        ]
        # the trails as Point3 per step (made once per step and robot, reused while in the window)
        self._truth_trail: deque[list[Point3]] = deque(maxlen=TRAIL_STEPS)
        self._estimate_trail: deque[list[Point3 | None]] = deque(maxlen=TRAIL_STEPS)
        self._status: list[str | None] = [None] * self.n
        self._components: list | None = None

    # ---- once ---------------------------------------------------------------------------------
    def static_messages(self) -> list[tuple[str, bytes]]:
        """The city and the robot bodies (frame-locked): sent at the start and to every new live
        viewer."""
        buildings = [
            _extruded_building(b) for b in self.metadata.get("map", {}).get("buildings", [])
        ]
        length, width, height = ROBOT_BODY_M
        bodies = [
            SceneEntity(
                frame_id=robot_frame(i),
                id=f"robot_{i}/body",
                frame_locked=True,
                cubes=[
                    CubePrimitive(
                        pose=_pose(0.0, 0.0, 0.5 * height),
                        size=Vector3(x=length, y=width, z=height),
                        color=_colour(robot_colour_rgb(i)),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=_pose(0.0, 0.0, height + 1.0),
                        billboard=True,
                        font_size=16.0,
                        scale_invariant=True,
                        color=_colour(robot_colour_rgb(i)),
                        text=f"R{i}",
                    )
                ],
            )
            for i in range(self.n)
        ]
        return [(TOPIC_BUILDINGS, SceneUpdate(entities=buildings + bodies).encode())]

    # ---- per step -----------------------------------------------------------------------------
    def step_messages(
        self, record: StepRecord, images: dict | None = None
    ) -> list[tuple[str, bytes]]:
        """Every view message of one step. ``images``: {robot id: (H, W, 3) uint8} (ignored without
        images)."""
        stamp = _stamp(record.time_s)
        truth = np.asarray(record.true_poses, dtype=float)
        estimates = np.asarray(record.est_poses, dtype=float)
        has_estimate = ~np.isnan(estimates).any(axis=1)
        self._truth_trail.append(_points_xy(truth[:, :2]))
        self._estimate_trail.append(
            [
                Point3(x=float(e[0]), y=float(e[1])) if ok else None
                for e, ok in zip(estimates, has_estimate)
            ]
        )
        out: list[tuple[str, bytes]] = []
        out.append(
            (
                TOPIC_TF,
                FrameTransforms(
                    transforms=[
                        FrameTransform(
                            timestamp=stamp,
                            parent_frame_id=FRAME_MAP,
                            child_frame_id=robot_frame(i),
                            translation=Vector3(x=float(p[0]), y=float(p[1]), z=0.0),
                            rotation=_yaw_quaternion(float(p[2])),
                        )
                        for i, p in enumerate(truth)
                    ]
                ).encode(),
            )
        )
        for i in np.flatnonzero(has_estimate):
            x, y, yaw = estimates[i]
            out.append(
                (
                    estimate_topic(i),
                    PoseInFrame(
                        timestamp=stamp, frame_id=FRAME_MAP, pose=_pose(x, y, 0.0, yaw)
                    ).encode(),
                )
            )
        out.append((TOPIC_ESTIMATES_SCENE, self._estimates_scene(stamp, estimates, has_estimate)))
        out.append(
            (TOPIC_COVARIANCE, self._covariance_scene(stamp, estimates, record.est_covariances))
        )
        out.append(
            (
                TOPIC_GRAPH,
                self._graph_scene(
                    stamp,
                    truth,
                    np.asarray(record.adjacency, dtype=bool),
                    np.asarray(record.alive, dtype=bool),
                ),
            )
        )
        if record.particles is not None:
            out.append(
                (
                    TOPIC_PARTICLES,
                    self._particle_cloud(stamp, np.asarray(record.particles, dtype=float)),
                )
            )
        if self.images and images:
            for i in sorted(images):
                image = np.ascontiguousarray(images[i], dtype=np.uint8)
                h, w = image.shape[:2]
                out.append(
                    (
                        image_topic(i),
                        RawImage(
                            timestamp=stamp,
                            frame_id=robot_frame(i),
                            width=w,
                            height=h,
                            encoding="rgb8",
                            step=3 * w,
                            data=image.tobytes(),
                        ).encode(),
                    )
                )
        out += [(TOPIC_LOG, line) for line in self._log_lines(record, stamp)]
        errors = np.hypot(*(estimates[:, :2] - truth[:, :2]).T)
        out.append(
            (
                TOPIC_POSITION_ERROR,
                json.dumps(
                    {
                        "step": int(record.step),
                        "time_s": float(record.time_s),
                        "errors_m": [float(e) if np.isfinite(e) else None for e in errors],
                    },
                    separators=(",", ":"),
                ).encode(),
            )
        )
        return out

    def _estimates_scene(
        self, stamp: Timestamp, estimates: np.ndarray, has_estimate: np.ndarray
    ) -> bytes:
        entities = []
        for i in range(self.n):
            rgb = robot_colour_rgb(i)
            lines = []
            path = [step[i] for step in self._truth_trail]
            if len(path) >= 2:
                lines.append(
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_pose(0, 0, 0.05),
                        thickness=0.25,
                        points=path,
                        color=_colour(rgb),
                    )
                )
            track = [step[i] for step in self._estimate_trail if step[i] is not None]
            if len(track) >= 2:
                lines.append(
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_pose(0, 0, 0.1),
                        thickness=0.15,
                        points=track,
                        color=_colour(rgb, 0.5),
                    )
                )
            arrows = []
            if has_estimate[i]:
                x, y, yaw = estimates[i]
                arrows.append(
                    ArrowPrimitive(
                        pose=_pose(x, y, 0.3, yaw),
                        shaft_length=1.5,
                        shaft_diameter=0.25,
                        head_length=0.8,
                        head_diameter=0.6,
                        color=_colour(rgb, 0.8),
                    )
                )
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=FRAME_MAP,
                    id=f"robot_{i}/estimate",
                    lines=lines,
                    arrows=arrows,
                )
            )
        return SceneUpdate(deletions=[_delete_all(stamp)], entities=entities).encode()

    def _covariance_scene(self, stamp: Timestamp, estimates: np.ndarray, covariances) -> bytes:
        outlines, usable = covariance_ellipses_xy(estimates, np.asarray(covariances, dtype=float))
        entities = [
            SceneEntity(
                timestamp=stamp,
                frame_id=FRAME_MAP,
                id=f"robot_{i}/covariance",
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineLoop,
                        pose=_pose(0, 0, 0.15),
                        thickness=0.12,
                        points=_points_xy(outlines[i]),
                        color=_colour(robot_colour_rgb(i), 0.9),
                    )
                ],
            )
            for i in np.flatnonzero(usable)
        ]
        return SceneUpdate(deletions=[_delete_all(stamp)], entities=entities).encode()

    def _graph_scene(
        self, stamp: Timestamp, truth: np.ndarray, adjacency: np.ndarray, alive: np.ndarray
    ) -> bytes:
        i, j = np.nonzero(np.triu(adjacency & alive[:, None] & alive[None, :], k=1))
        entities = []
        if i.size:
            ends = np.empty((2 * i.size, 2))
            ends[0::2], ends[1::2] = truth[i, :2], truth[j, :2]
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=FRAME_MAP,
                    id="comm_graph",
                    lines=[
                        LinePrimitive(
                            type=LinePrimitiveLineType.LineList,
                            pose=_pose(0, 0, 1.0),
                            thickness=0.2,
                            points=_points_xy(ends),
                            color=_colour((0.15, 0.15, 0.15), 0.55),
                        )
                    ],
                )
            )
        return SceneUpdate(deletions=[_delete_all(stamp)], entities=entities).encode()

    def _particle_cloud(self, stamp: Timestamp, particles: np.ndarray) -> bytes:
        cloud = np.column_stack(
            [particles[:, 0], particles[:, 1], np.full(len(particles), 0.2), particles[:, 2]]
        ).astype("<f4")
        float32 = PackedElementFieldNumericType.Float32
        return PointCloud(
            timestamp=stamp,
            frame_id=FRAME_MAP,
            pose=_pose(0, 0),
            point_stride=16,
            fields=[
                PackedElementField(name=name, offset=4 * k, type=float32)
                for k, name in enumerate(("x", "y", "z", "yaw"))
            ],
            data=cloud.tobytes(),
        ).encode()

    def _log_lines(self, record: StepRecord, stamp: Timestamp) -> list[bytes]:
        lines: list[tuple[LogLevel, str, str]] = []
        for event in record.link_events:
            what = event.get("pair", event.get("groups", ""))
            lines.append(
                (
                    LogLevel.Warning,
                    "links",
                    f"step {record.step}: link event {event['action']} {what}".strip(),
                )
            )
        components = [list(map(int, c)) for c in record.components]
        if components != self._components:
            verb = (
                "communication graph" if self._components is None else "communication graph changed"
            )
            lines.append(
                (
                    LogLevel.Info,
                    "links",
                    f"step {record.step}: {verb}: {len(components)} component(s) {components}",
                )
            )
            self._components = components
        for i in range(self.n):
            status = robot_status(record, i)
            if status != self._status[i]:
                level = (
                    LogLevel.Info
                    if status not in ("removed", "no_estimate", "lost")
                    else LogLevel.Warning
                )
                before = self._status[i] or "start"
                lines.append(
                    (
                        level,
                        robot_frame(i),
                        f"step {record.step}: robot {i} status {before} -> {status}",
                    )
                )
                self._status[i] = status
        return [
            Log(timestamp=stamp, level=level, message=message, name=name).encode()
            for level, name, message in lines
        ]


def _delete_all(stamp: Timestamp) -> SceneEntityDeletion:
    return SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All)
