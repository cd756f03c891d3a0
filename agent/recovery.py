"""Status (global | tracking | lost) and re-localization of one robot (fusion mode "coop").

A robot is
  - ``global`` from the start until its cloud first concentrates (dominant mass >= tracking_mass
    within the cluster radius of the estimate and largest position std <= tracking_std_m);
  - ``tracking`` while it is concentrated and nothing says it is wrong;
  - ``lost`` when
      (a) its views keep disagreeing with its map: the view score, an exponential average of
          log(mean likelihood of the cloud / mean likelihood of random free-space poses) of the
          fused vector, stays below lost_view_score for lost_after_steps steps; or
      (b) confident neighbours disagree with it: for conflict_after_steps steps in a row, the
          summed confidence of neighbours whose range disk it cannot be in (support probability
          < conflict_probability, both uncertainties counted) exceeds its own confidence and no
          confident neighbour supports it.
    It stays lost until it is concentrated again with a view score above lost_view_score.

A robot's first update (a start, or a restart into a running swarm) starts its cloud in the range
disks of its confident direct neighbours (``start_xy``, when there are any and
``start_from_neighbours``) instead of the whole map.

While global or lost, each step re-draws a fraction of the particles around the confident
neighbours' summaries (uniform in the disk of radius hops * rho, blurred by their covariance), and,
while lost, another fraction uniformly over free space; the re-drawn particles face the measured
yaw (magnetometer) +- sample_yaw_std_rad. A tracking robot is never re-drawn, so a confident but
wrong neighbour cannot move it; a lost robot says so (confidence 0) and is ignored by the others.

Confidence sent in the belief summary: the dominant mass when tracking, else 0.
"""

from __future__ import annotations

import math

import numpy as np

from agent.config import CooperationConfig, RecoveryConfig
from agent.cooperation import RangeNeighbour, support_probability


class RecoveryMonitor:
    """Per-robot status machine; ``observe`` once per step after the measurement update."""

    def __init__(
        self, config: RecoveryConfig, cooperation: CooperationConfig, comm_range_m: float
    ) -> None:
        # config checks itself (RecoveryConfig.__post_init__)
        self.config = config
        self.cooperation = cooperation
        self.comm_range_m = float(comm_range_m)
        self.status = "global"
        self.view_score = 0.0
        self.confidence = 0.0
        self._low_view_steps = 0
        self._conflict_steps = 0
        self.stats = {"lost_events": 0, "redrawn": 0, "neighbour_starts": 0}

    def reported_covariance(self, covariance: np.ndarray) -> np.ndarray:
        """The estimate's covariance as the robot reports it (estimate and belief summary): a copy
        with covariance_floor_m2 added to the x and y variances (model error of the map and the
        classifier)."""
        reported = np.array(covariance, dtype=np.float64)
        floor = self.config.covariance_floor_m2
        reported[0, 0] += floor
        reported[1, 1] += floor
        return reported

    def observe(
        self,
        view_log_ratio: float,
        mass: float,
        largest_std_m: float,
        position_m: np.ndarray,
        covariance_m2: np.ndarray,
        neighbours: list[RangeNeighbour],
    ) -> str:
        """Update the status from this step's view evidence, cloud shape and neighbour summaries."""
        cfg = self.config
        if math.isfinite(view_log_ratio):
            self.view_score += cfg.view_score_alpha * (view_log_ratio - self.view_score)
        self._low_view_steps = (
            self._low_view_steps + 1 if self.view_score < cfg.lost_view_score else 0
        )
        concentrated = mass >= cfg.tracking_mass and largest_std_m <= cfg.tracking_std_m
        my_confidence = mass if concentrated else 0.0
        conflict = support = 0.0
        for neighbour in neighbours:
            p = support_probability(
                position_m, covariance_m2, neighbour, self.comm_range_m, self.cooperation
            )
            if p < cfg.conflict_probability:
                conflict += neighbour.belief.confidence
            else:
                support += neighbour.belief.confidence
        disagreed = conflict > my_confidence and support == 0.0
        self._conflict_steps = self._conflict_steps + 1 if disagreed else 0
        if self.status == "tracking":
            if (
                self._low_view_steps >= cfg.lost_after_steps
                or self._conflict_steps >= cfg.conflict_after_steps
            ):
                self.status = "lost"
                self.stats["lost_events"] += 1
                self._low_view_steps = self._conflict_steps = 0
            elif not concentrated:
                self.status = "global"
        elif concentrated and self.view_score >= cfg.lost_view_score and not disagreed:
            self.status = "tracking"
        self.confidence = min(max(my_confidence, 0.0), 1.0) if self.status == "tracking" else 0.0
        return self.status

    def redraw_poses(
        self,
        neighbours: list[RangeNeighbour],
        n_particles: int,
        yaw_rad: float,
        rng: np.random.Generator,
        sample_free,
    ) -> tuple[np.ndarray, int]:
        """Poses to put into the cloud this step (global / lost only): (M, 3) and how many are
        global.

        ``sample_free(n)`` draws n free-space poses (ParticleFilter.sample_free_poses); neighbour
        samples off free space are dropped. Yaw ~ measured yaw + N(0, sample_yaw_std_rad).
        """
        cfg = self.config
        parts = []
        if self.status in ("global", "lost") and neighbours and cfg.neighbour_sample_fraction > 0:
            per = max(1, int(round(cfg.neighbour_sample_fraction * n_particles / len(neighbours))))
            parts = [self._in_range_disk(neighbour, per, rng) for neighbour in neighbours]
        n_global = 0
        if self.status == "lost" and cfg.global_sample_fraction > 0:
            n_global = max(1, int(round(cfg.global_sample_fraction * n_particles)))
        xy = np.concatenate(parts) if parts else np.zeros((0, 2))
        poses = np.column_stack([xy, np.zeros(len(xy))])
        if n_global:
            poses = np.concatenate([poses, sample_free(n_global)])
        if len(poses):
            poses[:, 2] = yaw_rad + rng.normal(0.0, cfg.sample_yaw_std_rad, len(poses))
            poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
        self.stats["redrawn"] += len(poses)
        return poses, n_global

    def start_xy(
        self, neighbours: list[RangeNeighbour], n: int, rng: np.random.Generator
    ) -> np.ndarray:
        """(n, 2) positions for a first cloud: an equal share in the range disk of each direct
        (one-hop) neighbour, blurred by its covariance; empty without direct neighbours."""
        direct = [neighbour for neighbour in neighbours if neighbour.hops == 1]
        if not direct or n < 1:
            return np.zeros((0, 2))
        shares = np.full(len(direct), n // len(direct))
        shares[: n % len(direct)] += 1
        return np.concatenate(
            [self._in_range_disk(nb, int(k), rng) for nb, k in zip(direct, shares, strict=True)]
        )

    def _in_range_disk(
        self, neighbour: RangeNeighbour, count: int, rng: np.random.Generator
    ) -> np.ndarray:
        """(count, 2): uniform in the disk of radius hops * rho around the neighbour's summary,
        blurred by its covariance."""
        radius = neighbour.hops * self.comm_range_m
        r = radius * np.sqrt(rng.uniform(0.0, 1.0, count))
        angle = rng.uniform(-np.pi, np.pi, count)
        blur = rng.multivariate_normal(
            np.zeros(2), np.asarray(neighbour.belief.covariance_m2), count, method="eigh"
        )
        return (
            neighbour.belief.position_m
            + np.column_stack([r * np.cos(angle), r * np.sin(angle)])
            + blur
        )
