"""Fusion mode "coop": belief summaries, the range likelihood and recovery, on hand-built inputs."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from agent.config import CooperationConfig, RecoveryConfig
from agent.cooperation import (
    RANGE_ROWS,
    BeliefSummary,
    RangeNeighbour,
    check_belief,
    in_range_probability,
    range_log_likelihood,
    usable_neighbours,
)
from agent.gossip import GossipEntry
from agent.recovery import RecoveryMonitor
from agent.validation import InvalidInput

COOP = CooperationConfig()


def belief(x, y, var=0.25, confidence=1.0):
    return BeliefSummary(np.array([x, y]), np.eye(2) * var, confidence)


def test_in_range_probability_is_half_on_the_disk_edge_and_falls_off():
    b = belief(0.0, 0.0, var=0.0)
    points = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 7.0], [20.0, 0.0]])
    p = in_range_probability(points, b, 6.0, softness_m=1.0)
    assert p[0] == pytest.approx(1.0, abs=1e-6) and p[1] == pytest.approx(0.5, abs=1e-7)
    # Phi(-1) = 0.1587
    assert p[2] == pytest.approx(0.5 * (1 + math.erf(-1 / math.sqrt(2))), abs=1e-6)
    assert p[3] < 1e-12


def test_range_likelihood_is_a_bounded_robust_mixture():
    particles = np.array([[1.0, 0.0, 0.0], [50.0, 50.0, 0.0]])
    near = RangeNeighbour(1, 1, belief(0.0, 0.0))
    log_like = range_log_likelihood(particles, [near], 6.0, COOP)
    assert log_like[0] == pytest.approx(0.0, abs=1e-5)
    # confidence 1: a = 1 - outlier
    floor = COOP.likelihood_exponent * math.log(COOP.outlier_probability)
    assert log_like[1] == pytest.approx(floor, abs=1e-9)
    half = range_log_likelihood(
        particles, [RangeNeighbour(1, 1, belief(0.0, 0.0, confidence=0.5))], 6.0, COOP
    )
    assert half[1] == pytest.approx(COOP.likelihood_exponent * math.log(1 - 0.5 * 0.9), abs=1e-9)


def test_a_far_wrong_neighbour_does_not_reshape_my_cloud():
    """All my particles far from a (wrong) neighbour: every one gets the same factor, the weights
    keep their shape."""
    rng = np.random.default_rng(0)
    cloud = np.column_stack([rng.normal(20.0, 2.0, 500), rng.normal(0.0, 2.0, 500), np.zeros(500)])
    wrong = RangeNeighbour(4, 1, belief(110.0, 100.0))
    log_like = range_log_likelihood(cloud, [wrong], 6.0, COOP)
    assert np.ptp(log_like) < 1e-12


def test_only_confident_narrow_summaries_within_max_hops_are_used():
    probs = np.array([0.5, 0.5])
    entries = [
        GossipEntry(1, 1, 0.0, probs, belief(0, 0)),
        GossipEntry(2, 1, 0.0, probs, belief(0, 0, confidence=0.2)),  # not confident
        GossipEntry(3, 1, 0.0, probs, belief(0, 0, var=100.0)),  # 10 m std: too wide
        GossipEntry(4, 3, 0.0, probs, belief(0, 0)),  # 3 hops > max_hops
        GossipEntry(5, 2, 0.0, probs, None),
    ]
    assert [n.owner for n in usable_neighbours(entries, COOP)] == [1]


def test_a_neighbour_heard_only_through_others_is_farther_than_the_range():
    """hops >= 2: j is within hops * rho but not within rho (no direct link); beyond max_hops only
    the latter."""
    particles = np.array([[2.0, 0.0, 0.0], [9.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    two_hops = RangeNeighbour(1, 2, belief(0.0, 0.0, var=0.0))
    on = range_log_likelihood(particles, [two_hops], 6.0, COOP)
    off = range_log_likelihood(particles, [two_hops], 6.0, CooperationConfig(out_of_range=False))
    assert off[0] == pytest.approx(off[1], abs=1e-3)  # both well inside 12 m: about the same
    assert on[1] > on[0] + 0.5 * COOP.likelihood_exponent  # 2 m from j is implausible, 9 m is not
    assert on[1] == pytest.approx(off[1], abs=1e-3)
    far = RangeNeighbour(1, COOP.max_hops + 1, belief(0.0, 0.0, var=0.0))
    only_out = range_log_likelihood(particles, [far], 6.0, COOP)
    assert (
        only_out[2] == pytest.approx(0.0, abs=1e-9)
        and only_out[0] < -0.5 * COOP.likelihood_exponent
    )
    assert np.all(
        range_log_likelihood(particles, [far], 6.0, CooperationConfig(out_of_range=False)) == 0.0
    )
    entries = [GossipEntry(1, COOP.max_hops + 1, 0.0, np.array([0.5, 0.5]), belief(0, 0))]
    assert usable_neighbours(entries, COOP) == []
    assert [n.hops for n in usable_neighbours(entries, COOP, any_hops=True)] == [COOP.max_hops + 1]


def _range_log_likelihood_one_at_a_time(particles, neighbours, comm_range_m, config):
    """The plain twin of range_log_likelihood: one neighbour at a time (as before issue 21)."""
    log_like = np.zeros(len(particles))
    keep = 1.0 - config.outlier_probability
    softness = config.range_softness_m
    for n in neighbours:
        weight = keep * n.belief.confidence
        if n.hops <= config.max_hops:
            p_in = in_range_probability(particles, n.belief, n.hops * comm_range_m, softness)
        elif config.out_of_range:
            p_in = np.ones(len(particles))
        else:
            continue
        if n.hops >= 2 and config.out_of_range:
            p_in = p_in * (1.0 - in_range_probability(particles, n.belief, comm_range_m, softness))
        log_like += np.log((1.0 - weight) + weight * p_in)
    return config.likelihood_exponent * log_like


def test_erf_in_place_is_the_one_expression_formula_bit_for_bit_and_close_to_math_erf():
    """agent.cooperation._erf evaluates Abramowitz & Stegun 7.1.26 in place; the same operations
    in the same order as the formula written out, so the range term's numbers did not change."""
    from agent.cooperation import _erf, _normal_cdf

    def written_out(x):
        a = np.abs(x)
        t = 1.0 / (1.0 + 0.3275911 * a)
        poly = t * (
            0.254829592
            + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
        )
        return np.sign(x) * (1.0 - poly * np.exp(-a * a))

    rng = np.random.default_rng(5)
    edges = [0.0, -0.0, 1e-300, -1e-300, 5e-324, 8.2, -8.4, 40.0, -40.0, np.inf, -np.inf]
    x = np.concatenate([rng.normal(0.0, 4.0, 50_000), edges])
    assert _erf(x).tobytes() == written_out(x).tobytes()
    z = rng.normal(0.0, 5.0, (7, 300))
    assert _normal_cdf(z).tobytes() == (0.5 * (1.0 + written_out(z / math.sqrt(2.0)))).tobytes()
    assert _normal_cdf(np.float64(0.0)).shape == () and _normal_cdf(np.float64(0.0)) == 0.5
    exact = np.array([math.erf(v) for v in x[:2000]])
    assert np.max(np.abs(_erf(x[:2000]) - exact)) < 1.5e-7


