"""Kill one agent with SIGKILL, restart it, and see it come back: ``python -m deploy.bench.rejoin``.

Runs the default configuration (5 robots, default formation, the shipped classifier, 400 steps,
lockstep) as real processes over Zenoh on loopback, SIGKILLs agent ``--robot`` when the world has
made step ``--kill-at``, starts the same `swarm agent` command line again (a cold start: imports,
classifier, session), and prints one JSON object: the membership gap of ``membership.json``
(``readmitted_at_step - token_back_at_step`` is the readmission delay in steps), the final error of
every robot, the restarted robot's error at its readmission and at the end, the restart's wall
time, and the same run's in-process `swarm sim` final errors (no kill) as the reference. Also (issue
21, restart from the neighbours): its neighbours at readmission and which of them were tracking,
the first step after readmission within ``--within-m`` of the truth
(``restarted_steps_to_within_m``, None if never) and its error ``--after`` steps after readmission;
``--global-start`` restarts it with ``agent.recovery.start_from_neighbours = false`` (the
comparison).

    python -m deploy.bench.rejoin --steps 400 --kill-at 100 --robot 2 --seed 1000
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from deploy.config import RunConfig, write_config
from deploy.runs.metrics import compute_metrics
from deploy.runs.run_folder import write_run_config
from deploy.runtime.processes import start_process, stop_processes
from world.checks import STATUSES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--kill-at", type=int, default=100)
    parser.add_argument("--robot", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--particles", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--no-reference", action="store_true", help="skip the in-process reference run"
    )
    parser.add_argument("--within-m", type=float, default=2.0)
    parser.add_argument("--after", type=int, default=20, help="steps after readmission")
    parser.add_argument(
        "--global-start",
        action="store_true",
        help="agent.recovery.start_from_neighbours = false (every robot: the old start)",
    )
    args = parser.parse_args(argv)

    # lazy import: loads cv2, mcap, zenoh only when needed
    from deploy.runs.recorder import read_recording
    from deploy.runtime.launcher import agent_command, plan_launch, world_command

    config = RunConfig().replace(seed=args.seed, steps=args.steps)
    if args.particles is not None:
        config = config.replace(**{"agent.filter.n_particles": args.particles})
    if args.global_start:
        config = config.replace(**{"agent.recovery.start_from_neighbours": False})
    out = args.out or Path(tempfile.mkdtemp(prefix="rejoin_"))
    write_run_config(out, config, [])
    plan = plan_launch(config, out, f"rejoin-{uuid.uuid4().hex[:8]}")
    write_config(config, plan.config_path)
    n = config.world.n_robots
    world = start_process(world_command(plan, "lockstep", None, None), plan.log_dir / "world.log")
    agents = [
        start_process(agent_command(plan, i, None), plan.log_dir / f"agent_{i}.log")
        for i in range(n)
    ]
    procs = [world, *agents]
    world_log = plan.log_dir / "world.log"
    restart_wall_s = None
    try:
        _wait_for(world_log, f"step {args.kill_at}: {n}/{n} estimates", world, 3600)
        os.kill(agents[args.robot].pid, signal.SIGKILL)
        agents[args.robot].wait(timeout=10)
        killed = time.monotonic()
        procs.append(
            start_process(
                agent_command(plan, args.robot, None), plan.log_dir / f"agent_{args.robot}b.log"
            )
        )
        _wait_for(world_log, f"agent {args.robot} is back", world, 600)
        restart_wall_s = time.monotonic() - killed
        code = world.wait(timeout=7200)
    finally:
        stop_processes(procs)
    membership = json.loads((out / "membership.json").read_text())
    recording = read_recording(out / "run.mcap")
    errors = np.linalg.norm(recording.est_poses[:, :, :2] - recording.true_poses[:, :, :2], axis=2)
    gap = membership["robots"][str(args.robot)][0]
    back = gap["readmitted_at_step"]
    result = {
        "steps": args.steps,
        "kill_at": args.kill_at,
        "robot": args.robot,
        "seed": args.seed,
        "world_exit_code": code,
        "membership": membership,
        "readmission_delay_steps": None if back is None else back - gap["token_back_at_step"],
        "restart_wall_s": restart_wall_s,
        "estimates_per_step_last": _last_count(world_log.read_text()),
        "final_error_m": [float(e) for e in errors[-1]],
        "restarted_error_at_readmission_m": None
        if back is None
        else float(errors[back, args.robot]),
        "restarted_final_error_m": float(errors[-1, args.robot]),
        "start_from_neighbours": config.agent.recovery.start_from_neighbours,
        **_after_readmission(recording, errors, args.robot, back, args.within_m, args.after),
        "metrics_max_final_error_m": json.loads((out / "metrics.json").read_text())[
            "max_final_error_m"
        ],
        "run_folder": str(out),
    }
    if not args.no_reference:
        from deploy.sim.in_process import run_in_process

        reference = compute_metrics(run_in_process(config, None, progress=False))
        result["reference_final_error_m"] = [r["final_error_m"] for r in reference["robots"]]
    print(json.dumps(result, indent=1))
    return 0 if code == 0 else 1


def _after_readmission(recording, errors, robot: int, back, within_m: float, after: int) -> dict:
    """Its neighbours at readmission (and which were tracking the step before), the steps until
    it is within ``within_m``, its error ``after`` steps on."""
    if back is None or back >= len(errors):
        return {}
    neighbours = [int(j) for j in np.flatnonzero(recording.adjacency[back, robot])]
    tracking = STATUSES.index("tracking")
    close = np.flatnonzero(errors[back:, robot] <= within_m)
    later = back + after
    return {
        "neighbours_at_readmission": neighbours,
        "tracking_neighbours_at_readmission": [
            j for j in neighbours if recording.status[back - 1, j] == tracking
        ],
        "restarted_steps_to_within_m": int(close[0]) if close.size else None,
        f"restarted_error_m_{after}_steps_after_readmission": float(errors[later, robot])
        if later < len(errors)
        else None,
    }


def _wait_for(path: Path, text: str, proc, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(
                f"the world ended (code {proc.returncode}) before {text!r}; see {path}"
            )
        time.sleep(0.1)
    raise RuntimeError(f"{text!r} not in {path} within {timeout_s} s")


def _last_count(world_log: str) -> str | None:
    found = re.findall(r"step \d+: (\d+/\d+) estimates", world_log)
    return found[-1] if found else None


if __name__ == "__main__":
    sys.exit(main())
