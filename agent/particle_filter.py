"""Particle filter of section 3.3: time update eq (17), measurement update eqs (18)-(20), estimate
eq (21).

Assembled from parts, each with one job and replaceable (Stone Soup style), by
`ParticleFilter.from_config(city, filter_config, rng)`:
  motion model      agent/motion_model.py       UnicycleMotionModel.predict           eq (17)
  measurement model agent/measurement_model.py  FacadeMeasurementModel.log_likelihood eqs (18)-(20)
                                                (+ MagnetometerModel when use_magnetometer)
  resampler         agent/resampling.py         ESSResampler(KLDResampler(SystematicResampler()))
                                                (SystematicResampler alone when kld_max_factor = 1)
  roughening        agent/resampling.py         Roughening.roughen
  injector          agent/injection.py          AugmentedMCLInjector (fraction, inject)
  landmark reset    agent/landmark_injection.py LandmarkConditionedInjector (named_landmark,
                                                fraction, poses): sensor resetting
  start             agent/start.py              StartPrior.sample (initialize)
  estimator         agent/estimators.py         ClusterEstimator | MeanEstimator (eq 21)

Robustness beyond the paper (each a documented FilterConfig number):
  - likelihood floor in the measurement model (a single misidentification cannot kill good
    particles);
  - resampling only when N_eff < resampling.ess_fraction * N (the paper: "not every update"), then
    roughening (small Gaussian jitter) against sample impoverishment;
  - KLD-sampling (Fox 2003) when resampling.kld_max_factor > 1: the global start has
    kld_max_factor * n_particles (20000 by default: with 2000 uniform particles, ~0.5 fall within
    1.5 m and 0.1 rad of the true pose, so the first views often locked the cloud on a wrong mode);
    each resampling keeps as many particles as the occupied (x, y, yaw) bins need, down to
    n_particles once converged;
  - the estimate is the weighted mean of the dominant mode (estimator "cluster", a deviation from
    eq 21, which stays available as estimator kind "mean"), so a multimodal cloud does not give a
    pose between its modes, inside a building;
  - augmented MCL (Thrun, Burgard & Fox, Probabilistic Robotics 8.3.5; as nav2_amcl): w_slow and
    w_fast are slow and fast averages of the measurement likelihood, and at resampling a fraction
    max(0, 1 - w_fast / w_slow) (capped) of particles is replaced by uniform free-space poses. The
    likelihood is taken relative to that of random free-space reference poses, so a view that is
    uninformative for every pose (e.g. "no building") does not look like a divergence. Gentle by
    default (at most 5 %, slow w_fast, only when the cloud explains the views no better than random
    poses): the ~77 % classifier misreads some views for many steps in a row, and with the former
    10 % / fast setting injected particles facing the misread landmark won (20 m jumps); with no
    injection at all a cloud locked on a 90-degree-rotated street never came back;
  - with the magnetometer (measurement.use_magnetometer, on by default): the global start's yaw is
    drawn from the first measured yaw's density (the uniform position stays), and injected poses
    face the last measured yaw; later updates weight by the von Mises term. With uniform yaw, only
    the few start particles facing about the right way survived the first von Mises weights;
  - the classifier's view calibration weights the vector before eq (20) (measurement_model.py);
  - log-weights renormalised by logsumexp after every update; all -inf/NaN -> uniform (never happens
    with finite likelihoods, but the filter never returns NaN).
"""

from __future__ import annotations

import numpy as np

from agent.config import FilterConfig, StartConfig
from agent.estimators import make_estimator
from agent.injection import AugmentedMCLInjector
from agent.landmark_injection import LandmarkConditionedInjector
from agent.measurement_model import FacadeMeasurementModel, MagnetometerModel
from agent.motion_model import UnicycleMotionModel
from agent.resampling import (
    ESSResampler,
    KLDResampler,
    Roughening,
    SystematicResampler,
    normalise_log_weights,
)
from agent.start import StartPrior, draw_free_xy, sample_free_poses
from world.city_map import CityMap
from world.geometry import wrap_angle


def _logsumexp(values: np.ndarray) -> float:
    top = float(np.max(values))
    return top + float(np.log(np.sum(np.exp(values - top))))


