"""Where a real-map step's time goes: `python -m deploy.bench.real_map --map M --model P [--steps
N] [--seed S] [--fusion F] [--json]`.

Runs the step of `swarm sim` (deploy.step's order: world step with camera images, begin_step = CNN
+ time update, lockstep gossip, finish_step = fusion + measurement update + resampling and
injection + estimate + status, the recorder with images) for N steps and prints the CPU time of
this process (time.process_time: less sensitive to other jobs on a shared machine than wall time)
per phase, in total and per step, with the set-up (map, model, compiled kernels, first clouds)
apart, and robot 0's cloud size over the run (the global start's 20,000 particles cost ~10x a
converged cloud's 2000). The figures `swarm sim` draws at the end are not included.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from agent.gossip import run_lockstep_gossip
from deploy.config import RunConfig
from deploy.run_setup import load_city, load_classifier, make_pipelines, run_metadata
from deploy.runs.recorder import Recorder
from deploy.step import robot_counters, step_record
from world.env import SwarmWorld

PHASES = (
    "setup",
    "world step + render",
    "begin_step (CNN, predict)",
    "gossip",
    "finish_step (fuse, update, estimate, status)",
    "record",
)


def bench(config: RunConfig, out_dir: Path) -> dict:
    """CPU seconds per phase (PHASES) of a config.steps run, and robot 0's cloud sizes."""
    cpu = defaultdict(float)
    clock = time.process_time
    start = clock()
    city = load_city(config)
    classifier = load_classifier(config, city)
    world = SwarmWorld(city, config.world)
    pipelines = make_pipelines(config, city, classifier)
    recorder = Recorder(out_dir / "run.mcap", run_metadata(config, city, []), images=True)
    cpu["setup"] += clock() - start
    cloud = []
    try:
        for k in range(config.steps):
            start = clock()
            observations = world.reset(config.seed) if k == 0 else world.step()
            cpu["world step + render"] += clock() - start
            start = clock()
            states = {i: pipelines[i].begin_step(observations[i]) for i in observations}
            cpu["begin_step (CNN, predict)"] += clock() - start
            start = clock()
            run_lockstep_gossip(states)
            cpu["gossip"] += clock() - start
            start = clock()
            estimates = {i: pipelines[i].finish_step(states[i]) for i in observations}
            cpu["finish_step (fuse, update, estimate, status)"] += clock() - start
            cloud.append(len(pipelines[0].filter.particles))
            start = clock()
            counters = {i: robot_counters(state) for i, state in states.items()}
            record = step_record(
                world.ground_truth(), estimates, counters, city.n_landmarks, None, []
            )
            recorder.write_step(record, {i: o.image for i, o in observations.items()})
            cpu["record"] += clock() - start
    finally:
        recorder.close()
    return {
        "map": city.name,
        "steps": config.steps,
        "robots": config.world.n_robots,
        "fusion": config.agent.fusion.mode,
        "cpu_s": {phase: round(cpu[phase], 3) for phase in PHASES},
        "cpu_ms_per_step": {
            phase: round(1000.0 * cpu[phase] / config.steps, 2) for phase in PHASES[1:]
        },
        "total_cpu_s": round(sum(cpu.values()), 3),
        "robot0_particles": {"first": cloud[0], "max": max(cloud), "last": cloud[-1]},
        "robot0_steps_above_n_particles": sum(
            1 for n in cloud if n > config.agent.filter.n_particles
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", required=True, help="Map file (e.g. runs/helsinki-map.json).")
    parser.add_argument("--model", required=True, help="Classifier model for that map.")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--fusion", default="coop")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    config = RunConfig(
        seed=args.seed, steps=args.steps, map_path=args.map, model_path=args.model
    ).replace(**{"agent.fusion.mode": args.fusion})
    with tempfile.TemporaryDirectory() as tmp:
        try:
            result = bench(config, Path(tmp))
        except (ValueError, OSError) as error:  # a missing or bad map / model: one line
            parser.error(str(error))
    if args.json:
        print(json.dumps(result))
        return
    total = result["total_cpu_s"]
    for phase in PHASES:
        seconds = result["cpu_s"][phase]
        per_step = result["cpu_ms_per_step"].get(phase)
        text = "" if per_step is None else f"{per_step:8.1f} ms/step"
        print(f"{phase:46s} {seconds:7.2f} s CPU {100 * seconds / total:5.1f} % {text}")
    print(
        f"total {total:.1f} s CPU, {result['steps']} steps, {result['robots']} robots; robot 0's "
        f"cloud {result['robot0_particles']}"
    )


if __name__ == "__main__":
    main()
