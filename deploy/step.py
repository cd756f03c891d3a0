"""One step of the swarm, defined once: `swarm sim` runs it in one process, `swarm run` over Zenoh.

Step order (the distributed run reproduces the in-process one bit for bit)::

    observations = world.reset(seed)                               # step 0
    for k in 0 .. steps-1:
        if k > 0:
            observations, applied = advance_world(world, k, events)  # link events of step k,
                                                                     world.step()
        for alive i, ascending id:   states[i] = pipelines[i].begin_step(observations[i])
        gossip until every state is done   (agent.gossip.run_lockstep_gossip | Zenoh, same rounds)
        for alive i, ascending id:   estimates[i] = pipelines[i].finish_step(states[i])
        record = step_record(world.ground_truth(), estimates, counters, ...)

Link events apply from the next world step (``LinkOverrides``), so an event has step >= 1; in the
distributed run the world's link commands join the scheduled events of their ``at_step``.

Counters of one robot's step (``robot_counters``; the agent process sends them in its EstimateMsg):
``gossip_rounds`` (rounds the robot took part in), ``entries_known`` (gossip entries it holds) and
``gossip_drop_<reason>`` (messages its GossipState refused). The step record sums them over the
robots (``gossip_rounds``: the maximum); the world process adds its own as ``world_<name>``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from world.city_map import NONE_LABEL
from world.link_events import LinkEvent

GOSSIP_ROUNDS = "gossip_rounds"
ENTRIES_KNOWN = "entries_known"
GOSSIP_DROP_PREFIX = "gossip_drop_"
MISSING_LABEL = -2  # the robot produced no estimate at this step


@dataclass
class StepRecord:
    """What one lockstep step produced (ground truth + every robot's estimate)."""

    step: int
    time_s: float
    true_poses: np.ndarray  # (n, 3)
    true_labels: np.ndarray  # (n,)
    alive: np.ndarray  # (n,) bool
    adjacency: np.ndarray  # (n, n) bool
    components: list  # list of lists of ids
    est_poses: np.ndarray  # (n, 3) NaN where missing
    est_covariances: np.ndarray  # (n, 3, 3) NaN where missing
    own_labels: np.ndarray  # (n,)
    fused_labels: np.ndarray  # (n,)
    fused_owners: list  # per robot: list of ids ([] where missing)
    gossip_counters: dict = field(default_factory=dict)
    link_events: list = field(default_factory=list)  # events applied before this step
    particles: np.ndarray | None = None  # robot 0's (subsampled) particles at snapshot steps
    # per robot: one of STATUSES, "" where missing (None: all "tracking")
    status: list | None = None


def probs_to_label(probs: np.ndarray | None, n_landmarks: int) -> int:
    """Argmax of a probability vector as a building id; the extra last class is NONE_LABEL."""
    if probs is None:
        return MISSING_LABEL
    best = int(np.argmax(np.asarray(probs)))
    return best if best < n_landmarks else NONE_LABEL


def events_by_step(events: Iterable[LinkEvent]) -> dict[int, list[LinkEvent]]:
    """Scheduled link events grouped by the step they apply at (file order kept within a step)."""
    by_step: dict[int, list[LinkEvent]] = {}
    for event in events:
        by_step.setdefault(event.step, []).append(event)
    return by_step


def advance_world(
    world, step: int, scheduled: Mapping[int, list[LinkEvent]]
) -> tuple[dict, list[dict]]:
    """Apply the link events of ``step`` to ``world.links``, then ``world.step()`` (step >= 1).

    Returns the robots' observations and the applied events (as recorded)."""
    applied = []
    for event in scheduled.get(step, []):
        event.apply(world.links)
        applied.append(event.to_dict())
    return world.step(), applied


def robot_counters(state) -> dict[str, int]:
    """One robot's gossip counters of a step, from its finished ``agent.gossip.GossipState``."""
    counters = {GOSSIP_ROUNDS: int(state.round + 1), ENTRIES_KNOWN: len(state.known_entries())}
    for reason, count in state.drops.items():
        counters[f"{GOSSIP_DROP_PREFIX}{reason}"] = int(count)
    return counters


def step_counters(per_robot: Mapping[int, Mapping[str, int]]) -> dict[str, int]:
    """The step's gossip counters: ``gossip_rounds`` is the maximum over robots, the rest are
    sums."""
    counters = {GOSSIP_ROUNDS: 0, ENTRIES_KNOWN: 0}
    for _, robot in sorted(per_robot.items()):
        counters[GOSSIP_ROUNDS] = max(counters[GOSSIP_ROUNDS], int(robot.get(GOSSIP_ROUNDS, 0)))
        counters[ENTRIES_KNOWN] += int(robot.get(ENTRIES_KNOWN, 0))
        for name, value in robot.items():
            if name.startswith(GOSSIP_DROP_PREFIX):
                counters[name] = counters.get(name, 0) + int(value)
    return counters


def step_record(
    truth,
    estimates: Mapping,
    counters: Mapping[int, Mapping[str, int]],
    n_landmarks: int,
    particles: np.ndarray | None = None,
    applied_events: list[dict] | None = None,
    world_counters: Mapping[str, int] | None = None,
) -> StepRecord:
    """The StepRecord of one step: the world's truth and every robot's estimate.

    ``estimates``: robot id -> an estimate with ``status``, ``pose``, ``covariance``, ``own_probs``,
    ``fused_probs`` and ``fused_owners`` (agent.robot's estimate or the wire EstimateMsg);
    ``counters``: robot id -> ``robot_counters`` of that robot; ``particles``: robot 0's
    (subsampled) particles at snapshot steps; ``world_counters`` are recorded as ``world_<name>``.
    """
    n = len(truth.alive)
    est_poses = np.full((n, 3), np.nan)
    est_cov = np.full((n, 3, 3), np.nan)
    own = np.full(n, MISSING_LABEL, dtype=np.int64)
    fused = np.full(n, MISSING_LABEL, dtype=np.int64)
    owners: list[list[int]] = [[] for _ in range(n)]
    status = [""] * n
    for i, est in sorted(estimates.items()):
        status[i] = est.status
        est_poses[i] = est.pose
        est_cov[i] = est.covariance
        own[i] = probs_to_label(est.own_probs, n_landmarks)
        fused[i] = probs_to_label(est.fused_probs, n_landmarks)
        owners[i] = [int(o) for o in est.fused_owners]
    gossip = step_counters(counters)
    for name, value in (world_counters or {}).items():
        gossip[f"world_{name}"] = int(value)
    return StepRecord(
        step=int(truth.step),
        time_s=float(truth.time_s),
        true_poses=np.asarray(truth.poses, dtype=float),
        true_labels=np.asarray(truth.labels, dtype=np.int64),
        alive=np.asarray(truth.alive, dtype=bool),
        adjacency=np.asarray(truth.adjacency, dtype=bool),
        components=truth.components,
        est_poses=est_poses,
        est_covariances=est_cov,
        own_labels=own,
        fused_labels=fused,
        fused_owners=owners,
        gossip_counters=gossip,
        link_events=list(applied_events or []),
        particles=None if particles is None else np.asarray(particles, dtype=float),
        status=status,
    )
