"""`swarm run --live PORT`: a Foxglove WebSocket client watches the distributed run while it goes
on.

One short distributed run (3 agents + the world over Zenoh on loopback) serves the live view; the
test connects with the Foxglove WebSocket subprotocol, reads serverInfo and the channel
advertisements, subscribes to the estimates, and receives them while the run is still going.
Afterwards the run's recording carries the foxglove.* schemas with valid messages, the live messages
equal the recorded ones, and the results equal the in-process reference (the same as a run without
--live).
"""

from __future__ import annotations

import base64
import json
import struct
import subprocess
import time
from pathlib import Path

import pytest
from foxglove_checks import check_message, protobuf_class, read_view
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    swarm_cli,
    unique_swarm_id,
    write_test_config,
)
from test_foxglove_view import FOXGLOVE_SCHEMAS
from websockets.sync.client import connect

from deploy.config import load_config
from deploy.runs.metrics import compute_metrics, metrics_json
from deploy.sim.in_process import run_in_process
from protocol.zenoh_config import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
SUBPROTOCOL = "foxglove.sdk.v1"  # the Foxglove WebSocket protocol as foxglove-sdk 0.30 serves it
N = 3
STEPS = 12
MESSAGE_DATA = 0x01  # server binary opcode: subscription id u32, log time u64, payload


def _connect(url: str, deadline: float, proc: subprocess.Popen):
    while True:
        try:
            return connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2.0, max_size=None)
        except (OSError, TimeoutError):
            assert proc.poll() is None, "the run ended before its live view came up"
            assert time.monotonic() < deadline, f"no live view on {url}"
            time.sleep(0.2)


@pytest.mark.slow
def test_live_view_of_a_distributed_run(tmp_path, model_path):
    swarm_id = unique_swarm_id("live")
    config_file = write_test_config(
        tmp_path / "run.toml",
        model_path,
        seed=4,
        steps=STEPS,
        **{
            "world.n_robots": N,
            "agent.filter.n_particles": 200,
            "agent.gossip_round_timeout_s": 5.0,
        },
    )
    out = tmp_path / "run"
    port = free_tcp_port("127.0.0.1")
    started = time.perf_counter()
    proc = subprocess.Popen(
        swarm_cli(
            "run",
            "--config",
            str(config_file),
            "--out",
            str(out),
            "--swarm-id",
            swarm_id,
            "--live",
            str(port),
        ),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 90.0
        with _connect(f"ws://127.0.0.1:{port}", deadline, proc) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            info = json.loads(ws.recv(timeout=10.0))
            assert info["op"] == "serverInfo" and info["name"] == "swarm-localization"
            channels: dict[str, dict] = {}
            wanted = {"/robot_0/estimate", "/estimate", "/tf", "/scene/buildings", "/log"}
            while not wanted <= set(channels):
                message = json.loads(ws.recv(timeout=10.0))
                if message["op"] == "advertise":
                    channels.update({c["topic"]: c for c in message["channels"]})
            assert channels["/robot_0/estimate"]["schemaName"] == "foxglove.PoseInFrame"
            assert channels["/robot_0/estimate"]["encoding"] == "protobuf"
            assert channels["/estimate"]["schemaName"] == "swarm.Estimate"
            assert {f"/robot_{i}/image" for i in range(N)} <= set(channels)
            subscriptions = {1: "/robot_0/estimate", 2: "/estimate", 3: "/scene/buildings"}
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": sid, "channelId": channels[topic]["id"]}
                            for sid, topic in subscriptions.items()
                        ],
                    }
                )
            )
            pose_class = protobuf_class(
                "foxglove.PoseInFrame", base64.b64decode(channels["/robot_0/estimate"]["schema"])
            )
            live: dict[str, list] = {topic: [] for topic in subscriptions.values()}
            during_run = 0
            while len(live["/robot_0/estimate"]) < 3:
                frame = ws.recv(timeout=60.0)
                if isinstance(frame, str):
                    continue  # status, advertise of later channels, ...
                assert frame[0] == MESSAGE_DATA
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                live[subscriptions[sid]].append((log_time, frame[13:]))
                during_run += proc.poll() is None
        assert during_run >= 3, "the estimates arrived only after the run had ended"
        stdout, stderr = proc.communicate(timeout=150.0)
        run_s = time.perf_counter() - started
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stdout + stderr
    assert f"ws://127.0.0.1:{port}" in stderr
    assert_no_orphans(swarm_id)
    assert_sessions_closed(out / "logs", ["world"] + [f"agent_{i}" for i in range(N)])

    # the recording of `swarm run` carries the Foxglove view, valid, with what the live view sent
    schema_of, recorded = read_view(out / "run.mcap")
    assert set(schema_of.values()) >= FOXGLOVE_SCHEMAS
    for topic, items in recorded.items():
        for _, msg in items:
            check_message(schema_of[topic], msg)
    assert len(recorded["/tf"]) == STEPS
    by_time = {stamp: msg for stamp, msg in recorded["/robot_0/estimate"]}
    for log_time, payload in live["/robot_0/estimate"]:
        # two protobuf pools: by text
        assert str(pose_class.FromString(payload)) == str(by_time[log_time])
    assert live["/scene/buildings"], "a viewer that joins late gets the city again"
    assert live["/estimate"] and all(json.loads(p)["step"] >= 0 for _, p in live["/estimate"])

    # --live changes no result: metrics equal the in-process reference (== `swarm run` without
    # --live)
    started = time.perf_counter()
    reference = run_in_process(load_config(out / "config.toml"), None, progress=False)
    print(f"reference {time.perf_counter() - started:.1f} s; run {run_s:.1f} s")
    assert (out / "metrics.json").read_text() == metrics_json(compute_metrics(reference))
