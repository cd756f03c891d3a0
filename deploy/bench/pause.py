"""Pause one process of a realtime `swarm run`, see what it costs: ``python -m deploy.bench.pause``.

Runs ``swarm run --robots 5 --steps 200 --mode realtime --period-s 0.2 --particles 1000`` (the
numbers are options) once per seed with a pause and once without. The pause: when the world has
made step ``--at-step``, SIGSTOP the process of agent ``--robot`` (or of the world, ``--target
world``) for ``--pause-s`` seconds, then SIGCONT. Prints one JSON object: per seed the paused
robot's final error, the median final error of the others, their ratio, the same robot's final
error in the run without a pause and the difference, the frames the agents skipped
(``frames_skipped_total``, the world's summary line), ``membership.json`` (removals and
readmissions) and the exit codes; then whether the issue-23 targets hold on every seed (paused
robot within ``RATIO_TARGET`` x the median of the others, and within ``UNPAUSED_TARGET_M`` of its
unpaused run) and the load average before and after. Realtime runs are not bit-reproducible: the
frames an agent skips depend on the machine's load.

    python -m deploy.bench.pause --seeds 3300-3302 --pause-s 6 --robot 2 --at-step 40

To measure another checkout (e.g. main, for a before/after) with the same script: copy this file
into its ``deploy/bench/`` and run ``PYTHONPATH=/that/tree python -m deploy.bench.pause ...`` there
(every child process runs ``python -m deploy`` of PYTHONPATH's tree).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from deploy.config import parse_seeds
from deploy.runtime.processes import pids_with_cmdline_containing

RATIO_TARGET = 1.5  # paused robot's final error <= this x the median of the others
UNPAUSED_TARGET_M = 0.5  # ... and within this of the same run without a pause
RUN_TIMEOUT_S = 1800.0


def run_once(args, seed: int, pause_s: float, out: Path) -> dict:
    """One `swarm run`; with ``pause_s > 0`` the target process is stopped at ``args.at_step``."""
    swarm_id = f"pause-{uuid.uuid4().hex[:8]}"
    command = [
        sys.executable,
        "-m",
        "deploy",
        "run",
        "--robots",
        str(args.robots),
        "--steps",
        str(args.steps),
        "--mode",
        "realtime",
        "--period-s",
        repr(args.period_s),
        "--particles",
        str(args.particles),
        "--seed",
        str(seed),
        "--swarm-id",
        swarm_id,
        "--out",
        str(out),
    ]
    if args.lease_s is not None:
        command += ["--lease-s", repr(args.lease_s)]
    started = time.monotonic()
    launcher = subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    paused_at = None
    try:
        if pause_s > 0:
            _wait_for(out / "logs" / "world.log", f"step {args.at_step}:", launcher)
            pid = _target_pid(swarm_id, args.target, args.robot)
            os.kill(pid, signal.SIGSTOP)
            paused_at = time.monotonic() - started
            time.sleep(pause_s)
            os.kill(pid, signal.SIGCONT)
        _, stderr = launcher.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            launcher.wait(timeout=60)
    metrics_path = out / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else None
    membership_path = out / "membership.json"
    world_log = (out / "logs" / "world.log").read_text(errors="replace")
    skipped = re.findall(r"frames skipped per agent (\{[^}]*\})", world_log)
    return {
        "launcher_exit_code": launcher.returncode,
        "launcher_last_line": (stderr.decode(errors="replace").strip().splitlines() or [""])[-1],
        "paused_at_s": paused_at,
        "wall_s": round(time.monotonic() - started, 1),
        "final_error_m": None
        if metrics is None
        else [r["final_error_m"] for r in metrics["robots"]],
        "frames_skipped_per_agent": skipped[-1] if skipped else None,
        "membership": json.loads(membership_path.read_text())
        if membership_path.is_file()
        else None,
        "left_running": [pid for pid, _ in pids_with_cmdline_containing(swarm_id)],
        "run_folder": str(out),
    }


def _target_pid(swarm_id: str, target: str, robot: int) -> int:
    wanted = " world " if target == "world" else f" agent --id {robot} "
    for pid, cmdline in pids_with_cmdline_containing(swarm_id):
        if wanted in f" {cmdline} " and " -m deploy " in f" {cmdline} ":
            return pid
    raise RuntimeError(f"no {target} process of swarm {swarm_id} found")


def _wait_for(path: Path, text: str, proc: subprocess.Popen, timeout_s: float = 600.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"`swarm run` ended (code {proc.returncode}) before {text!r}")
        time.sleep(0.05)
    raise RuntimeError(f"{text!r} not in {path} within {timeout_s} s")


def compare(robot: int, paused: dict, unpaused: dict) -> dict:
    """The issue-23 numbers of one seed."""
    if paused["final_error_m"] is None or unpaused["final_error_m"] is None:
        return {"complete": False}
    errors = paused["final_error_m"]
    others = [e for i, e in enumerate(errors) if i != robot and e is not None]
    median = statistics.median(others)
    mine, reference = errors[robot], unpaused["final_error_m"][robot]
    return {
        "complete": True,
        "paused_final_error_m": mine,
        "others_median_final_error_m": median,
        "ratio_to_median": mine / median,
        "unpaused_final_error_m": reference,
        "difference_to_unpaused_m": mine - reference,
        "within_ratio": mine <= RATIO_TARGET * median,
        "within_unpaused": abs(mine - reference) <= UNPAUSED_TARGET_M,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="3300-3302", help="a range 3300-3302 or a list 1,5")
    parser.add_argument("--robots", type=int, default=5)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--period-s", type=float, default=0.2)
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--lease-s", type=float, default=None)
    parser.add_argument("--target", choices=("agent", "world"), default="agent")
    parser.add_argument("--robot", type=int, default=2, help="the agent to pause")
    parser.add_argument("--at-step", type=int, default=40)
    parser.add_argument("--pause-s", type=float, default=6.0)
    parser.add_argument("--no-reference", action="store_true", help="no run without the pause")
    parser.add_argument("--out", type=Path, default=None, help="folder of the run folders")
    args = parser.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as error:
        parser.error(f"--seeds: {error}")
    if not 0 <= args.robot < args.robots:
        parser.error(f"--robot must be in 0..{args.robots - 1}, got {args.robot}")
    if not 0 <= args.at_step < args.steps:
        parser.error(f"--at-step must be in 0..{args.steps - 1}, got {args.at_step}")
    out = args.out or Path(tempfile.mkdtemp(prefix="pause_"))
    result: dict = {"load_before": os.getloadavg(), "options": vars(args) | {"out": str(out)}}
    per_seed = {}
    for seed in seeds:
        entry = {"paused": run_once(args, seed, args.pause_s, out / f"seed{seed}_paused")}
        if not args.no_reference:
            entry["unpaused"] = run_once(args, seed, 0.0, out / f"seed{seed}_unpaused")
            if args.target == "agent":
                entry["compare"] = compare(args.robot, entry["paused"], entry["unpaused"])
        per_seed[str(seed)] = entry
        print(json.dumps({seed: entry.get("compare")}), file=sys.stderr, flush=True)
    result["seeds"] = per_seed
    compared = [e["compare"] for e in per_seed.values() if "compare" in e]
    if compared:
        result["all_within_ratio"] = all(c.get("within_ratio", False) for c in compared)
        result["all_within_unpaused"] = all(c.get("within_unpaused", False) for c in compared)
    result["load_after"] = os.getloadavg()
    print(json.dumps(result, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
