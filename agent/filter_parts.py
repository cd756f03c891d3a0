"""What each part of the particle filter must provide (typing.Protocol, structural: any object with
these methods fits; agent/particle_filter.py composes them, Stone Soup style).

  MotionModel       predict(particles, v, eta, dt, rng): the time update, eq (17)
  MeasurementTerm   name, log_likelihood(particles, z): one factor p(z | x); the filter adds
                    the log-likelihoods of the terms whose measurement a step has
  LandmarkModel     the landmark term (eqs 18-20) with the map queries the filter needs;
                    View: what a particle sees
  YawProposal       a term whose density also draws yaws (a start without a stated yaw,
                    injected and reset poses)
  GatedResampler    needs_resampling(log_weights), resample(...): ESSResampler
  Roughener         roughen(particles, rng): jitter after resampling
  Injector          augmented MCL: track, fraction, inject
  LandmarkInjector  landmark-conditioned resetting: named_landmark, fraction, poses
  Estimator         estimate(particles, log_weights): pose and covariance, eq (21)

Particles are (N, 3) arrays (x [m], y [m], yaw [rad]), log-weights (N,).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np


class View(NamedTuple):
    """What each of (N,) particles sees: `building` the expected landmark on the optical axis or
    -1 (eqs 18-19), `free` in free space, `near` the landmark a ray near_miss_deg beside the axis
    hits where the axis sees none, else -1."""

    building: np.ndarray
    free: np.ndarray
    near: np.ndarray


class MotionModel(Protocol):
    def predict(
        self,
        particles: np.ndarray,
        v_mps: float,
        eta_radps: float,
        dt_s: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """New (N, 3) particles moved by the odometry, eq (17); the input is not modified."""
        ...


class MeasurementTerm(Protocol):
    """One factor p(z | x) of the measurement likelihood (Stone Soup's measurement model role)."""

    name: str  # the key of its measurement in ParticleFilter.update(measurements)

    def log_likelihood(self, particles: np.ndarray, z) -> np.ndarray:
        """(N,) finite log p(z | particle) for (N, 3) particles."""
        ...


class LandmarkModel(MeasurementTerm, Protocol):
    """The landmark term (eqs 18-20) and the map queries of the filter: free space, views (the
    expected building per pose), the calibrated vector; ``last_view`` is the view of the particles
    of the last log_likelihood call (read by landmark-conditioned resetting)."""

    last_view: View | None

    def is_free(self, points: np.ndarray) -> np.ndarray: ...

    def view(self, particles: np.ndarray) -> View: ...

    def log_likelihood_of_view(self, view: View, probs: np.ndarray) -> np.ndarray: ...

    def calibrated_vector(self, probs: np.ndarray) -> np.ndarray: ...


class YawProposal(Protocol):
    """A term whose density also proposes yaws, about its last measurement z."""

    name: str

    def sample(self, z, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) yaws [rad] drawn from the term's density about measurement z."""
        ...


class GatedResampler(Protocol):
    """A resampler that also says when to resample (agent/resampling.py ESSResampler)."""

    def needs_resampling(self, log_weights: np.ndarray) -> bool: ...

    def resample(
        self,
        particles: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
        force: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]: ...


class Roughener(Protocol):
    def roughen(self, particles: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


class Injector(Protocol):
    enabled: bool
    skip_none_views: bool

    def reset(self) -> None: ...

    def track(self, view_log_ratio: float) -> None: ...

    def fraction(self) -> float: ...

    def inject(
        self,
        particles: np.ndarray,
        fraction: float,
        rng: np.random.Generator,
        sample_free_poses: Callable[[int], np.ndarray],
    ) -> int: ...


class LandmarkInjector(Protocol):
    enabled: bool

    def named_landmark(self, probs: np.ndarray) -> int | None: ...

    def fraction(self, mass_seeing: float) -> float: ...

    def poses(
        self,
        landmark: int,
        n: int,
        yaw_rad: float | None,
        sample_yaw: Callable[[int], np.ndarray],
        view: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        rng: np.random.Generator,
    ) -> np.ndarray: ...


class Estimator(Protocol):
    def estimate(
        self, particles: np.ndarray, log_weights: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]: ...