@pytest.mark.parametrize("out_of_range", [True, False])
def test_range_likelihood_in_blocks_equals_one_neighbour_at_a_time_bit_for_bit(out_of_range):
    rng = np.random.default_rng(21)
    config = CooperationConfig(out_of_range=out_of_range)
    particles = np.column_stack([rng.uniform(-40, 40, (2000, 2)), rng.uniform(-3, 3, 2000)])
    neighbours = []
    for owner in range(70):  # more than one block of RANGE_ROWS, every hop count up to 5
        a = rng.normal(size=(2, 2))
        covariance = a @ a.T
        covariance = 0.5 * (covariance + covariance.T)
        summary = BeliefSummary(rng.uniform(-30, 30, 2), covariance, rng.uniform(0.5, 1.0))
        neighbours.append(RangeNeighbour(owner, int(rng.integers(1, 6)), summary))
    for count in (0, 1, RANGE_ROWS - 1, RANGE_ROWS, RANGE_ROWS + 1, 2 * RANGE_ROWS + 1, 70):
        got = range_log_likelihood(particles, neighbours[:count], 6.0, config)
        want = _range_log_likelihood_one_at_a_time(particles, neighbours[:count], 6.0, config)
        assert got.tobytes() == want.tobytes(), count


@pytest.mark.parametrize(
    "position, covariance, confidence",
    [
        ([np.nan, 0.0], np.eye(2), 0.5),
        ([0.0, 0.0], -np.eye(2), 0.5),
        ([0.0, 0.0], [[1.0, 0.5], [0.2, 1.0]], 0.5),
        ([500.0, 0.0], np.eye(2), 0.5),
        ([0.0, 0.0], np.eye(2), 1.5),
        ([0.0, 0.0], [[1.0, 3.0], [3.0, 1.0]], 0.5),
    ],
)
def test_bad_beliefs_are_rejected(position, covariance, confidence):
    with pytest.raises(InvalidInput) as error:
        check_belief(
            BeliefSummary(np.array(position), np.array(covariance), confidence),
            (-10, -10, 130, 130),
        )
    assert error.value.reason == "bad_belief"


