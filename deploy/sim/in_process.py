"""The in-process reference swarm: the world and n RobotPipelines in one process, in lockstep.

Step order (the reference the distributed ``swarm run`` reproduces bit for bit)::

    observations = world.reset(seed)                        # step 0
    for k in 0 .. steps-1:
        if k > 0:
            apply scheduled link events of step k to world.links
            observations = world.step()                     # step k
        sim_step(...):
            truth = world.ground_truth()
            states[i] = pipelines[i].begin_step(observations[i])     for alive i, ascending id
            run_lockstep_gossip(states)
            estimates[i] = pipelines[i].finish_step(states[i], oracle_label)   ascending id
            -> StepRecord (truth + estimates [+ robot 0's particles at snapshot steps])

``oracle_label`` is the true label of robot i, and only in ``oracle`` fusion mode: the one place
ground truth reaches a pipeline (an in-process baseline, never in the distributed run).
Link events apply from the next world step (``LinkOverrides``), so an event has step >= 1.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from deploy.config import ConfigError, RunConfig
from deploy.runs.run_log import (RunLog, RunLogBuilder, StepRecord, probs_to_label, snapshot_steps,
                            subsample_particles)
from world.link_events import LinkEvent

# ---- building the swarm -----------------------------------------------------------------------
def load_city(config: RunConfig):
    from world.default_map import default_city
    from world.map_file import load_map
    return default_city() if config.map_path is None else load_map(config.map_path)


def pin_compute_threads(n_threads: int) -> None:
    """One thread per agent process (config.agent.torch_threads, default 1) for BLAS / OpenMP (via
    threadpoolctl, also for libraries loaded later: they are limited again on each call here) and
    OpenCV (the CNN). Two OpenBLAS threads stalled estimate() 21x when the other core was busy, and
    several agents share a board's cores anyway."""
    import cv2
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=n_threads)
    cv2.setNumThreads(n_threads)


def load_classifier(config: RunConfig, city):
    """The CNN (ONNX via cv2.dnn, no torch); pins this process to config.agent.torch_threads threads first
    (both `swarm sim` and every agent process of `swarm run` load their classifier here)."""
    from agent.classifier import LandmarkClassifier, default_model_path
    pin_compute_threads(config.agent.torch_threads)
    model_path = Path(config.model_path) if config.model_path is not None else Path(default_model_path())
    if not (model_path.is_file() or model_path.with_suffix(".onnx").is_file()):
        raise ConfigError(f"{model_path}: classifier model not found (train one with `swarm classifier train`)")
    return LandmarkClassifier.load(model_path, city, threads=config.agent.torch_threads,   # ONNX via cv2.dnn
                                   camera=config.world.camera)


def make_pipelines(config: RunConfig, city, classifier) -> dict:
    from agent.robot import RobotPipeline
    return {i: RobotPipeline(i, city, config.agent, classifier, config.seed, config.world.time_step_s,
                             config.world.comm_range_m)
            for i in range(config.world.n_robots)}


def run_metadata(config: RunConfig, city, events: list[LinkEvent], mode: str = "in_process") -> dict:
    """Everything a RunLog / recording needs besides the per-step data (JSON-safe)."""
    return {
        "config": config.to_dict(),
        "seed": config.seed,
        "fusion": config.agent.fusion.mode,
        "n_robots": config.world.n_robots,
        "steps": config.steps,
        "time_step_s": config.world.time_step_s,
        "map_id": city.map_id,
        "map_name": city.name,
        "map": {
            "id": city.map_id, "name": city.name, "bounds": [float(v) for v in city.bounds],
            "buildings": [{"id": int(b.id), "name": b.name,
                           "footprint": np.asarray(b.footprint, dtype=float).tolist(),
                           "height_m": float(b.height_m), "rgb": [int(c) for c in b.appearance.base_rgb]}
                          for b in city.buildings],
        },
        "link_events": [e.to_dict() for e in events],
        "mode": mode,
    }


