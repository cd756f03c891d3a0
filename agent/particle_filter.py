"""Particle filter of section 3.3: time update eq (17), measurement update eqs (18)-(20), estimate
eq (21).

Assembled from parts, each with one job and replaceable (Stone Soup style), by
`ParticleFilter.from_config(city, filter_config, rng)`:
  motion model      agent/motion_model.py       UnicycleMotionModel.predict           eq (17)
  measurement terms agent/measurement_model.py  FacadeMeasurementModel "landmark"     eqs (18)-(20)
                    agent/cooperation.py        CommunicationRangeTerm "range" (mode "coop")
                    agent/measurement_model.py  MagnetometerModel "magnetometer" (use_magnetometer)
                                                (each a MeasurementTerm; log-likelihoods summed)
  resampler         agent/resampling.py         ESSResampler(KLDResampler(SystematicResampler()))
                                                (SystematicResampler alone when kld_max_factor = 1)
  roughening        agent/resampling.py         Roughening.roughen
  injector          agent/injection.py          AugmentedMCLInjector (fraction, inject)
  landmark reset    agent/landmark_injection.py LandmarkConditionedInjector (named_landmark,
                                                fraction, poses): sensor resetting
  start             agent/start.py              StartPrior.sample (initialize); a start without
                                                a stated yaw takes it from the yaw proposal at
                                                the first measured yaw (_propose_start_yaw)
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

from collections.abc import Mapping, Sequence

import numpy as np

from agent.config import FilterConfig, StartConfig
from agent.estimators import make_estimator
from agent.filter_parts import (
    Estimator,
    GatedResampler,
    Injector,
    LandmarkInjector,
    LandmarkModel,
    MeasurementTerm,
    MotionModel,
    Roughener,
    View,
    YawProposal,
)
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
        motion_model: MotionModel,
        measurement_model: LandmarkModel,
        resampler: GatedResampler,
        roughening: Roughener,
        injector: Injector,
        estimator: Estimator,
        terms: Sequence[MeasurementTerm] | None = None,
        yaw_proposal: YawProposal | None = None,
        landmark_injector: LandmarkInjector | None = None,
    ) -> None:
        """The parts as given (agent/filter_parts.py: what each must provide);
        `initial_particles` (>= n_particles) are drawn by initialize_global, and
        `n_reference_poses` random free-space poses give the "random guess" likelihood scale.

        `measurement_model`: the map's landmark model (free space, views; its measurement drives
        augmented MCL and landmark-conditioned resetting). `terms`: the measurement terms, their
        log-likelihoods added in this order (None: the landmark term alone); names must differ.
        `yaw_proposal`: the term whose density gives the yaw of a start without a stated yaw and of
        injected poses (the magnetometer), None = uniform yaw."""
        self.city = city
        self.rng = rng
        self.motion_model = motion_model
        self.measurement_model = measurement_model
        self.terms: tuple[MeasurementTerm, ...] = (
            (measurement_model,) if terms is None else tuple(terms)
        )
        names = [term.name for term in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"measurement terms need distinct names, got {names}")
        if yaw_proposal is not None and yaw_proposal.name not in names:
            raise ValueError(f"yaw proposal {yaw_proposal.name!r} is not one of the terms {names}")
        self.yaw_proposal = yaw_proposal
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
        self._reference_view = View(
            np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64)
        )
        self.stats = {"resampled": 0, "injected": 0, "landmark_injected": 0, "weight_resets": 0}
        self._reset_landmark: tuple[int, float] | None = None  # (landmark, fraction) of update()
        self.last_view_log_ratio = 0.0  # of the last update (see _view_log_ratio)
        # a start without a stated yaw waits for the first measurement of the yaw proposal
        # (initialize, _propose_start_yaw)
        self.start_yaw_pending = False
        self._last_yaw_z = None  # the yaw proposal's last measurement

    @classmethod
    def from_config(
        cls,
        city: CityMap,
        filter_config: FilterConfig,
        rng: np.random.Generator,
        class_log_weights: np.ndarray | None = None,
        extra_terms: Sequence[MeasurementTerm] = (),
    ) -> ParticleFilter:
        """The default assembly of the parts (module docstring) from a FilterConfig;
        `class_log_weights`: the measurement model's per-class log factor turning the fused vector
        into a likelihood (-log pi with the classifier's view calibration; None = the vector as it
        is). Terms: landmark, then `extra_terms` (the range term of mode "coop"), then the
        magnetometer when use_magnetometer."""
        cfg = filter_config
        n = cfg.n_particles
        initial = int(round(cfg.resampling.kld_max_factor * n))
        systematic = SystematicResampler()
        sizing = (
            KLDResampler(systematic, n, initial, cfg.resampling, cfg.ray_cast.backend)
            if initial > n
            else systematic
        )
        magnetometer = (
            MagnetometerModel(cfg.measurement.magnetometer_yaw_std_rad)
            if cfg.measurement.use_magnetometer
            else None
        )
        landmark = FacadeMeasurementModel(city, cfg.measurement, cfg.ray_cast, class_log_weights)
        terms = (landmark, *extra_terms, *([] if magnetometer is None else [magnetometer]))
        return cls(
            city,
            rng,
            n_particles=n,
            initial_particles=initial,
            n_reference_poses=max(cfg.injection.reference_poses, 1),
            motion_model=UnicycleMotionModel(cfg.motion),
            measurement_model=landmark,
            resampler=ESSResampler(sizing, cfg.resampling.ess_fraction),
            roughening=Roughening(cfg.roughening),
            injector=AugmentedMCLInjector(cfg.injection),
            estimator=make_estimator(city.bounds, cfg.estimator),
            terms=terms,
            yaw_proposal=magnetometer,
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
        Without a stated yaw and with a yaw proposal (the magnetometer), the cloud's yaw is drawn
        from the proposal at its first measurement (_propose_start_yaw)."""
        n = self.initial_particles
        self.particles = start.sample(n, self.rng, self.city, self.measurement_model.is_free)
        self.log_weights = np.full(n, -np.log(n))
        self.reference_poses = self.sample_free_poses(self.n_reference_poses)
        self._reference_view = self.measurement_model.view(self.reference_poses)  # they never move
        self.injector.reset()
        self.start_yaw_pending = self.yaw_proposal is not None and not start.yaw_known

    def _propose_start_yaw(self, z) -> None:
        """The last part of the initialisation of a start without a stated yaw: at the first
        measurement z of the yaw proposal, the cloud's yaw is drawn from the proposal's density
        about z (the magnetometer's own), so every particle faces about the right way; the
        uniform-yaw prior over this proposal cancels that density, so the update that brings z
        does not weight by the proposal's term. (The same update's other terms weigh the cloud as
        it was drawn: the landmark term sees the uniform yaw of StartPrior.sample.)"""
        self.particles[:, 2] = self.yaw_proposal.sample(z, len(self.particles), self.rng)
        self.start_yaw_pending = False

    def start_from(self, draw_xy) -> bool:
        """Replace a global start's cloud by n_particles poses in free space drawn by
        ``draw_xy(m) -> (m, 2)`` (e.g. around neighbours), uniform yaw (the first update then
        takes it from the yaw proposal, as for the global start), equal weights. False (the cloud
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
    def update(self, measurements: Mapping[str, object], resetting: bool = True) -> None:
        """Weight by the sum of the terms' log-likelihoods (eq 20 in log space: the landmark term
        of eqs 18-19 plus the others), then ESS resampling + injection.

        ``measurements``: term name -> its measurement z ("landmark": fused vector,
        "magnetometer": yaw [rad], "range": agent.cooperation.RangeMeasurement); a term whose
        measurement is missing or None is not applied, a measurement without a term is not used
        (the yaw when the magnetometer is off). Augmented MCL and landmark-conditioned resetting
        act on the landmark measurement only; ``resetting``: whether the latter may act on this
        update (agent/landmark_injection.py; the pipeline allows it while the robot is lost, or
        global without an initial pose). A step without a camera view (a frame the robot was too
        late to look at) gives the yaw alone: von Mises weights, then ESS resampling.
        """
        proposal = self.yaw_proposal
        yaw_z = None if proposal is None else measurements.get(proposal.name)
        if yaw_z is not None:
            self._last_yaw_z = yaw_z
        start_yaw = self.start_yaw_pending and yaw_z is not None
        applied = [
            (term, measurements[term.name])
            for term in self.terms
            if measurements.get(term.name) is not None and not (start_yaw and term is proposal)
        ]
        log_likes = {term.name: self._term_log_likelihood(term, z) for term, z in applied}
        log_like = self._sum(log_likes)  # checked before anything changes
        probs = measurements.get(self.measurement_model.name)
        landmark = probs is not None and self.measurement_model.name in log_likes
        counted = False
        self._reset_landmark = None
        if landmark:
            vector = self.measurement_model.calibrated_vector(probs)
            view = self.measurement_model.last_view  # of this update's landmark term
            if resetting:
                self._reset_landmark = self._landmark_reset(view, vector)
            landmark_log_like = log_likes[self.measurement_model.name]
            self.last_view_log_ratio = self._view_log_ratio(landmark_log_like, probs)
            # augmented MCL counts views that show a landmark (all views with skip_none_views off)
            counted = (
                not self.injector.skip_none_views or int(np.argmax(vector)) < self.city.n_landmarks
            )
            if self.injector.enabled and counted:
                self.injector.track(self.last_view_log_ratio)
        if start_yaw:
            self._propose_start_yaw(yaw_z)
        if log_like is None:
            return  # nothing to weigh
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

    def _term_log_likelihood(self, term: MeasurementTerm, z) -> np.ndarray:
        """(N,) log-likelihood of one term, one per particle (finiteness: checked on the sum)."""
        log_like = np.asarray(term.log_likelihood(self.particles, z), dtype=np.float64)
        if log_like.shape != (len(self.particles),):
            raise ValueError(
                f"measurement term {term.name!r} must give {len(self.particles)} log-likelihoods, "
                f"got shape {log_like.shape}"
            )
        return log_like

    @staticmethod
    def _sum(log_likes: dict[str, np.ndarray]) -> np.ndarray | None:
        """The terms' log-likelihoods added in term order (None without any), finite: checked in
        one pass over the sum, then the failing terms named."""
        if not log_likes:
            return None
        terms = iter(log_likes.values())
        log_like = next(terms)
        for term_log_like in terms:
            log_like = log_like + term_log_like
        if not np.all(np.isfinite(log_like)):
            names = [name for name, ll in log_likes.items() if not np.all(np.isfinite(ll))]
            raise ValueError(
                f"measurement terms {names or list(log_likes)} must give finite log-likelihoods"
            )
        return log_like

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
        mass = float(np.sum(np.exp(self.log_weights)[(view.building == landmark) & view.free]))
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
        the yaw proposal's density) when there is one; uniform yaw otherwise."""
        poses = self.sample_free_poses(n)
        if self.yaw_proposal is not None and self._last_yaw_z is not None:
            poses[:, 2] = self.yaw_proposal.sample(self._last_yaw_z, n, self.rng)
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
        yaw = self._last_yaw_z if self.yaw_proposal is not None else None
        poses = self.landmark_injector.poses(
            landmark,
            wanted,
            yaw,
            lambda m: self.yaw_proposal.sample(yaw, m, self.rng),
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
