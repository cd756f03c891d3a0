"""The filter's measurement terms (agent.measurement_model.MeasurementTerm) on hand-built inputs:
the update weights by the sum of the terms' log-likelihoods, a term without its measurement is not
applied, the range term of mode "coop" and the start's yaw proposal; the decisions the pipeline
takes from fusion, cooperation and recovery."""

from __future__ import annotations

import numpy as np
import pytest

from agent.config import (
    CooperationConfig,
    FilterConfig,
    InjectionConfig,
    LandmarkInjectionConfig,
    MeasurementConfig,
    RecoveryConfig,
    ResamplingConfig,
    StartConfig,
)
from agent.cooperation import (
    BeliefSummary,
    CommunicationRangeTerm,
    RangeMeasurement,
    RangeNeighbour,
    range_log_likelihood,
    range_measurement,
)
from agent.fusion import fused_owners
from agent.gossip import GossipEntry
from agent.measurement_model import MagnetometerModel
from agent.particle_filter import ParticleFilter
from agent.recovery import RecoveryMonitor
from agent.resampling import normalise_log_weights
from agent.start import StartPrior


class LinearTerm:
    """Toy term: log p(z | x) = z * (x coordinate of the particle)."""

    def __init__(self, name: str, column: int = 0) -> None:
        self.name = name
        self.column = column

    def log_likelihood(self, particles: np.ndarray, z) -> np.ndarray:
        return float(z) * particles[:, self.column]


class ConstantYawTerm:
    """Toy yaw proposal: proposes exactly z, weights by -(yaw - z)^2."""

    name = "compass"

    def log_likelihood(self, particles: np.ndarray, z) -> np.ndarray:
        return -((particles[:, 2] - z) ** 2)

    def sample(self, z, n: int, rng: np.random.Generator) -> np.ndarray:
        return np.full(n, float(z))


# no resampling, no augmented MCL, no resetting: the update is the weighting alone
STILL = dict(
    resampling=ResamplingConfig(kld_max_factor=1.0, ess_fraction=0.0),
    injection=InjectionConfig(alpha_fast=0.0, alpha_slow=0.0),
    landmark_injection=LandmarkInjectionConfig(max_fraction=0.0),
)


def _filter(city, extra_terms=(), seed=3, n=400, **parts):
    config = FilterConfig(n_particles=n, **{**STILL, **parts})
    pf = ParticleFilter.from_config(
        city, config, np.random.default_rng(seed), extra_terms=extra_terms
    )
    pf.initialize_global()
    return pf


def _hand_built(pf, particles, log_weights):
    pf.particles = np.array(particles, dtype=np.float64)
    pf.log_weights = np.array(log_weights, dtype=np.float64)


def test_two_toy_terms_weight_by_the_sum_of_their_log_likelihoods(row_city):
    pf = _filter(row_city, extra_terms=(LinearTerm("a", 0), LinearTerm("b", 1)))
    assert [t.name for t in pf.terms] == ["landmark", "a", "b", "magnetometer"]
    _hand_built(pf, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], np.log([0.5, 0.25, 0.25]))
    pf.update({"a": 2.0, "b": -1.0})  # landmark and magnetometer have no measurement this step
    # log w = log prior + 2 x - y, normalised: [log 0.5, log 0.25 + 2, log 0.25 - 2]
    expected = normalise_log_weights(np.log([0.5, 0.25, 0.25]) + np.array([0.0, 2.0, -2.0]))
    np.testing.assert_array_equal(pf.log_weights, expected)
    unnormalised = np.array([0.5, 0.25 * np.exp(2.0), 0.25 * np.exp(-2.0)])
    assert pf.weights() == pytest.approx(unnormalised / unnormalised.sum(), rel=1e-12)


def test_one_toy_term_alone_and_none_means_not_applied(row_city):
    pf = _filter(row_city, extra_terms=(LinearTerm("a", 0), LinearTerm("b", 1)))
    _hand_built(pf, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], np.log([0.5, 0.25, 0.25]))
    pf.update({"a": 2.0, "b": None, "unknown sensor": 7.0})  # no term of that name: not used
    expected = normalise_log_weights(np.log([0.5, 0.25, 0.25]) + np.array([0.0, 2.0, 0.0]))
    np.testing.assert_array_equal(pf.log_weights, expected)
    before = pf.log_weights.copy()
    pf.update({})  # nothing measured: nothing weighed, nothing resampled
    np.testing.assert_array_equal(pf.log_weights, before)


