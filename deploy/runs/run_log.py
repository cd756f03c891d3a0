"""RunLog: everything a run produced, per step, in plain numpy arrays.

A RunLog is built step by step (``RunLogBuilder``) by the in-process sim, the distributed run
and the MCAP reader, and is the only input of ``deploy.runs.metrics`` and ``deploy.runs.figures``.

Shapes (K recorded steps, n robots):
    step (K,) int, time_s (K,)
    true_poses (K, n, 3), true_labels (K, n)         ground truth (x, y, yaw), building id or -1
    alive (K, n) bool                                robot was in the swarm at that step
    est_poses (K, n, 3), est_covariances (K, n, 3, 3)   NaN where a robot had no estimate
    own_labels, fused_labels (K, n)                  argmax of own / fused probabilities as a
                                                     building id, NONE_LABEL for the "none" class,
                                                     MISSING_LABEL where there was no estimate
    adjacency (K, n, n) bool                         communication graph actually used
    status (K, n) int                                STATUSES index (global, tracking, lost), -1
                                                     where missing
    fused_owners[k][i], components[k]                lists of robot ids
    gossip_counters[k]                               dict of ints (deploy.step: gossip_rounds,
                                                     entries_known, ...)
    link_events                                      list of {"step", "action", "pair"|"groups"}
    particle_snapshots                               {step: (M, 3)} robot 0's particles, M <= 1000
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from deploy.step import StepRecord
from protocol.limits import MAX_SNAPSHOT_PARTICLES
from world.checks import STATUSES  # EstimateMsg.status; index = RunLog.status code

SNAPSHOT_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


def snapshot_steps(steps: int) -> list[int]:
    """Step indices at 0/25/50/75/100 % of a run of ``steps`` steps (0-based, deduplicated)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return sorted({int(round(f * (steps - 1))) for f in SNAPSHOT_FRACTIONS})


def subsample_particles(particles: np.ndarray, limit: int = MAX_SNAPSHOT_PARTICLES) -> np.ndarray:
    """At most ``limit`` particles, evenly strided (deterministic, no random draw)."""
    p = np.asarray(particles, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"particles must have shape (N, 3), got {p.shape}")
    if len(p) <= limit:
        return p.copy()
    index = np.linspace(0, len(p) - 1, limit).round().astype(np.int64)
    return p[index]


@dataclass
class RunLog:
    metadata: dict
    step: np.ndarray
    time_s: np.ndarray
    true_poses: np.ndarray
    true_labels: np.ndarray
    alive: np.ndarray
    est_poses: np.ndarray
    est_covariances: np.ndarray
    own_labels: np.ndarray
    fused_labels: np.ndarray
    adjacency: np.ndarray
    status: np.ndarray | None = None
    fused_owners: list = field(default_factory=list)
    components: list = field(default_factory=list)
    gossip_counters: list = field(default_factory=list)
    link_events: list = field(default_factory=list)
    particle_snapshots: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.step.shape[0])

    @property
    def n_robots(self) -> int:
        return int(self.metadata["n_robots"])

    @property
    def fusion(self) -> str:
        return str(self.metadata["fusion"])

    @property
    def seed(self) -> int:
        return int(self.metadata["seed"])


def status_codes(record: StepRecord, n: int) -> list[int]:
    """(n,) STATUSES index of each robot at a step; -1 without an estimate ("tracking" if not
    recorded)."""
    has = ~np.isnan(np.asarray(record.est_poses, dtype=float)).any(axis=1)
    names = record.status if record.status is not None else ["tracking"] * n
    return [STATUSES.index(names[i]) if has[i] and names[i] in STATUSES else -1 for i in range(n)]


class RunLogBuilder:
    """Collects StepRecords into a RunLog."""

    def __init__(self, metadata: dict) -> None:
        for key in ("n_robots", "fusion", "seed"):
            if key not in metadata:
                raise ValueError(f"run metadata needs {key!r}")
        self.metadata = dict(metadata)
        self.records: list[StepRecord] = []

    def add(self, record: StepRecord) -> None:
        n = int(self.metadata["n_robots"])
        if np.shape(record.true_poses) != (n, 3) or np.shape(record.est_poses) != (n, 3):
            raise ValueError(f"step {record.step}: poses must have shape ({n}, 3)")
        self.records.append(record)

    def build(self) -> RunLog:
        n = int(self.metadata["n_robots"])
        recs = self.records

        def stack(name: str, shape: tuple, dtype) -> np.ndarray:
            if not recs:
                return np.zeros((0, *shape), dtype=dtype)
            return np.stack([np.asarray(getattr(r, name), dtype=dtype) for r in recs])

        return RunLog(
            metadata=dict(self.metadata),
            step=np.array([r.step for r in recs], dtype=np.int64),
            time_s=np.array([r.time_s for r in recs], dtype=float),
            true_poses=stack("true_poses", (n, 3), float),
            true_labels=stack("true_labels", (n,), np.int64),
            alive=stack("alive", (n,), bool),
            est_poses=stack("est_poses", (n, 3), float),
            est_covariances=stack("est_covariances", (n, 3, 3), float),
            own_labels=stack("own_labels", (n,), np.int64),
            fused_labels=stack("fused_labels", (n,), np.int64),
            adjacency=stack("adjacency", (n, n), bool),
            status=np.array([status_codes(r, n) for r in recs], dtype=np.int64).reshape(
                len(recs), n
            ),
            fused_owners=[[list(map(int, o)) for o in r.fused_owners] for r in recs],
            components=[[list(map(int, c)) for c in r.components] for r in recs],
            gossip_counters=[dict(r.gossip_counters) for r in recs],
            link_events=[dict(e) for r in recs for e in r.link_events],
            particle_snapshots={
                r.step: np.asarray(r.particles, dtype=float)
                for r in recs
                if r.particles is not None
            },
        )
