"""The in-process reference swarm: the world and n RobotPipelines in one process, in lockstep.

The step order and the step record are deploy.step's (the distributed ``swarm run`` reproduces
them bit for bit); ``sim_step`` runs the robots' part of a step in this process.

``oracle_label`` is the true label of robot i, and only in ``oracle`` fusion mode: the one place
ground truth reaches a pipeline (an in-process baseline, never in the distributed run).
"""

from __future__ import annotations

import time
from pathlib import Path

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from agent.gossip import run_lockstep_gossip
from deploy.config import RunConfig
from deploy.run_setup import load_city, load_classifier, make_pipelines, run_metadata
from deploy.runs.recorder import Recorder
from deploy.runs.run_log import RunLog, RunLogBuilder, snapshot_steps, subsample_particles
from deploy.step import StepRecord, advance_world, events_by_step, robot_counters, step_record
from world.env import SwarmWorld
from world.link_events import LinkEvent


def sim_step(
    world,
    pipelines: dict,
    observations: dict,
    *,
    oracle: bool,
    n_landmarks: int,
    snapshot: bool,
    applied_events: list[dict],
) -> StepRecord:
    """One time step in process: begin_step -> lockstep gossip -> finish_step -> StepRecord
    (deploy.step)."""
    truth = world.ground_truth()
    alive_ids = sorted(int(i) for i in observations)
    states = {i: pipelines[i].begin_step(observations[i]) for i in alive_ids}
    run_lockstep_gossip(states)
    estimates = {
        i: pipelines[i].finish_step(
            states[i], oracle_label=int(truth.labels[i]) if oracle else None
        )
        for i in alive_ids
    }
    particles = None
    if snapshot and 0 in pipelines and 0 in estimates:
        particles = subsample_particles(pipelines[0].filter.particles)
    counters = {i: robot_counters(state) for i, state in states.items()}
    return step_record(truth, estimates, counters, n_landmarks, particles, applied_events)


def run_in_process(
    config: RunConfig,
    out_dir: str | Path | None,
    progress: bool = True,
    events: list[LinkEvent] | None = None,
    record: bool = True,
    classifier=None,
    images: bool = True,
    live_port: int | None = None,
) -> RunLog:
    """Run the swarm; with out_dir, record ``run.mcap`` there step by step. Returns the RunLog.

    ``classifier``: an object with ``predict(image)`` and ``n_classes`` (tests); None loads
    ``config.model_path`` (or the shipped model). ``images``: camera frames in run.mcap;
    ``live_port``: serve the recording's channels live (``deploy.viewer.live``).
    """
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
        recorder = Recorder(
            Path(out_dir) / "run.mcap", metadata, images=images, live_port=live_port
        )
    scheduled = events_by_step(events)

    bar = _progress_bar(progress, config.steps)
    started = time.perf_counter()
    try:
        observations = world.reset(config.seed)
        for k in range(config.steps):
            applied = []
            if k > 0:
                observations, applied = advance_world(world, k, scheduled)
            record_k = sim_step(
                world,
                pipelines,
                observations,
                oracle=oracle,
                n_landmarks=city.n_landmarks,
                snapshot=k in snapshots,
                applied_events=applied,
            )
            builder.add(record_k)
            if recorder is not None:
                recorder.write_step(record_k, {i: obs.image for i, obs in observations.items()})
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
            self._progress = Progress(
                TextColumn("sim"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
            )
            self._progress.start()
            self._task = self._progress.add_task("steps", total=total)

    def advance(self, step: int) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=step + 1)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
