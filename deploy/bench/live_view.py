"""What the live view costs: ``python -m deploy.bench.live_view [--command run|sim] [--repeats R]``.

The same run (config, seed) is made R times in each of three ways, interleaved (A B C A B C ...) so
that the load of a shared machine drifts across all three alike:

    A  without --live
    B  --live PORT, nobody connected
    C  --live PORT with a Foxglove WebSocket client subscribed to every channel, reading everything

Printed as JSON: per way the wall times [s] of the whole command and of the step loop (the world's
"run finished: K steps in X s" log line for `swarm run`; the sim's printed wall time for `swarm
sim`), their medians, the ratios B/A and C/A of the medians, what the client received, and whether
every run's metrics.json is byte-identical (the view must not change results).

On a shared 2-core machine the end-to-end times of one run vary by more than the live view costs, so
the script also measures that cost directly ("replay"): the steps of the first recording are written
again through ``Recorder`` in the three ways (interleaved, ``--replay-repeats`` times), timing wall
and process CPU (``time.process_time``: every thread of the process, the WebSocket server's
included) per step. ``live_cost_fraction_of_step`` = (C - A) per step / the run's loop time per
step.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from deploy.step import StepRecord
from protocol.zenoh_config import free_tcp_port

SUBPROTOCOL = "foxglove.sdk.v1"
WAYS = ("without_live", "live_no_client", "live_with_client")
LOOP_LINE = re.compile(r"run finished: (\d+) steps in ([0-9.]+) s")


class SubscribeAll(threading.Thread):
    """A Foxglove WebSocket client that subscribes to every advertised channel and counts what
    arrives."""

    def __init__(self, url: str, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.stop = url, stop
        self.messages = 0
        self.bytes = 0
        self.channels = 0
        self.error: str | None = None

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        ws = None
        while ws is None and not self.stop.is_set():
            try:
                ws = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=2.0, max_size=None)
            except (OSError, TimeoutError):
                time.sleep(0.2)
        if ws is None:
            return
        next_id = 1
        with ws:
            while not self.stop.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    return
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message.get("op") == "advertise":
                        subscriptions = []
                        for channel in message["channels"]:
                            subscriptions.append({"id": next_id, "channelId": channel["id"]})
                            next_id += 1
                        self.channels += len(subscriptions)
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                else:
                    self.messages += 1
                    self.bytes += len(frame)


def one_run(command: str, args: list[str], out: Path, way: str) -> dict:
    cmd = [sys.executable, "-m", "deploy", command, *args, "--out", str(out)]
    if command == "sim":
        cmd.append("--quiet")
    client = None
    stop = threading.Event()
    if way != "without_live":
        port = free_tcp_port("127.0.0.1")
        cmd += ["--live", str(port)]
        if way == "live_with_client":
            client = SubscribeAll(f"ws://127.0.0.1:{port}", stop)
            client.start()
    started = time.perf_counter()
    result = subprocess.run(cmd, capture_output=True, text=True)
    wall_s = time.perf_counter() - started
    stop.set()
    if client is not None:
        client.join(timeout=5.0)
    if result.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({result.returncode}):\n{result.stderr[-3000:]}")
    if command == "run":
        match = LOOP_LINE.search((out / "logs" / "world.log").read_text(errors="replace"))
        loop_s = float(match.group(2))
    else:
        loop_s = float(re.search(r"wall time ([0-9.]+) s", result.stdout).group(1))
    row = {
        "way": way,
        "wall_s": wall_s,
        "loop_s": loop_s,
        "metrics": (out / "metrics.json").read_text(),
        "mcap_bytes": (out / "run.mcap").stat().st_size,
    }
    if client is not None:
        row.update(
            client_messages=client.messages,
            client_bytes=client.bytes,
            client_channels=client.channels,
        )
    return row


def _step_records(log) -> list:
    return [
        StepRecord(
            step=int(log.step[k]),
            time_s=float(log.time_s[k]),
            true_poses=log.true_poses[k],
            true_labels=log.true_labels[k],
            alive=log.alive[k],
            adjacency=log.adjacency[k],
            components=log.components[k],
            est_poses=log.est_poses[k],
            est_covariances=log.est_covariances[k],
            own_labels=log.own_labels[k],
            fused_labels=log.fused_labels[k],
            fused_owners=log.fused_owners[k],
            gossip_counters=log.gossip_counters[k],
            particles=log.particle_snapshots.get(int(log.step[k])),
        )
        for k in range(log.n_steps)
    ]


def replay(recording: Path, scratch: Path, repeats: int) -> dict:
    """Per-step cost of writing the recorded steps through Recorder: without live, live, live +
    client."""
    # lazy import: loads mcap only when needed
    from deploy.runs.recorder import Recorder, read_recording

    log = read_recording(recording)
    records = _step_records(log)
    rng = np.random.default_rng(0)
    images = {
        i: rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8) for i in range(log.n_robots)
    }
    scratch.mkdir(parents=True, exist_ok=True)
    times: dict[str, dict[str, list[float]]] = {way: {"wall": [], "cpu": []} for way in WAYS}
    received: list[int] = []
    for _ in range(repeats):
        for way in WAYS:
            port = free_tcp_port("127.0.0.1") if way != "without_live" else None
            with Recorder(scratch / f"{way}.mcap", log.metadata, live_port=port) as recorder:
                stop = threading.Event()
                client = None
                if way == "live_with_client":
                    client = SubscribeAll(f"ws://127.0.0.1:{port}", stop)
                    client.start()
                    deadline = time.monotonic() + 10.0
                    while client.channels < len(recorder._channels) and time.monotonic() < deadline:
                        time.sleep(0.05)
                    time.sleep(0.3)  # the subscriptions reach the server
                wall, cpu = time.perf_counter(), time.process_time()
                for record in records:
                    recorder.write_step(record, images)
                times[way]["wall"].append((time.perf_counter() - wall) / len(records) * 1e3)
                times[way]["cpu"].append((time.process_time() - cpu) / len(records) * 1e3)
                if client is not None:
                    time.sleep(0.5)
                    stop.set()
                    client.join(timeout=5.0)
                    received.append(client.messages)
    out = {"steps": len(records), "repeats": repeats, "client_messages": received}
    for way in WAYS:
        out[way] = {
            "wall_ms_per_step": [round(v, 3) for v in times[way]["wall"]],
            "cpu_ms_per_step": [round(v, 3) for v in times[way]["cpu"]],
            "median_wall_ms_per_step": round(float(np.median(times[way]["wall"])), 4),
            "median_cpu_ms_per_step": round(float(np.median(times[way]["cpu"])), 4),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--command", choices=("run", "sim"), default="run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robots", type=int, default=5)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--replay-repeats", type=int, default=5)
    options = parser.parse_args()
    args = [
        "--robots",
        str(options.robots),
        "--steps",
        str(options.steps),
        "--particles",
        str(options.particles),
        "--seed",
        str(options.seed),
    ]
    scratch = Path(tempfile.mkdtemp(prefix="bench_live_"))
    rows = []
    try:
        for repeat in range(options.repeats):
            for way in WAYS:
                row = one_run(options.command, args, scratch / f"{way}_{repeat}", way)
                rows.append(row)
                print(
                    f"repeat {repeat} {way}: wall {row['wall_s']:.1f} s, loop {row['loop_s']:.1f} "
                    f"s",
                    file=sys.stderr,
                    flush=True,
                )
        replay_result = replay(
            scratch / f"{WAYS[0]}_0" / "run.mcap", scratch / "replay", options.replay_repeats
        )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    summary: dict = {
        "command": f"swarm {options.command} {' '.join(args)}",
        "repeats": options.repeats,
        "interleaved": True,
    }
    for way in WAYS:
        mine = [r for r in rows if r["way"] == way]
        summary[way] = {
            "wall_s": [round(r["wall_s"], 2) for r in mine],
            "loop_s": [round(r["loop_s"], 2) for r in mine],
            "median_wall_s": round(float(np.median([r["wall_s"] for r in mine])), 3),
            "median_loop_s": round(float(np.median([r["loop_s"] for r in mine])), 3),
            "mcap_bytes": mine[0]["mcap_bytes"],
        }
        if way == "live_with_client":
            summary[way].update(
                {
                    k: [r[k] for r in mine]
                    for k in ("client_messages", "client_bytes", "client_channels")
                }
            )
    base = summary["without_live"]
    for way in WAYS[1:]:
        summary[f"ratio_{way}_wall"] = round(
            summary[way]["median_wall_s"] / base["median_wall_s"], 4
        )
        summary[f"ratio_{way}_loop"] = round(
            summary[way]["median_loop_s"] / base["median_loop_s"], 4
        )
    summary["metrics_identical"] = len({r["metrics"] for r in rows}) == 1
    loop_per_step_s = base["median_loop_s"] / options.steps
    summary["replay"] = replay_result
    for way in WAYS[1:]:
        for clock in ("wall", "cpu"):
            extra_s = (
                replay_result[way][f"median_{clock}_ms_per_step"]
                - replay_result[WAYS[0]][f"median_{clock}_ms_per_step"]
            )
            summary[f"live_cost_fraction_of_step_{way}_{clock}"] = round(
                extra_s * 1e-3 / loop_per_step_s, 5
            )
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