def test_terms_need_distinct_names_and_finite_per_particle_values(row_city):
    with pytest.raises(ValueError, match="distinct names"):
        _filter(row_city, extra_terms=(LinearTerm("a"), LinearTerm("a")))

    class Broken(LinearTerm):
        def log_likelihood(self, particles, z):
            return np.full(len(particles), np.nan)

    pf = _filter(row_city, extra_terms=(Broken("broken"), LinearTerm("fine")))
    with pytest.raises(ValueError, match=r"terms \['broken'\] must give finite"):
        pf.update({"broken": 1.0, "fine": 1.0})

    class Short(LinearTerm):
        def log_likelihood(self, particles, z):
            return np.zeros(len(particles) - 1)

    pf = _filter(row_city, extra_terms=(Short("short"),))
    with pytest.raises(ValueError, match=r"'short' must give 400 log-likelihoods, got shape \(399"):
        pf.update({"short": 1.0})


def test_without_the_range_term_the_filter_is_the_no_cooperation_filter(row_city):
    """A filter holding the range term, never given a range measurement, runs bit for bit as one
    without it (the same random draws): removing the term is the old no-cooperation path."""
    config = CooperationConfig()
    with_range = _filter(
        row_city, extra_terms=(CommunicationRangeTerm(6.0, config),), **_DEFAULT_PARTS
    )
    plain = _filter(row_city, **_DEFAULT_PARTS)
    rng = np.random.default_rng(11)
    for _ in range(25):
        probs, yaw = rng.dirichlet(np.ones(3)), float(rng.uniform(-3, 3))
        for pf in (with_range, plain):
            pf.predict(0.5, 0.05, 0.5)
            pf.update({"landmark": probs, "magnetometer": yaw, "range": None})
        np.testing.assert_array_equal(with_range.particles, plain.particles)
        np.testing.assert_array_equal(with_range.log_weights, plain.log_weights)
    assert plain.stats == with_range.stats and plain.stats["resampled"] > 0


# the default resampling, injection and resetting (the test above must also cover them)
_DEFAULT_PARTS = dict(
    resampling=ResamplingConfig(),
    injection=InjectionConfig(),
    landmark_injection=LandmarkInjectionConfig(),
)


def test_the_range_term_adds_its_log_likelihood_to_the_landmark_term(row_city):
    config = CooperationConfig()
    term = CommunicationRangeTerm(6.0, config)
    pf = _filter(
        row_city, extra_terms=(term,), measurement=MeasurementConfig(use_magnetometer=False)
    )
    # three particles in the open, west of building 0, all facing away from it (see nothing)
    particles = [[-10.0, 0.0, np.pi], [-4.0, 0.0, np.pi], [0.0, 15.0, np.pi]]
    _hand_built(pf, particles, np.log(np.full(3, 1.0 / 3.0)))
    neighbour = RangeNeighbour(1, 1, BeliefSummary(np.array([-10.0, 0.0]), np.eye(2) * 0.25, 0.9))
    z = RangeMeasurement((neighbour,), 0.5)
    probs = np.array([0.1, 0.1, 0.8])
    landmark = pf.measurement_model.log_likelihood(pf.particles, probs)
    expected = normalise_log_weights(
        np.log(np.full(3, 1.0 / 3.0))
        + (landmark + range_log_likelihood(pf.particles, [neighbour], 6.0, config, 0.5))
    )
    pf.update({"landmark": probs, "range": z})
    np.testing.assert_array_equal(pf.log_weights, expected)
    # the particle on the neighbour gains, the one 15 m away loses
    assert pf.weights()[0] > pf.weights()[1] > pf.weights()[2]


