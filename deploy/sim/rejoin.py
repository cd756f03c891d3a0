"""A robot restarted into a running swarm, in process: ``python -m deploy.sim.rejoin``.

What `swarm run` does when an agent is killed and restarted (deploy.runtime.membership), on the
in-process step (deploy.sim.in_process.sim_step): robot ``--robot`` leaves the world after step
``--leave-at`` (no observations, no links), comes back ``--gap`` steps later with a fresh
RobotPipeline (the agent process's start: a global cloud, then, with
``agent.recovery.start_from_neighbours``, its first update in its confident direct neighbours'
range disks), and runs ``--after`` more steps. Each start (``--starts``) is its own run of the
same seed (the same world; the others' estimates the same up to the return). One JSON line per
seed and start: the restarted robot's error per step after its return, the first step within
``--within-m`` of the truth, its neighbours and how many of them were tracking at its return.
Seeds: tune on < 1000; the evaluation seeds of issue 21 are 3200-3209.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from deploy.config import RunConfig
from deploy.run_setup import load_city, load_classifier, make_pipeline, make_pipelines
from deploy.sim.in_process import sim_step
from deploy.step import advance_world
from world.env import SwarmWorld


def _step(world, pipelines, observations, n_landmarks):
    alive = {i: pipelines[i] for i in observations}
    return sim_step(
        world,
        alive,
        observations,
        oracle=False,
        n_landmarks=n_landmarks,
        snapshot=False,
        applied_events=[],
    )


def run_seed(
    config: RunConfig, robot: int, leave_at: int, gap: int, after: int, within_m: float
) -> dict:
    """One restart: the run up to the return, then ``after`` steps with the fresh pipeline."""
    city = load_city(config)
    classifier = load_classifier(config, city)
    world = SwarmWorld(city, config.world)
    pipelines = make_pipelines(config, city, classifier)
    observations = world.reset(config.seed)
    back = leave_at + gap + 1  # the first step with the restarted robot
    errors: list[float] = []
    neighbours = tracking = None
    status: list[str] = []  # the statuses of the step before
    for k in range(back + after + 1):
        if k > 0:
            observations, _ = advance_world(world, k, {})
        if k == back:  # the restarted agent process: a fresh pipeline, as at its start
            pipelines[robot] = make_pipeline(config, city, classifier, robot)
            neighbours = [int(j) for j in observations[robot].neighbours]
            tracking = [j for j in neighbours if status[j] == "tracking"]
        record = _step(world, pipelines, observations, city.n_landmarks)
        status = list(record.status)
        if k == leave_at:
            world.remove_agent(robot)
        if k == back - 1:
            world.readmit_agent(robot)
        if k >= back:
            error = np.hypot(*(record.est_poses[robot, :2] - record.true_poses[robot, :2]))
            errors.append(float(error))
    close = [i for i, e in enumerate(errors) if e <= within_m]
    return {
        "seed": config.seed,
        "start": "neighbours" if config.agent.recovery.start_from_neighbours else "global",
        "robot": robot,
        "back_at_step": back,
        "neighbours_at_return": neighbours,
        "tracking_neighbours": tracking,
        "neighbour_start": pipelines[robot].monitor.stats["neighbour_starts"],
        "first_step_within_m": close[0] if close else None,
        "error_m_at_after": errors[-1],
        "errors_m": [round(e, 2) for e in errors],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[3200, 3201, 3202])
    parser.add_argument("--robots", type=int, default=5, help="swarm size")
    parser.add_argument("--robot", type=int, default=1, help="the robot restarted")
    parser.add_argument("--leave-at", type=int, default=60, help="it leaves after this step")
    parser.add_argument("--gap", type=int, default=2, help="steps it is away")
    parser.add_argument("--after", type=int, default=20, help="steps run after its return")
    parser.add_argument("--within-m", type=float, default=2.0)
    parser.add_argument("--particles", type=int, default=RunConfig().agent.filter.n_particles)
    parser.add_argument("--formation", default="line")
    parser.add_argument(
        "--starts", nargs="+", choices=("neighbours", "global"), default=["neighbours", "global"]
    )
    args = parser.parse_args(argv)
    if not 0 <= args.robot < args.robots or args.leave_at < 0 or args.gap < 0 or args.after < 1:
        parser.error("need 0 <= --robot < --robots, --leave-at >= 0, --gap >= 0, --after >= 1")
    base = RunConfig().with_formation(args.formation)
    for seed in args.seeds:
        config = base.replace(
            seed=seed,
            steps=args.leave_at + args.gap + args.after + 2,
            **{"world.n_robots": args.robots, "agent.filter.n_particles": args.particles},
        )
        for start_from_neighbours in args.starts:
            variant = config.replace(
                **{"agent.recovery.start_from_neighbours": start_from_neighbours == "neighbours"}
            )
            result = run_seed(
                variant, args.robot, args.leave_at, args.gap, args.after, args.within_m
            )
            print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
