"""The global start's steps in process: ``python -m deploy.bench.global_start [--steps K] [--seed S]
[--malloc agent|untuned|BYTES] [--json]``.

Runs the default swarm (`swarm sim`'s step, deploy.sim.in_process.sim_step, no recording) for K
steps and times every robot's `RobotPipeline.finish_step` (the filter's update, resampling and
estimate), wall and this thread's CPU, split by the cloud's size before the step: the global start's
kld_max_factor x n_particles (20,000 by default) and the rest. ``--malloc`` sets glibc's thresholds
first as an agent process does (`agent`, deploy/runtime/agent_memory.py), with another mmap
threshold in bytes, or not at all (`untuned`, glibc's dynamic threshold), so the settings compare on
the same steps; the process's own user and system CPU are printed beside (system time: page faults
and mappings).
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np


class _TimedPipeline:
    """A RobotPipeline whose finish_step is timed; everything else passes through."""

    def __init__(self, pipeline, times: list) -> None:
        self._pipeline = pipeline
        self._times = times

    def __getattr__(self, name: str):
        return getattr(self._pipeline, name)

    def finish_step(self, state, **kwargs):
        particles = len(self._pipeline.filter.particles)
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            return self._pipeline.finish_step(state, **kwargs)
        finally:
            self._times.append((particles, time.perf_counter() - wall, time.thread_time() - cpu))


def run(steps: int, seed: int) -> dict:
    from deploy.config import RunConfig
    from deploy.run_setup import load_city, load_classifier, make_pipelines
    from deploy.sim.in_process import sim_step
    from deploy.step import advance_world
    from world.env import SwarmWorld

    config = RunConfig()
    city = load_city(config)
    world = SwarmWorld(city, config.world)
    times: list[tuple[int, float, float]] = []
    pipelines = {
        i: _TimedPipeline(p, times)
        for i, p in make_pipelines(config, city, load_classifier(config, city)).items()
    }
    start_size = int(
        round(config.agent.filter.resampling.kld_max_factor * config.agent.filter.n_particles)
    )
    usage = resource.getrusage(resource.RUSAGE_SELF)
    observations = world.reset(seed)
    for k in range(steps):
        if k > 0:
            observations, _ = advance_world(world, k, {})
        sim_step(
            world,
            pipelines,
            observations,
            oracle=False,
            n_landmarks=city.n_landmarks,
            snapshot=False,
            applied_events=[],
        )
    after = resource.getrusage(resource.RUSAGE_SELF)
    sizes = np.array([t[0] for t in times])
    wall = np.array([t[1] for t in times]) * 1e3
    cpu = np.array([t[2] for t in times]) * 1e3
    start = sizes == start_size

    def mean(values, mask):
        return float(values[mask].mean()) if mask.any() else None

    return {
        "steps": steps,
        "seed": seed,
        "robot_steps": int(len(times)),
        "global_start_particles": start_size,
        "global_start_robot_steps": int(start.sum()),
        "finish_step_ms_global_start": mean(wall, start),
        "finish_step_cpu_ms_global_start": mean(cpu, start),
        "finish_step_ms_after": mean(wall, ~start),
        "finish_step_cpu_ms_after": mean(cpu, ~start),
        "process_user_s": after.ru_utime - usage.ru_utime,
        "process_system_s": after.ru_stime - usage.ru_stime,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--steps", type=int, default=5, help="time steps of the run (default 5: all global start)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the world's seed (default 0)")
    parser.add_argument(
        "--malloc",
        default="agent",
        help="agent (an agent process's settings), untuned, or an mmap threshold in bytes",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    if args.malloc not in ("agent", "untuned") and not args.malloc.isdigit():
        parser.error(f"--malloc must be agent, untuned or a byte count, got {args.malloc!r}")
    from deploy.runtime.agent_memory import MMAP_THRESHOLD_BYTES, tune_malloc

    threshold = None
    if args.malloc != "untuned":
        threshold = MMAP_THRESHOLD_BYTES if args.malloc == "agent" else int(args.malloc)
        if not tune_malloc(threshold):
            parser.error("this C library has no glibc mallopt: --malloc untuned only")
    result = {"malloc_mmap_threshold_bytes": threshold, **run(args.steps, args.seed)}
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key}: {value:.2f}" if isinstance(value, float) else f"{key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