# ---- one lockstep step ------------------------------------------------------------------------
def sim_step(world, pipelines: dict, observations: dict, *, oracle: bool, n_landmarks: int,
             snapshot: bool, applied_events: list[dict]) -> StepRecord:
    """One time step of the swarm: begin_step -> lockstep gossip -> finish_step -> StepRecord."""
    from agent.gossip import run_lockstep_gossip

    truth = world.ground_truth()
    n = len(world.possible_agents)
    alive_ids = sorted(int(i) for i in observations)
    states = {i: pipelines[i].begin_step(observations[i]) for i in alive_ids}
    rounds = run_lockstep_gossip(states)
    estimates = {i: pipelines[i].finish_step(states[i], oracle_label=int(truth.labels[i]) if oracle else None)
                 for i in alive_ids}

    est_poses = np.full((n, 3), np.nan)
    est_cov = np.full((n, 3, 3), np.nan)
    own = np.full(n, -2, dtype=np.int64)
    fused = np.full(n, -2, dtype=np.int64)
    owners: list[list[int]] = [[] for _ in range(n)]
    status = [""] * n
    for i, est in estimates.items():
        status[i] = est.status
        est_poses[i] = est.pose
        est_cov[i] = est.covariance
        own[i] = probs_to_label(est.own_probs, n_landmarks)
        fused[i] = probs_to_label(est.fused_probs, n_landmarks)
        owners[i] = [int(o) for o in est.fused_owners]
    alive = np.asarray(truth.alive, dtype=bool)
    counters = {"rounds": int(rounds),
                "entries_known": int(sum(len(s.known_entries()) for s in states.values()))}
    for state in states.values():
        for reason, count in state.drops.items():
            counters[f"drops_{reason}"] = counters.get(f"drops_{reason}", 0) + int(count)
    particles = None
    if snapshot and 0 in pipelines and 0 in estimates:
        particles = subsample_particles(pipelines[0].filter.particles)
    return StepRecord(
        step=int(truth.step), time_s=float(truth.time_s),
        true_poses=np.asarray(truth.poses, dtype=float), true_labels=np.asarray(truth.labels, dtype=np.int64),
        alive=alive, adjacency=np.asarray(truth.adjacency, dtype=bool), components=truth.components,
        est_poses=est_poses, est_covariances=est_cov, own_labels=own, fused_labels=fused,
        fused_owners=owners, gossip_counters=counters, link_events=applied_events, particles=particles,
        status=status)


# ---- the whole run ----------------------------------------------------------------------------
def run_in_process(config: RunConfig, out_dir: str | Path | None, progress: bool = True,
                   events: list[LinkEvent] | None = None, record: bool = True, classifier=None,
                   images: bool = True, live_port: int | None = None) -> RunLog:
    """Run the swarm; with out_dir, record ``run.mcap`` there step by step. Returns the RunLog.

    ``classifier``: an object with ``predict(image)`` and ``n_classes`` (tests); None loads
    ``config.model_path`` (or the shipped model). ``images``: camera frames in run.mcap;
    ``live_port``: serve the recording's channels live (``deploy.viewer.live``).
    """
    from deploy.runs.recorder import Recorder
    from world.env import SwarmWorld

    config.validate()
    if live_port is not None and (out_dir is None or not record):
        raise ValueError("the live view serves the recording: it needs out_dir and record=True")
    events = list(events or [])
    city = load_city(config)
    if classifier is None:
        classifier = load_classifier(config, city)
    world = SwarmWorld(city, config.world)
    pipelines = make_pipelines(config, city, classifier)
    metadata = run_metadata(config, city, events)
    builder = RunLogBuilder(metadata)
    snapshots = set(snapshot_steps(config.steps))
    oracle = config.agent.fusion.mode == "oracle"
    recorder = None
    if out_dir is not None and record:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        recorder = Recorder(Path(out_dir) / "run.mcap", metadata, images=images, live_port=live_port)
    by_step: dict[int, list[LinkEvent]] = {}
    for event in events:
        by_step.setdefault(event.step, []).append(event)

    bar = _progress_bar(progress, config.steps)
    started = time.perf_counter()
    try:
        observations = world.reset(config.seed)
        for k in range(config.steps):
            applied = []
            if k > 0:
                for event in by_step.get(k, []):
                    event.apply(world.links)
                    applied.append(event.to_dict())
                observations = world.step()
            step_record = sim_step(world, pipelines, observations, oracle=oracle,
                                   n_landmarks=city.n_landmarks, snapshot=k in snapshots,
                                   applied_events=applied)
            builder.add(step_record)
            if recorder is not None:
                recorder.write_step(step_record, {i: obs.image for i, obs in observations.items()})
            bar.advance(k)
    finally:
        bar.close()
        if recorder is not None:
            recorder.close()
    log = builder.build()
    log.metadata["wall_time_s"] = time.perf_counter() - started
    return log


class _progress_bar:
    """A rich progress bar (or nothing)."""

    def __init__(self, enabled: bool, total: int) -> None:
        self._progress = None
        if enabled:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)
            self._progress = Progress(TextColumn("sim"), BarColumn(), MofNCompleteColumn(),
                                      TimeElapsedColumn(), TimeRemainingColumn())
            self._progress.start()
            self._task = self._progress.add_task("steps", total=total)

    def advance(self, step: int) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=step + 1)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
