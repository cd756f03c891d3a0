"""Particle filter of section 3.3: time update eq (17), measurement update eqs (18)-(20), estimate eq (21).

Robustness beyond the paper (each a documented FilterConfig number):
  - likelihood floor in the measurement model (a single misidentification cannot kill good particles);
  - resampling only when N_eff < resample_ess_fraction * N (the paper: "not every update"), then
    roughening (small Gaussian jitter) against sample impoverishment;
  - KLD-sampling (Fox 2003) when kld_max_factor > 1: the global start has kld_max_factor * n_particles
    (20000 by default: with 2000 uniform particles, ~0.5 fall within 1.5 m and 0.1 rad of the true pose, so the
    first views often locked the cloud on a wrong mode); each resampling keeps as many particles as
    the occupied (x, y, yaw) bins need, down to n_particles once converged;
  - the estimate is the weighted mean of the dominant mode (estimator "cluster", a deviation from
    eq 21, which stays available as estimator "mean"), so a multimodal cloud does not give a pose
    between its modes, inside a building;
  - augmented MCL (Thrun, Burgard & Fox, Probabilistic Robotics 8.3.5; as nav2_amcl): w_slow / w_fast
    are slow / fast averages of the measurement likelihood, and at resampling a fraction
    max(0, 1 - w_fast / w_slow) (capped) of particles is replaced by uniform free-space poses. The
    likelihood is taken relative to that of random free-space reference poses, so a view that is
    uninformative for every pose (e.g. "no building") does not look like a divergence. Gentle by
    default (at most 5 %, slow w_fast, only when the cloud explains the views no better than random
    poses): the ~77 % classifier misreads some views for many steps in a row, and with the former
    10 % / fast setting injected particles facing the misread landmark won (20 m jumps); with no
    injection at all a cloud locked on a 90-degree-rotated street never came back;
  - log-weights renormalised by logsumexp after every update; all -inf/NaN -> uniform (never happens
    with finite likelihoods, but the filter never returns NaN).
"""
from __future__ import annotations

import numpy as np

from agent.config import FilterConfig
from agent.measurement_model import FacadeMeasurementModel
from agent.motion_model import UnicycleMotionModel
from agent.resampling import ESSResampler, SystematicResampler, kld_sample_size, normalise_log_weights
from agent.validation import check_yaw
from world.city_map import CityMap, MapError
from world.geometry import wrap_angle

_MAX_REJECTION_ROUNDS = 100
_MEAN_SHIFT_STEPS = 3
_DENSE_CLUSTER_CELLS = 1 << 16     # estimate: a dense mode-seeking grid up to this many cells


def _logsumexp(values: np.ndarray) -> float:
    top = float(np.max(values))
    return top + float(np.log(np.sum(np.exp(values - top))))


