"""Measurement update of the particle filter: log-likelihood of the fused vector, eqs (18)-(20).

For every particle the expected measurement is the landmark owning the nearest facade crossed by the
heading ray within camera_range_m (eqs 18-19 plus the nearest-hit rule, so an occluded building is
never the expected one), provided the particle is on that facade's outward side; a non-landmark
building's facade (`city.facade_landmark` -1) expects "none". Then

    log-likelihood = log p~_l            (eq 20, in log space)
    p~ = (1 - likelihood_floor) * p + likelihood_floor / C      (C = length of the fused vector)

Near misses (beyond the paper, MeasurementConfig.near_miss_deg / near_miss_weight w): a particle in
free space whose axis sees no landmark while a ray near_miss_deg to either side hits landmark L
expects what the CNN reads there, L or "none": log((1 - w) p~_none + w p~_L). The CNN reads a
landmark whose corner is just beside the image centre as that landmark (docs/estimation.md section
8c); with the axis alone those views pull every robot's cloud the same way along its route.

With the classifier's view calibration (MeasurementConfig.view_calibration = "card";
agent/classifier/calibration.py) the fused vector is a posterior under the robots' own class shares
pi, and p is first replaced by the likelihood (p / pi) / sum(p / pi) (`class_log_weights` = -log pi,
handed in by RobotPipeline). The default "off" takes the vector as it is.

likelihood_exponent (default 1 = the paper) tempers the likelihood, p~ ** exponent: consecutive
views of one facade are far from independent, and the classifier's errors are correlated over time
(the same view is misread for many steps). The floor is a robust mixture: with probability
likelihood_floor the vector is treated as noise (uniform), so one misidentification lowers the right
particles by at most a bounded factor instead of annihilating them. No building within range: log
p~(none) if the vector has the "none" class, else log(no_building_likelihood) (the paper's "very low
weight"). Particles off the map or inside a building: outside_free_space_log_likelihood (finite, ~0
weight).

The filter's measurement update adds terms (``MeasurementTerm``, agent/filter_parts.py): this
landmark term (``FacadeMeasurementModel``, name "landmark"), the magnetometer
(``MagnetometerModel``, name "magnetometer") and, in fusion mode "coop", the communication range
(agent/cooperation.py ``CommunicationRangeTerm``, name "range"). A term is one factor p(z | x) of
the likelihood; the filter weights each particle by the sum of the log-likelihoods of the terms
whose measurement the step has.
"""

from __future__ import annotations

import math

import numpy as np

from agent.config import MeasurementConfig, RayCastConfig
from agent.facade_index import make_facade_index
from agent.filter_parts import View
from agent.validation import check_probability_vector, check_yaw
from world.city_map import CityMap
from world.geometry import wrap_angle


def casts_near_miss_rays(config: MeasurementConfig) -> bool:
    """Whether the near-miss term acts: the two rays near_miss_deg beside an empty axis are cast
    and weighed (near_miss_deg > 0 and near_miss_weight > 0)."""
    return config.near_miss_deg > 0.0 and config.near_miss_weight > 0.0


def expects_near_miss_landmark(config: MeasurementConfig) -> bool:
    """Whether the near-miss term expects the landmark beside an empty axis more than "none": then
    that landmark is the class the filter expects most there, the label of route datasets
    (deploy/sim/route_dataset.py) and of the per-view report (deploy/sim/view_report.py)."""
    return config.near_miss_deg > 0.0 and config.near_miss_weight > 0.5