def test_a_start_without_a_stated_yaw_takes_it_from_the_yaw_proposal(row_city):
    compass = ConstantYawTerm()
    config = FilterConfig(n_particles=50, **STILL)
    pf = ParticleFilter(
        row_city,
        np.random.default_rng(0),
        **_parts_of(ParticleFilter.from_config(row_city, config, np.random.default_rng(0))),
        terms=None,
        yaw_proposal=None,
    )
    assert pf.yaw_proposal is None and [t.name for t in pf.terms] == ["landmark"]
    with pytest.raises(ValueError, match="not one of the terms"):
        _rebuilt(pf, terms=(pf.measurement_model,), yaw_proposal=compass)
    pf = _rebuilt(pf, terms=(pf.measurement_model, compass), yaw_proposal=compass)
    pf.initialize(StartPrior(StartConfig()))  # global: uniform yaw, waiting for the proposal
    assert pf.start_yaw_pending and np.ptp(pf.particles[:, 2]) > 1.0
    pf.update({"compass": 1.25})
    # every particle faces the proposal, and the compass term did not weight this update
    assert not pf.start_yaw_pending
    np.testing.assert_array_equal(pf.particles[:, 2], np.full(len(pf.particles), 1.25))
    assert np.ptp(pf.log_weights) == 0.0
    pf.particles[:2, 2] = [1.25, 0.25]
    pf.update({"compass": 1.25})  # from now on the term weights
    assert pf.log_weights[0] - pf.log_weights[1] == pytest.approx(1.0)
    # a stated yaw: the proposal never replaces it, the first update is weighted
    pf.initialize(StartPrior(StartConfig(kind="pose", pose=(-10.0, 0.0, 0.5), sigma_xy_m=1.0)))
    assert not pf.start_yaw_pending
    yaws = pf.particles[:, 2].copy()
    pf.update({"compass": 1.25})
    np.testing.assert_array_equal(pf.particles[:, 2], yaws)
    assert np.ptp(pf.log_weights) > 0.0


def _parts_of(pf: ParticleFilter) -> dict:
    return dict(
        n_particles=pf.n_particles,
        initial_particles=pf.initial_particles,
        n_reference_poses=pf.n_reference_poses,
        motion_model=pf.motion_model,
        measurement_model=pf.measurement_model,
        resampler=pf.resampler,
        roughening=pf.roughening,
        injector=pf.injector,
        estimator=pf.estimator,
        landmark_injector=pf.landmark_injector,
    )


def _rebuilt(pf: ParticleFilter, **terms) -> ParticleFilter:
    return ParticleFilter(pf.city, pf.rng, **_parts_of(pf), **terms)


def test_a_yaw_alone_is_the_magnetometer_term_then_ess_resampling(row_city):
    """The step without a camera view (RobotPipeline.skip_step): von Mises weights only."""
    std = 0.5
    pf = _filter(row_city, measurement=MeasurementConfig(magnetometer_yaw_std_rad=std))
    pf.update({"magnetometer": 0.3})  # the global start's first yaw: the proposal, no weight
    _hand_built(pf, [[-10.0, 0.0, 0.3], [-10.0, 0.0, 1.3]], np.log([0.5, 0.5]))
    ratio_before = pf.last_view_log_ratio
    pf.update({"magnetometer": 0.3})
    vm = MagnetometerModel(std).log_likelihood(pf.particles, 0.3)
    np.testing.assert_array_equal(pf.log_weights, normalise_log_weights(np.log([0.5, 0.5]) + vm))
    assert pf.last_view_log_ratio == ratio_before  # no landmark view: augmented MCL untouched


def test_range_measurement_exponent_follows_the_status():
    config = CooperationConfig(likelihood_exponent=0.5, tracking_likelihood_exponent=0.05)
    neighbour = RangeNeighbour(1, 1, BeliefSummary(np.zeros(2), np.eye(2), 0.9))
    assert range_measurement([neighbour], True, config).exponent == 0.05
    assert range_measurement([neighbour], False, config) == RangeMeasurement((neighbour,), 0.5)
    assert range_measurement([], False, config) is None
    off = CooperationConfig(likelihood_exponent=0.0, tracking_likelihood_exponent=0.0)
    assert range_measurement([neighbour], False, off) is None


def test_fused_owners_by_mode():
    others = [GossipEntry(4, 1, 0.0, np.array([0.5, 0.5])), GossipEntry(1, 2, 0.0, np.ones(2) / 2)]
    assert fused_owners(2, others, "oracle") == ()
    assert fused_owners(2, others, "single") == (2,)
    for mode in ("nbc", "wnbc", "coop"):
        assert fused_owners(2, others, mode) == (1, 2, 4)
    assert fused_owners(2, [], "wnbc") == (2,)


def test_reported_covariance_adds_the_floor_to_x_and_y_only():
    monitor = RecoveryMonitor(RecoveryConfig(covariance_floor_m2=2.0), CooperationConfig(), 6.0)
    covariance = np.array([[1.0, 0.5, 0.1], [0.5, 3.0, 0.2], [0.1, 0.2, 0.04]])
    reported = monitor.reported_covariance(covariance)
    np.testing.assert_array_equal(reported, [[3.0, 0.5, 0.1], [0.5, 5.0, 0.2], [0.1, 0.2, 0.04]])
    assert covariance[0, 0] == 1.0  # a copy