class ParticleFilter:
    """Particles (N, 3) = (x [m], y [m], yaw [rad]) with normalised log-weights (N,)."""

    def __init__(
        self,
        city: CityMap,
        rng: np.random.Generator,
        *,
        n_particles: int,
        initial_particles: int,
        n_reference_poses: int,
        motion_model: UnicycleMotionModel,
        measurement_model: FacadeMeasurementModel,
        resampler: ESSResampler,
        roughening: Roughening,
        injector: AugmentedMCLInjector,
        estimator,
        magnetometer: MagnetometerModel | None = None,
        landmark_injector: LandmarkConditionedInjector | None = None,
    ) -> None:
        """The parts as given; `initial_particles` (>= n_particles) are drawn by initialize_global,
        and `n_reference_poses` random free-space poses give the "random guess" likelihood scale."""
        self.city = city
        self.rng = rng
        self.motion_model = motion_model
        self.measurement_model = measurement_model
        self.magnetometer = magnetometer
        self.resampler = resampler
        self.roughening = roughening
        self.injector = injector
        self.landmark_injector = landmark_injector
        self.estimator = estimator
        self.initial_particles = int(initial_particles)
        self.n_reference_poses = int(n_reference_poses)
        n = int(n_particles)
        self.n_particles = n
        self.particles = np.zeros((n, 3))
        self.log_weights = np.full(n, -np.log(n))
        self.reference_poses = np.zeros((0, 3))
        self._reference_view = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
        self.stats = {"resampled": 0, "injected": 0, "landmark_injected": 0, "weight_resets": 0}
        self._reset_landmark: tuple[int, float] | None = None  # (landmark, fraction) of update()
        self.last_view_log_ratio = 0.0  # of the last update (see _view_log_ratio)
        self._yaw_from_first_measurement = False  # set by initialize_global (see update)
        self._last_yaw_rad: float | None = None  # last measured yaw (magnetometer on)

    @classmethod
    def from_config(
        cls,
        city: CityMap,
        filter_config: FilterConfig,
        rng: np.random.Generator,
        class_log_weights: np.ndarray | None = None,
    ) -> ParticleFilter:
        """The default assembly of the parts (module docstring) from a FilterConfig;
        `class_log_weights`: the measurement model's per-class log factor turning the fused vector
        into a likelihood (-log pi with the classifier's view calibration; None = the vector as it
        is)."""
        cfg = filter_config
        n = cfg.n_particles
        initial = int(round(cfg.resampling.kld_max_factor * n))
        systematic = SystematicResampler()
        sizing = KLDResampler(systematic, n, initial, cfg.resampling) if initial > n else systematic
        magnetometer = (
            MagnetometerModel(cfg.measurement.magnetometer_yaw_std_rad)
            if cfg.measurement.use_magnetometer
            else None
        )
        return cls(
            city,
            rng,
            n_particles=n,
            initial_particles=initial,
            n_reference_poses=max(cfg.injection.reference_poses, 1),
            motion_model=UnicycleMotionModel(cfg.motion),
            measurement_model=FacadeMeasurementModel(
                city, cfg.measurement, cfg.ray_cast, class_log_weights
            ),
            resampler=ESSResampler(sizing, cfg.resampling.ess_fraction),
            roughening=Roughening(cfg.roughening),
            injector=AugmentedMCLInjector(cfg.injection),
            estimator=make_estimator(city.bounds, cfg.estimator),
            magnetometer=magnetometer,
            landmark_injector=LandmarkConditionedInjector(
                city, cfg.landmark_injection, cfg.measurement.camera_range_m
            ),
        )

    # ---- initialisation -------------------------------------------------------------------
    def sample_free_poses(self, n: int) -> np.ndarray:
        """(n, 3) poses uniform over free space (bounds minus buildings), uniform yaw."""
        return sample_free_poses(n, self.rng, self.city, self.measurement_model.is_free)

    def initialize_global(self) -> None:
        """Uniform over free space with uniform yaw, equal weights (global localization); with
        KLD-sampling the first cloud has kld_max_factor * n_particles."""
        self.initialize(StartPrior(StartConfig()))

    def initialize(self, start: StartPrior) -> None:
        """The first cloud drawn from what the robot knows at the start (agent/start.py: global,
        an initial pose, a start region), kld_max_factor * n_particles of them, equal weights.
        Without a stated yaw the first measured yaw replaces the cloud's (magnetometer on)."""
        n = self.initial_particles
        self.particles = start.sample(n, self.rng, self.city, self.measurement_model.is_free)
        self.log_weights = np.full(n, -np.log(n))
        self.reference_poses = self.sample_free_poses(self.n_reference_poses)
        self._reference_view = self.measurement_model.view(self.reference_poses)  # they never move
        self.injector.reset()
        self._yaw_from_first_measurement = self.magnetometer is not None and not start.yaw_known

    def start_from(self, draw_xy) -> bool:
        """Replace a global start's cloud by n_particles poses in free space drawn by
        ``draw_xy(m) -> (m, 2)`` (e.g. around neighbours), uniform yaw (the first update then
        takes it from the magnetometer, as for the global start), equal weights. False (the cloud
        unchanged) if too few of the drawn positions are free."""
        n = self.n_particles  # not the global start's larger cloud: the disks are small
        xy = draw_free_xy(
            n,
            lambda m: np.asarray(draw_xy(m), dtype=np.float64).reshape(-1, 2),
            self.measurement_model.is_free,
        )
        if xy is None:
            return False
        self.particles = np.column_stack([xy, self.rng.uniform(-np.pi, np.pi, n)])
        self.log_weights = np.full(n, -np.log(n))
        return True

    # ---- time update ----------------------------------------------------------------------
    def predict(self, v_mps: float, eta_radps: float, dt_s: float) -> None:
        """eq (17) for every particle."""
        self.particles = self.motion_model.predict(self.particles, v_mps, eta_radps, dt_s, self.rng)

    # ---- measurement update ---------------------------------------------------------------
    def update(
        self,
        probs: np.ndarray,
        yaw_rad: float | None = None,
        extra_log_likelihood: np.ndarray | None = None,
        resetting: bool = True,
    ) -> None:
        """eqs (18)-(20) with the fused vector; optional magnetometer term; ESS resampling +
        injection.

        ``extra_log_likelihood`` (N,): a further finite per-particle term (the range likelihood of
        fusion mode "coop", agent/cooperation.py), added to the landmark term. ``resetting``:
        whether landmark-conditioned resetting may act on this update (agent/landmark_injection.py;
        the pipeline allows it while the robot is lost, or global without an initial pose).
        """
        view = self.measurement_model.view(self.particles)
        log_like = self.measurement_model.log_likelihood_of_view(view, probs)
        vector = self.measurement_model.calibrated_vector(probs)
        self._reset_landmark = self._landmark_reset(view, vector) if resetting else None
        self.last_view_log_ratio = self._view_log_ratio(log_like, probs)  # landmark term only
        # augmented MCL counts views that show a landmark (all views with skip_none_views off)
        counted = (
            not self.injector.skip_none_views or int(np.argmax(vector)) < self.city.n_landmarks
        )
        if self.injector.enabled and counted:
            self.injector.track(self.last_view_log_ratio)
        if extra_log_likelihood is not None:
            extra = np.asarray(extra_log_likelihood, dtype=np.float64)
            if extra.shape != log_like.shape or not np.all(np.isfinite(extra)):
                raise ValueError(f"extra_log_likelihood must be {log_like.shape} and finite")
            log_like = log_like + extra
        if self.magnetometer is not None:
            if yaw_rad is None:
                raise ValueError("use_magnetometer is on but update() got no yaw_rad")
            yaw_log_like = self._yaw_log_likelihood(yaw_rad)
            if yaw_log_like is not None:
                log_like = log_like + yaw_log_like
        log_posterior = self.log_weights + log_like  # eq (20) in log space
        if not np.isfinite(log_posterior).any():  # cannot happen with finite likelihoods
            self.stats["weight_resets"] += 1
        self.log_weights = normalise_log_weights(log_posterior)  # all -inf -> uniform
        inject_fraction = self.injector.fraction() if counted else 0.0
        reset_fraction = 0.0 if self._reset_landmark is None else self._reset_landmark[1]
        if (
            self.resampler.needs_resampling(self.log_weights)
            or max(inject_fraction, reset_fraction) * len(self.particles) >= 1.0
        ):
            self._resample(inject_fraction)

    def update_yaw(self, yaw_rad: float) -> None:
        """The magnetometer term alone, for a step without a camera view (a frame the robot was
        too late to look at): von Mises weights, then ESS resampling as in ``update``. Without a
        landmark term augmented MCL neither tracks nor injects. Nothing when the magnetometer is
        off."""
        if self.magnetometer is None:
            return
        yaw_log_like = self._yaw_log_likelihood(yaw_rad)
        if yaw_log_like is None:
            return
        self.log_weights = normalise_log_weights(self.log_weights + yaw_log_like)
        self._reset_landmark = None  # no view: no landmark-conditioned resetting either
        if self.resampler.needs_resampling(self.log_weights):
            self._resample(0.0)

    def _yaw_log_likelihood(self, yaw_rad: float) -> np.ndarray | None:
        """The magnetometer's (N,) von Mises term of a measured yaw; None at the global start,
        whose cloud then takes its yaw from this measurement."""
        self._last_yaw_rad = float(yaw_rad)
        if self._yaw_from_first_measurement:
            # global start: the first measured yaw is the proposal of the cloud's yaw (the
            # magnetometer's own density), so every initial particle faces about the right way
            # and the uniform-yaw prior over the proposal cancels that density (no von Mises
            # term on this update)
            self.particles[:, 2] = self.magnetometer.sample(yaw_rad, len(self.particles), self.rng)
            self._yaw_from_first_measurement = False
            return None
        return self.magnetometer.log_likelihood(self.particles, yaw_rad)  # von Mises

    def _landmark_reset(self, view, vector: np.ndarray) -> tuple[int, float] | None:
        """(landmark, fraction) to reset at this update's resampling (agent/landmark_injection.py):
        the landmark the calibrated `vector` names and the cloud's prior weight on poses that see
        it; None when the vector names none or the cloud explains it."""
        injector = self.landmark_injector
        if injector is None or not injector.enabled:
            return None
        landmark = injector.named_landmark(vector)
        if landmark is None:
            return None
        building, free = view
        mass = float(np.sum(np.exp(self.log_weights)[(building == landmark) & free]))
        fraction = injector.fraction(mass)
        return (landmark, fraction) if fraction > 0 else None

    def _view_log_ratio(self, log_like: np.ndarray, probs: np.ndarray) -> float:
        """log(weighted mean likelihood of the cloud / mean likelihood of random free-space
        poses)."""
        log_average = _logsumexp(self.log_weights + log_like)  # weighted mean likelihood
        if len(self.reference_poses):
            reference_like = self.measurement_model.log_likelihood_of_view(
                self._reference_view, probs
            )
            log_average -= _logsumexp(reference_like) - np.log(len(reference_like))
        return float(log_average)

    def _injection_poses(self, n: int) -> np.ndarray:
        """Free-space poses for augmented MCL: uniform, facing the last measured yaw (drawn from
        the magnetometer's density) when the magnetometer is on; uniform yaw otherwise."""
        poses = self.sample_free_poses(n)
        if self.magnetometer is not None and self._last_yaw_rad is not None:
            poses[:, 2] = self.magnetometer.sample(self._last_yaw_rad, n, self.rng)
        return poses

    def _resample(self, inject_fraction: float) -> None:
        """Resample (sized by the resampler), roughen, inject."""
        particles, log_weights = self.resampler.resample(
            self.particles, self.log_weights, self.rng, force=True
        )
        particles = self.roughening.roughen(particles, self.rng)
        self.stats["injected"] += self.injector.inject(
            particles, inject_fraction, self.rng, self._injection_poses
        )
        if self._reset_landmark is not None:
            self.stats["landmark_injected"] += self._reset_to_landmark(particles)
        self.particles, self.log_weights = particles, log_weights
        self.stats["resampled"] += 1

    def _reset_to_landmark(self, particles: np.ndarray) -> int:
        """Replace Binomial(N, fraction) random rows of `particles` (in place) by poses that see
        the landmark of this update (sensor resetting); returns how many."""
        landmark, fraction = self._reset_landmark
        n = len(particles)
        wanted = int(self.rng.binomial(n, fraction))
        yaw = self._last_yaw_rad if self.magnetometer is not None else None
        poses = self.landmark_injector.poses(
            landmark,
            wanted,
            yaw,
            lambda m: self.magnetometer.sample(yaw, m, self.rng),
            self.measurement_model.view,
            self.rng,
        )
        if len(poses):
            particles[self.rng.choice(n, len(poses), replace=False)] = poses
        return len(poses)

    def insert_poses(self, poses: np.ndarray) -> int:
        """Replace randomly chosen particles by `poses` (those in free space), at the mean weight.

        Re-localization (agent/recovery.py): the new particles are a proposal, not posterior
        samples; they enter with weight 1/N (the others keep their relative weights) and are judged
        by the following measurement updates. Returns how many were inserted.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        poses = poses[self.measurement_model.is_free(poses[:, :2])][: len(self.particles)]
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
        """Pose (3,) and covariance (3, 3) of the cloud about that pose (yaw residuals wrapped), by
        the estimator part (agent/estimators.py: "cluster" by default, "mean" = eq 21)."""
        return self.estimator.estimate(self.particles, self.log_weights)