class FacadeMeasurementModel:
    """Log-likelihood of a fused landmark vector for (N, 3) particles: the landmark term (eqs
    18-20), and the map queries the filter needs (free space, views)."""

    name = "landmark"

    def __init__(
        self,
        city: CityMap,
        config: MeasurementConfig,
        ray_cast: RayCastConfig | None = None,
        class_log_weights: np.ndarray | None = None,
    ) -> None:
        """`ray_cast`: the ray-cast config (None = the defaults). `class_log_weights` (C,): log w of
        the per-class factor that turns the fused vector into a likelihood, p_l * w_l renormalised,
        before eq (20) (-log pi with the classifier's view calibration,
        agent/classifier/calibration.py). None = the vector as it is (the paper)."""
        ray_cast = RayCastConfig() if ray_cast is None else ray_cast
        self.city = city
        self.config = config
        self.class_weights = None
        if class_log_weights is not None:
            log_w = np.asarray(class_log_weights, dtype=np.float64)
            if log_w.shape not in ((city.n_landmarks,), (city.n_landmarks + 1,)) or not np.all(
                np.isfinite(log_w)
            ):
                raise ValueError(
                    f"class_log_weights must be {city.n_landmarks} or {city.n_landmarks + 1} "
                    f"finite numbers, got shape {log_w.shape}"
                )
            self.class_weights = np.exp(log_w - log_w.max())
        cell_m = ray_cast.grid_cell_size_m or config.camera_range_m / 4.0
        self.index = make_facade_index(
            city, ray_cast.facade_index, ray_cast.facade_index_min_facades, cell_m, ray_cast.backend
        )
        # the view of the particles of the last log_likelihood call: the filter's
        # landmark-conditioned resetting reads it, so an update casts its rays once
        self.last_view: View | None = None

    def is_free(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: in the map bounds and outside every building."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        free = self.city.in_bounds(points)
        free[free] = ~self.index.inside_building(points[free])
        return free

    def expected_building(self, particles: np.ndarray) -> np.ndarray:
        """(N,) building id seen from each particle, -1 if none (eqs 18-19, nearest front-facing
        hit)."""
        facade, front = self.index.nearest_facade(
            np.asarray(particles, dtype=np.float64), self.config.camera_range_m
        )
        seen = front & (facade >= 0)
        return np.where(seen, self.city.facade_landmark[np.maximum(facade, 0)], -1)

    def log_likelihood(self, particles: np.ndarray, probs: np.ndarray) -> np.ndarray:
        """(N,) finite log p(fused vector | particle), eqs (18)-(20); keeps the particles' view in
        ``last_view``."""
        self.last_view = self.view(particles)
        return self.log_likelihood_of_view(self.last_view, probs)

    def log_likelihood_of_view(self, view: View, probs: np.ndarray) -> np.ndarray:
        """log_likelihood for particles whose `view(particles)` is given (poses that do not move,
        such as the filter's reference poses, are cast once)."""
        m = self.city.n_landmarks
        vector = self.calibrated_vector(probs)
        floor = self.config.likelihood_floor
        mixed = (1.0 - floor) * vector + floor / vector.size
        log_mixed = np.log(np.maximum(mixed, 1e-300))
        log_none = (
            log_mixed[m] if vector.size == m + 1 else math.log(self.config.no_building_likelihood)
        )
        table = np.append(log_mixed[:m], log_none)  # index -1 -> "none"
        log_expected = table[view.building]
        near = view.near >= 0
        if near.any():
            # a landmark just beside the axis: the CNN's mixture of that landmark and "none"
            w = self.config.near_miss_weight
            log_expected[near] = np.logaddexp(
                math.log1p(-w) + log_none if w < 1.0 else -np.inf,
                math.log(w) + log_mixed[view.near[near]] if w > 0.0 else -np.inf,
            )
        # eq (20): w_k = w_{k-1} * p_l (tempered)
        log_like = self.config.likelihood_exponent * log_expected
        return np.where(view.free, log_like, self.config.outside_free_space_log_likelihood)

    def calibrated_vector(self, probs: np.ndarray) -> np.ndarray:
        """The fused vector as eq (20) uses it: checked, and weighted by the view calibration
        when there is one."""
        vector = check_probability_vector(probs, self.city.n_landmarks, name="fused vector")
        if self.class_weights is None:
            return vector
        if self.class_weights.size != vector.size:
            raise ValueError(
                f"fused vector has {vector.size} entries, the view calibration "
                f"{self.class_weights.size}"
            )
        # p(z | O = l) ~ p_l * w_l: the posterior over the robots' own class shares (label
        # shift, agent/classifier/calibration.py)
        weighted = vector * self.class_weights
        return weighted / weighted.sum()

    def view(self, particles: np.ndarray) -> View:
        """The particles' View: the axis in one pass over the facades, then the two rays
        near_miss_deg beside it for the particles in free space whose axis sees no landmark."""
        particles = np.asarray(particles, dtype=np.float64)
        facade, front, inside = self.index.view(particles, self.config.camera_range_m)
        seen = front & (facade >= 0)
        building = np.where(seen, self.city.facade_landmark[np.maximum(facade, 0)], -1)
        free = self.city.in_bounds(particles[:, :2]) & ~inside
        near = np.full(len(particles), -1, dtype=np.int64)
        if casts_near_miss_rays(self.config):
            empty = np.flatnonzero(free & (building < 0))
            if empty.size:
                turned = particles[empty]  # a copy (fancy indexing)
                yaw, delta = turned[:, 2].copy(), math.radians(self.config.near_miss_deg)
                # +delta last: a landmark on both sides (rare) is the one to the left
                for sign in (-1.0, 1.0):
                    turned[:, 2] = yaw + sign * delta
                    hit = self.expected_building(turned)
                    near[empty] = np.where(hit >= 0, hit, near[empty])
        return View(building, free, near)


class MagnetometerModel:
    """Log-likelihood of a measured yaw for (N, 3) particles: von Mises, kappa = 1 / std^2 (beyond
    the paper, on by default: MeasurementConfig.use_magnetometer); its density is also the filter's
    yaw proposal (YawProposal)."""

    name = "magnetometer"

    def __init__(self, yaw_std_rad: float) -> None:
        self.kappa = 1.0 / yaw_std_rad**2

    def log_likelihood(self, particles: np.ndarray, yaw_rad: float) -> np.ndarray:
        """(N,) kappa (cos(yaw_particle - yaw_measured) - 1), 0 at the measured yaw."""
        return self.kappa * (np.cos(particles[:, 2] - check_yaw(yaw_rad)) - 1.0)

    def sample(self, yaw_rad: float, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) yaws drawn from this density about a measured yaw (von Mises, kappa), wrapped."""
        return wrap_angle(rng.vonmises(check_yaw(yaw_rad), self.kappa, n))