class ParticleFilter:
    """Particles (N, 3) = (x [m], y [m], yaw [rad]) with normalised log-weights (N,)."""

    def __init__(self, city: CityMap, filter_config: FilterConfig, rng: np.random.Generator) -> None:
        if filter_config.n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {filter_config.n_particles}")
        if filter_config.estimator not in FilterConfig.ESTIMATORS:
            raise ValueError(f"unknown estimator {filter_config.estimator!r}; expected one of {FilterConfig.ESTIMATORS}")
        if not (filter_config.cluster_cell_m > 0 and filter_config.cluster_radius_m > 0):
            raise ValueError(f"cluster_cell_m and cluster_radius_m must be > 0, got "
                             f"{filter_config.cluster_cell_m}, {filter_config.cluster_radius_m}")
        self.city = city
        self.config = filter_config
        self.rng = rng
        self.motion_model = UnicycleMotionModel(filter_config.odometry_v_std_mps, filter_config.odometry_eta_std_radps,
                                                filter_config.motion_heading_rule)
        self.measurement_model = FacadeMeasurementModel(city, filter_config)
        self.resampler = ESSResampler(SystematicResampler(), filter_config.resample_ess_fraction)
        if not filter_config.kld_max_factor >= 1.0:
            raise ValueError(f"kld_max_factor must be >= 1, got {filter_config.kld_max_factor}")
        self.max_particles = int(round(filter_config.kld_max_factor * filter_config.n_particles))
        n = filter_config.n_particles
        self.particles = np.zeros((n, 3))
        self.log_weights = np.full(n, -np.log(n))
        self.reference_poses = np.zeros((0, 3))
        self.w_slow = self.w_fast = 1.0     # likelihood relative to random poses: 1 = no better than random
        self.stats = {"resampled": 0, "injected": 0, "weight_resets": 0}
        self.last_view_log_ratio = 0.0      # of the last update (see _view_log_ratio)

    # ---- initialisation -------------------------------------------------------------------
    def sample_free_poses(self, n: int) -> np.ndarray:
        """(n, 3) poses uniform over free space (bounds minus buildings), uniform yaw."""
        xmin, ymin, xmax, ymax = self.city.bounds
        accepted: list[np.ndarray] = []
        total = 0
        for _ in range(_MAX_REJECTION_ROUNDS):
            if total >= n:
                break
            batch = max(2 * (n - total), 64)
            xy = np.column_stack([self.rng.uniform(xmin, xmax, batch), self.rng.uniform(ymin, ymax, batch)])
            keep = xy[self.measurement_model.is_free(xy)]
            accepted.append(keep)
            total += len(keep)
        if total < n:
            raise MapError(f"map {self.city.name!r}: too little free space to sample {n} particles")
        xy = np.concatenate(accepted)[:n]
        yaw = self.rng.uniform(-np.pi, np.pi, n)
        return np.column_stack([xy, yaw])

    def initialize_global(self) -> None:
        """Uniform over free space with uniform yaw, equal weights (global localization); with
        kld_max_factor > 1 (KLD-sampling) the first cloud has kld_max_factor * n_particles."""
        n = self.max_particles
        self.particles = self.sample_free_poses(n)
        self.log_weights = np.full(n, -np.log(n))
        self.reference_poses = self.sample_free_poses(max(self.config.injection_reference_poses, 1))
        self.w_slow = self.w_fast = 1.0

    # ---- time update ----------------------------------------------------------------------
    def predict(self, v_mps: float, eta_radps: float, dt_s: float) -> None:
        """eq (17) for every particle."""
        self.particles = self.motion_model.predict(self.particles, v_mps, eta_radps, dt_s, self.rng)

    # ---- measurement update ---------------------------------------------------------------
    def update(self, probs: np.ndarray, yaw_rad: float | None = None,
               extra_log_likelihood: np.ndarray | None = None) -> None:
        """eqs (18)-(20) with the fused vector; optional magnetometer term; ESS resampling + injection.

        ``extra_log_likelihood`` (N,): a further finite per-particle term (the range likelihood of
        fusion mode "coop", agent/cooperation.py), added to the landmark term.
        """
        log_like = self.measurement_model.log_likelihood(self.particles, probs)
        self.last_view_log_ratio = self._view_log_ratio(log_like, probs)   # landmark term only
        if self.config.injection_max_fraction > 0:
            self._track_likelihood()
        if extra_log_likelihood is not None:
            extra = np.asarray(extra_log_likelihood, dtype=np.float64)
            if extra.shape != log_like.shape or not np.all(np.isfinite(extra)):
                raise ValueError(f"extra_log_likelihood must be {log_like.shape} and finite")
            log_like = log_like + extra
        if self.config.use_magnetometer:
            if yaw_rad is None:
                raise ValueError("use_magnetometer is on but update() got no yaw_rad")
            kappa = 1.0 / self.config.magnetometer_yaw_std_rad ** 2
            log_like = log_like + kappa * (np.cos(self.particles[:, 2] - check_yaw(yaw_rad)) - 1.0)  # von Mises
        log_posterior = self.log_weights + log_like                      # eq (20) in log space
        if not np.isfinite(log_posterior).any():                         # cannot happen with finite likelihoods
            self.stats["weight_resets"] += 1
        self.log_weights = normalise_log_weights(log_posterior)          # all -inf -> uniform
        inject_fraction = self.injection_fraction()
        if self.resampler.needs_resampling(self.log_weights) or inject_fraction * len(self.particles) >= 1.0:
            self._resample(inject_fraction)

    def _view_log_ratio(self, log_like: np.ndarray, probs: np.ndarray) -> float:
        """log(weighted mean likelihood of the cloud / mean likelihood of random free-space poses)."""
        log_average = _logsumexp(self.log_weights + log_like)          # weighted mean likelihood
        if len(self.reference_poses):
            reference_like = self.measurement_model.log_likelihood(self.reference_poses, probs)
            log_average -= _logsumexp(reference_like) - np.log(len(reference_like))
        return float(log_average)

    def _track_likelihood(self) -> None:
        """Augmented MCL averages of the likelihood relative to random free-space poses."""
        score = float(np.exp(np.clip(self.last_view_log_ratio, -50.0, 50.0)))
        self.w_slow += self.config.injection_alpha_slow * (score - self.w_slow)
        self.w_fast += self.config.injection_alpha_fast * (score - self.w_fast)

    def injection_fraction(self) -> float:
        """max(0, 1 - w_fast / max(w_slow, injection_min_score)), capped at injection_max_fraction.

        w_* are relative to random poses, so injection_min_score > 1 also injects when the filter has
        never explained the views clearly better than random guessing (wrong from the start).
        """
        reference = max(self.w_slow, self.config.injection_min_score)
        return float(min(max(0.0, 1.0 - self.w_fast / reference), self.config.injection_max_fraction))

    def _resample(self, inject_fraction: float) -> None:
        cfg = self.config
        if self.max_particles > cfg.n_particles:    # KLD-sampling: as many as the cloud's spread needs
            particles, log_weights = self.resampler.resampler.resample(self.particles, self.log_weights, self.rng,
                                                                       n_out=self.max_particles)
            particles = particles[self.rng.permutation(len(particles))]
            n = kld_sample_size(particles, (cfg.kld_bin_m, cfg.kld_bin_m, cfg.kld_bin_yaw_rad), cfg.kld_epsilon,
                                cfg.kld_z_quantile, cfg.n_particles)
            particles, log_weights = particles[:n], np.full(n, -np.log(n))
        else:
            particles, log_weights = self.resampler.resampler.resample(self.particles, self.log_weights, self.rng)
        n = len(particles)
        jitter = self.rng.normal(0.0, 1.0, (n, 3)) * [self.config.roughening_position_std_m,
                                                      self.config.roughening_position_std_m,
                                                      self.config.roughening_yaw_std_rad]
        particles = particles + jitter                                      # roughening
        particles[:, 2] = wrap_angle(particles[:, 2])
        n_inject = int(self.rng.binomial(n, inject_fraction)) if inject_fraction > 0 else 0
        if n_inject:
            slots = self.rng.choice(n, n_inject, replace=False)
            particles[slots] = self.sample_free_poses(n_inject)
            self.stats["injected"] += n_inject
        self.particles, self.log_weights = particles, log_weights
        self.stats["resampled"] += 1

    def insert_poses(self, poses: np.ndarray) -> int:
        """Replace randomly chosen particles by `poses` (those in free space), at the mean weight.

        Re-localization (agent/recovery.py): the new particles are a proposal, not posterior samples;
        they enter with weight 1/N (the others keep their relative weights) and are judged by the
        following measurement updates. Returns how many were inserted.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        poses = poses[self.measurement_model.is_free(poses[:, :2])][:len(self.particles)]
        if not len(poses):
            return 0
        n = len(self.particles)
        slots = self.rng.choice(n, len(poses), replace=False)
        particles = self.particles.copy()
        particles[slots] = poses
        particles[:, 2] = wrap_angle(particles[:, 2])
        log_weights = self.log_weights.copy()
        log_weights[slots] = -np.log(n)
        self.particles, self.log_weights = particles, normalise_log_weights(log_weights)
        self.stats["injected"] += len(poses)
        return len(poses)

    def mass_near(self, position_m: np.ndarray, radius_m: float) -> float:
        """Weight of the particles within radius_m of position_m (xy)."""
        delta = self.particles[:, :2] - np.asarray(position_m, dtype=np.float64)[:2]
        near = np.hypot(delta[:, 0], delta[:, 1]) <= radius_m
        return float(self.weights() @ near)

    # ---- estimate -------------------------------------------------------------------------
    def weights(self) -> np.ndarray:
        return np.exp(self.log_weights)

    def effective_sample_size(self) -> float:
        w = self.weights()
        return float(1.0 / np.sum(w * w))

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Pose (3,) and covariance (3, 3) of the cloud about that pose (yaw residuals wrapped).

        estimator "mean": eq (21), the weighted mean (circular mean for yaw). "cluster" (default, a
        documented deviation from eq 21): the weighted mean of the dominant mode only, so a
        multimodal cloud does not give a pose between its modes (inside a building); the covariance
        is still taken over the whole cloud, so it shows the other modes.
        """
        w = self.weights()
        w = w / w.sum()
        x, y, yaw = self.particles[:, 0], self.particles[:, 1], self.particles[:, 2]
        if self.config.estimator == "cluster":
            wm = w * self._dominant_cluster(w)
        else:
            wm = w
        wm = wm / wm.sum()
        # sums of elementwise products, not BLAS `@`: the same bits on any BLAS and thread count
        mean_x, mean_y = float(np.sum(wm * x)), float(np.sum(wm * y))           # eq (21) (over the cluster)
        mean_yaw = float(np.arctan2(np.sum(wm * np.sin(yaw)), np.sum(wm * np.cos(yaw))))
        pose = np.array([mean_x, mean_y, mean_yaw])
        residual = (x - mean_x, y - mean_y, wrap_angle(yaw - mean_yaw))
        covariance = np.empty((3, 3))
        for i in range(3):
            weighted = w * residual[i]
            for j in range(i, 3):
                covariance[i, j] = covariance[j, i] = np.sum(weighted * residual[j])
        return pose, covariance

    def _dominant_cluster(self, w: np.ndarray) -> np.ndarray:
        """(N,) bool: particles within cluster_radius_m of the heaviest mode of the xy cloud.

        The mode is seeded at the grid cell (cluster_cell_m) whose 3 x 3 neighbourhood holds most
        weight (ties: the first cell in x-major order), then moved by a few mean-shift steps (flat
        kernel of radius cluster_radius_m). On large maps only occupied cells and their neighbours
        are looked at (same sums, same answer), so the cost does not grow with the map's area.
        """
        cell_m, radius_m = self.config.cluster_cell_m, self.config.cluster_radius_m
        xmin, ymin, xmax, ymax = self.city.bounds
        nx = int(np.ceil((xmax - xmin) / cell_m)) + 1
        ny = int(np.ceil((ymax - ymin) / cell_m)) + 1
        x, y = self.particles[:, 0], self.particles[:, 1]
        ix = np.clip(((x - xmin) // cell_m).astype(np.int64), 0, nx - 1)
        iy = np.clip(((y - ymin) // cell_m).astype(np.int64), 0, ny - 1)
        offsets = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
        if nx * ny <= _DENSE_CLUSTER_CELLS:     # small map: one dense grid
            mass = np.bincount(ix * ny + iy, weights=w, minlength=nx * ny).reshape(nx, ny)
            padded = np.pad(mass, 1)
            box = sum(padded[1 + dx:1 + dx + nx, 1 + dy:1 + dy + ny] for dx, dy in offsets)
            best = int(np.argmax(box))
        else:                                   # large map: occupied cells and their neighbours only
            occupied, inverse = np.unique(ix * ny + iy, return_inverse=True)
            mass = np.bincount(inverse, weights=w, minlength=len(occupied))   # same sums as the dense grid
            ox, oy = occupied // ny, occupied % ny
            cx = (ox[:, None] + np.array([d[0] for d in offsets])).ravel()
            cy = (oy[:, None] + np.array([d[1] for d in offsets])).ravel()
            keep = (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
            candidates = np.unique(cx[keep] * ny + cy[keep])                  # sorted: argmax ties as dense
            box = 0
            for dx, dy in offsets:                                            # 3 x 3 window, same order
                nb_x, nb_y = candidates // ny + dx, candidates % ny + dy
                inside = (nb_x >= 0) & (nb_x < nx) & (nb_y >= 0) & (nb_y < ny)
                code = np.where(inside, nb_x * ny + nb_y, -1)
                slot = np.minimum(np.searchsorted(occupied, code), len(occupied) - 1)
                box = box + np.where(inside & (occupied[slot] == code), mass[slot], 0.0)
            best = int(candidates[int(np.argmax(box))])
        bx, by = best // ny, best % ny
        members = (np.abs(ix - bx) <= 1) & (np.abs(iy - by) <= 1)
        centre = self._weighted_centre(w, members)
        for _ in range(_MEAN_SHIFT_STEPS):
            near = np.hypot(x - centre[0], y - centre[1]) <= radius_m
            if not near.any() or float(np.sum(w[near])) <= 0.0:
                break
            members = near
            centre = self._weighted_centre(w, members)
        return members

    def _weighted_centre(self, w: np.ndarray, members: np.ndarray) -> tuple[float, float]:
        wm = w[members]
        total = max(float(np.sum(wm)), 1e-300)
        return float(np.sum(wm * self.particles[members, 0])) / total, \
            float(np.sum(wm * self.particles[members, 1])) / total