def test_a_belief_summary_is_checked_as_any_other_summary_and_kept_as_it_is():
    """check_belief's BeliefSummary path (its numbers as they are) and the path for anything else
    with the same fields give the same verdicts; a good summary comes back as itself."""
    bounds = (-10, -10, 130, 130)
    cases = [
        ([1.0, 2.0], [[1.0, 0.5], [0.5, 1.0]], 0.5, True),
        ([0.0, 0.0], np.zeros((2, 2)), 0.0, True),
        ([130.0, -10.0], np.eye(2), 1.0, True),
        ([np.inf, 0.0], np.eye(2), 0.5, False),
        ([0.0, 0.0], [[np.nan, 0.0], [0.0, 1.0]], 0.5, False),
        ([0.0, 0.0], np.eye(2), np.nan, False),
        ([0.0, 0.0], [[1.0, 0.5], [0.2, 1.0]], 0.5, False),
        ([0.0, 0.0], [[1.0, 3.0], [3.0, 1.0]], 0.5, False),
        ([0.0, 0.0], -np.eye(2), 0.5, False),
        ([0.0, 0.0], np.eye(2) * 2e6, 0.5, False),
        ([130.5, 0.0], np.eye(2), 0.5, False),
        ([0.0, 0.0], np.eye(2), -0.1, False),
    ]
    for position, covariance, confidence, good in cases:
        summary = BeliefSummary(np.array(position), np.array(covariance), confidence)
        alike = SimpleNamespace(
            position_m=summary.position_m,
            covariance_m2=summary.covariance_m2,
            confidence=summary.confidence,
        )
        for with_bounds in (bounds, None):
            outcomes = []
            for given in (summary, alike):
                try:
                    outcomes.append(check_belief(given, with_bounds))
                except InvalidInput as error:
                    assert error.reason == "bad_belief"
                    outcomes.append(None)
            fast, other = outcomes
            off_map_only = position == [130.5, 0.0] and with_bounds is None
            assert (fast is not None) == (other is not None) == (good or off_map_only), position
            if fast is not None:
                assert fast is summary and fast == other


def _monitor():
    return RecoveryMonitor(RecoveryConfig(), COOP, 6.0)


def test_status_goes_global_tracking_lost_on_persistent_bad_views():
    monitor = _monitor()
    assert monitor.status == "global" and monitor.confidence == 0.0
    assert monitor.observe(1.0, 0.95, 1.0, np.zeros(2), np.eye(2), []) == "tracking"
    assert monitor.confidence == pytest.approx(0.95)
    steps = 0
    while monitor.status == "tracking" and steps < 1000:
        monitor.observe(-2.0, 0.95, 1.0, np.zeros(2), np.eye(2), [])
        steps += 1
    assert monitor.status == "lost" and monitor.confidence == 0.0 and steps < 200


def test_confident_disagreeing_neighbours_make_a_less_confident_robot_lost_not_a_more_confident():
    far = [RangeNeighbour(1, 1, belief(100.0, 100.0, confidence=1.0))]
    weak = _monitor()
    weak.observe(1.0, 0.85, 1.0, np.zeros(2), np.eye(2), [])
    for _ in range(RecoveryConfig().conflict_after_steps):
        weak.observe(1.0, 0.85, 1.0, np.zeros(2), np.eye(2), far)
    assert weak.status == "lost"
    strong = _monitor()
    for _ in range(50):
        strong.observe(
            1.0,
            1.0,
            1.0,
            np.zeros(2),
            np.eye(2),
            [RangeNeighbour(1, 1, belief(100.0, 100.0, confidence=0.9))],
        )
    assert strong.status == "tracking"


def test_redraw_samples_around_neighbours_only_when_not_tracking():
    rng = np.random.default_rng(1)
    monitor = _monitor()
    neighbours = [RangeNeighbour(1, 1, belief(50.0, 20.0, var=0.0))]
    free = lambda n: np.zeros((n, 3))  # noqa: E731
    poses, n_global = monitor.redraw_poses(neighbours, 1000, 0.5, rng, free)
    assert n_global == 0 and len(poses) == 100
    assert np.all(np.hypot(poses[:, 0] - 50.0, poses[:, 1] - 20.0) <= 6.0 + 1e-9)
    assert abs(np.mean(poses[:, 2]) - 0.5) < 0.1
    monitor.observe(1.0, 0.95, 1.0, np.zeros(2), np.eye(2), [])
    assert monitor.status == "tracking"
    assert len(monitor.redraw_poses(neighbours, 1000, 0.5, rng, free)[0]) == 0
