"""WNBC fusion, eqs (12)-(16), and input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.config import FusionConfig
from agent.fusion import (
    fuse,
    relevance,
    relevance_from_hops,
    relevance_from_yaw,
    temper,
    wnbc_update,
)
from agent.gossip import GossipEntry
from agent.validation import InvalidInput, check_probability_vector, check_yaw

FLOOR = 1e-12
PRINTED = {
    "hop_relevance": "power",
    "relevance_rule": "prior",
    "neighbour_exponent": 1.0,
}  # the paper's formulas


def test_eq14_values_by_hand():
    # rho = 6 m, H = 12 m -> exponent 0.5: r = 1 -> 1, r = 4 -> 1/2, r = 9 -> 1/3
    assert relevance_from_hops([1, 4, 9], 6.0, 12.0) == pytest.approx([1.0, 0.5, 1.0 / 3.0])
    with pytest.raises(ValueError):
        relevance_from_hops(0, 6.0, 12.0)


def test_eq15_values_by_hand():
    assert relevance_from_yaw([0.0, math.pi / 2, math.pi], 2.0) == pytest.approx([1.0, 0.25, 0.0])
    assert relevance_from_yaw(math.pi / 3, 1.0) == pytest.approx(0.75)


def test_eq16_is_the_product():
    assert relevance(4, math.pi / 2, 6.0, 12.0, 2.0) == pytest.approx(0.5 * 0.25)


def test_eq12_full_relevance_is_normalised_product():
    prior, likelihood = np.array([0.5, 0.3, 0.2]), np.array([0.1, 0.6, 0.3])
    expected = prior * likelihood / np.sum(prior * likelihood)
    assert wnbc_update(prior, likelihood, 1.0, FLOOR) == pytest.approx(expected)


def test_eq12_zero_relevance_keeps_prior_and_half_mixes():
    prior, likelihood = np.array([0.5, 0.3, 0.2]), np.array([0.1, 0.6, 0.3])
    assert wnbc_update(prior, likelihood, 0.0, FLOOR) == pytest.approx(prior)
    product = prior * likelihood / np.sum(prior * likelihood)
    assert wnbc_update(prior, likelihood, 0.5, FLOOR) == pytest.approx(0.5 * product + 0.5 * prior)


def test_eq12_zero_normaliser_keeps_prior():
    prior = np.array([1.0, 0.0])
    assert wnbc_update(prior, np.array([0.0, 1.0]), 1.0, FLOOR) == pytest.approx(prior)


def entry(owner, hops, yaw, probs):
    return GossipEntry(owner, hops, yaw, np.asarray(probs, dtype=float))


def test_modes():
    own = entry(0, 0, 0.0, [0.6, 0.3, 0.1])
    other = entry(1, 1, math.pi / 2, [0.2, 0.7, 0.1])
    config = FusionConfig(mode="single", probability_floor=FLOOR)
    assert fuse(own, [other], config, 6.0, 6.0) == pytest.approx(own.probs)
    nbc = fuse(own, [other], FusionConfig(mode="nbc", probability_floor=FLOOR), 6.0, 6.0)
    product = own.probs * other.probs
    assert nbc == pytest.approx(product / product.sum())
    # wnbc: hops 1 -> p(R|r) = 1, dphi = pi/2 -> p(R|dphi) = 0.25 (concentration 2)
    wnbc = fuse(
        own, [other], FusionConfig(mode="wnbc", probability_floor=FLOOR, **PRINTED), 6.0, 6.0
    )
    assert wnbc == pytest.approx(0.25 * product / product.sum() + 0.75 * own.probs)


def test_nbc_of_many_equals_normalised_product():
    rng = np.random.default_rng(1)
    vectors = rng.dirichlet(np.ones(5), size=6)
    own = entry(0, 0, 0.0, vectors[0])
    others = [entry(i, 1 + i % 3, 0.3 * i, vectors[i]) for i in range(1, 6)]
    product = np.prod(vectors, axis=0)
    assert fuse(
        own, others, FusionConfig(mode="nbc", probability_floor=FLOOR), 6, 6
    ) == pytest.approx(product / product.sum())


def test_oracle_mode_with_and_without_none_class():
    own = entry(0, 0, 0.0, [0.25, 0.25, 0.25, 0.25])
    config = FusionConfig(mode="oracle")
    assert list(fuse(own, [], config, 6, 6, oracle_label=2, n_landmarks=4)) == [0, 0, 1, 0]
    assert list(fuse(own, [], config, 6, 6, oracle_label=-1, n_landmarks=3)) == [0, 0, 0, 1]
    assert list(fuse(own, [], config, 6, 6, oracle_label=-1, n_landmarks=4)) == [0.25] * 4
    with pytest.raises(ValueError, match="oracle_label"):
        fuse(own, [], config, 6, 6, n_landmarks=4)
    with pytest.raises(ValueError, match="outside"):
        fuse(own, [], config, 6, 6, oracle_label=4, n_landmarks=4)


@pytest.mark.parametrize(
    "views, on_landmark, on_empty",
    [
        ("all", [0, 0, 1, 0], [0, 0, 0, 1]),
        ("empty", [0.4, 0.3, 0.2, 0.1], [0, 0, 0, 1]),  # the CNN where a landmark is in view
        ("landmark", [0, 0, 1, 0], [0.4, 0.3, 0.2, 0.1]),  # the CNN on empty views
    ],
)
def test_oracle_on_one_kind_of_view_and_the_cnn_on_the_other(views, on_landmark, on_empty):
    own = entry(0, 0, 0.0, [0.4, 0.3, 0.2, 0.1])
    config = FusionConfig(mode="oracle", oracle_views=views, probability_floor=0.0)
    landmark = fuse(own, [], config, 6, 6, oracle_label=2, n_landmarks=3)
    empty = fuse(own, [], config, 6, 6, oracle_label=-1, n_landmarks=3)
    assert landmark == pytest.approx(on_landmark) and empty == pytest.approx(on_empty)
    with pytest.raises(ValueError, match="oracle_label"):  # the label is checked in every case
        fuse(own, [], config, 6, 6, n_landmarks=3)
    with pytest.raises(ValueError, match="oracle_views"):
        FusionConfig(mode="oracle", oracle_views="some")


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=1, max_value=7),
    st.randoms(),
)
def test_wnbc_independent_of_arrival_order(seed, n_others, shuffler):
    rng = np.random.default_rng(seed)
    own = entry(0, 0, 0.2, rng.dirichlet(np.ones(4)))
    others = [
        entry(i, int(rng.integers(1, 4)), float(rng.uniform(-3, 3)), rng.dirichlet(np.ones(4)))
        for i in range(1, n_others + 1)
    ]
    shuffled = list(others)
    shuffler.shuffle(shuffled)
    config = FusionConfig(mode="wnbc")
    a = fuse(own, others, config, 6.0, 9.0)
    b = fuse(own, shuffled, config, 6.0, 9.0)
    assert np.array_equal(a, b)
    assert np.all(np.isfinite(a)) and a.sum() == pytest.approx(1.0)


@pytest.mark.parametrize(
    "bad, reason",
    [
        ([np.nan, 1.0], "bad_probs"),
        ([np.inf, 0.0], "bad_probs"),
        ([-0.1, 1.1], "bad_probs"),
        ([0.2, 0.2], "bad_probs"),
        ([0.5, 0.5, 0.0], "bad_length"),
        ([], "bad_probs"),
        ("abc", "bad_probs"),
    ],
)
def test_bad_vectors_rejected(bad, reason):
    with pytest.raises(InvalidInput) as error:
        check_probability_vector(bad, expected_length=2, name="vector of robot 3")
    assert error.value.reason == reason and "vector of robot 3" in str(error.value)


def test_bad_other_vector_and_yaw_rejected_by_fuse():
    own = entry(0, 0, 0.0, [0.5, 0.5])
    config = FusionConfig(mode="wnbc")
    with pytest.raises(ValueError, match="robot 2"):
        fuse(own, [entry(2, 1, 0.0, [0.5, 0.4, 0.1])], config, 6, 6)
    with pytest.raises(ValueError, match="yaw of robot 2"):
        fuse(own, [entry(2, 1, float("nan"), [0.5, 0.5])], config, 6, 6)
    with pytest.raises(ValueError, match="duplicate"):
        fuse(own, [entry(2, 1, 0.0, [0.5, 0.5]), entry(2, 2, 0.0, [0.5, 0.5])], config, 6, 6)
    with pytest.raises(ValueError):
        check_yaw(float("inf"))


def test_extreme_vectors_never_nan():
    own = entry(0, 0, 0.0, [1.0, 0.0, 0.0])
    others = [entry(1, 1, 0.0, [0.0, 1.0, 0.0]), entry(2, 1, 0.0, [0.0, 0.0, 1.0])]
    fused = fuse(own, others, FusionConfig(mode="nbc"), 6, 6)
    assert np.all(np.isfinite(fused)) and fused.sum() == pytest.approx(1.0) and np.all(fused > 0)


# ---- eq (14) readings and the "evidence" rule of eq (12) -----------------------------------------
def test_eq14_exp_and_overlap_readings_by_hand():
    # rho = 6 m, H = 12 m, hop_distance_fraction 0.5 -> d / H = 0.25 r
    assert relevance_from_hops([1, 2, 3], 6.0, 12.0, "exp") == pytest.approx(
        [math.exp(-0.25), math.exp(-0.5), math.exp(-0.75)]
    )
    # floored at min_relevance 0.05
    assert relevance_from_hops([1, 2, 3, 4, 8], 6.0, 12.0, "overlap") == pytest.approx(
        [0.75, 0.5, 0.25, 0.05, 0.05]
    )
    assert (
        relevance_from_hops(1, 6.0, 12.0, "overlap", hop_distance_fraction=1.0, min_relevance=0.0)
        == 0.5
    )
    with pytest.raises(ValueError, match="unknown hop relevance"):
        relevance_from_hops(1, 6.0, 12.0, "cubic")
    with pytest.raises(ValueError, match="hop_distance_fraction"):
        relevance_from_hops(1, 6.0, 12.0, "exp", hop_distance_fraction=0.0)


def test_eq16_with_overlap_reading():
    assert relevance(1, math.pi / 2, 6.0, 12.0, 2.0, "overlap") == pytest.approx(0.75 * 0.25)


def test_eq12_evidence_rule_by_hand():
    prior, likelihood = np.array([0.5, 0.3, 0.2]), np.array([0.1, 0.6, 0.3])
    mixed = 0.5 * likelihood + 0.5 * likelihood.mean()  # mean = 1/3
    expected = prior * mixed / np.sum(prior * mixed)
    assert wnbc_update(prior, likelihood, 0.5, FLOOR, "evidence") == pytest.approx(expected)
    # P(R) = 1: the NBC product; P(R) = 0: the prior
    assert wnbc_update(prior, likelihood, 1.0, FLOOR, "evidence") == pytest.approx(
        prior * likelihood / np.sum(prior * likelihood)
    )
    assert wnbc_update(prior, likelihood, 0.0, FLOOR, "evidence") == pytest.approx(prior)
    with pytest.raises(ValueError, match="unknown relevance rule"):
        wnbc_update(prior, likelihood, 0.5, FLOOR, "posterior")


def test_evidence_rule_lets_a_disagreeing_vector_weigh_less_than_eq12():
    own = np.array([0.9, 0.05, 0.05])
    other = np.array([0.05, 0.9, 0.05])
    printed = wnbc_update(own, other, 0.7, FLOOR, "prior")
    evidence = wnbc_update(own, other, 0.7, FLOOR, "evidence")
    assert evidence[0] > printed[0] and evidence.argmax() == 0


def test_fuse_uses_configured_reading_and_rule():
    own = entry(0, 0, 0.0, [0.6, 0.3, 0.1])
    other = entry(1, 1, 0.0, [0.2, 0.7, 0.1])
    config = FusionConfig(
        mode="wnbc",
        probability_floor=FLOOR,
        hop_relevance="overlap",
        relevance_rule="evidence",
        neighbour_exponent=1.0,
    )
    p_r = 1.0 - 0.5 * 6.0 / 12.0  # one hop, same yaw: 0.75
    mixed = p_r * other.probs + (1 - p_r) * other.probs.mean()
    expected = own.probs * mixed / np.sum(own.probs * mixed)
    assert fuse(own, [other], config, 6.0, 12.0) == pytest.approx(expected)


def test_temper_by_hand():
    assert temper(np.array([0.64, 0.36]), 0.5) == pytest.approx([0.8 / 1.4, 0.6 / 1.4])
    likelihood = np.array([0.2, 0.8])
    assert temper(likelihood, 1.0) is likelihood


def test_neighbour_exponent_tempers_only_the_others():
    own = entry(0, 0, 0.0, [0.6, 0.3, 0.1])
    other = entry(1, 1, 0.0, [0.04, 0.81, 0.15])
    # power reading, one hop, same yaw: P(R) = 1
    config = FusionConfig(
        mode="wnbc", probability_floor=FLOOR, hop_relevance="power", neighbour_exponent=0.5
    )
    tempered = np.sqrt(other.probs) / np.sqrt(other.probs).sum()
    expected = own.probs * tempered / np.sum(own.probs * tempered)
    assert fuse(own, [other], config, 6.0, 12.0) == pytest.approx(expected)
    single = FusionConfig(mode="single", probability_floor=FLOOR, neighbour_exponent=0.5)
    assert fuse(own, [other], single, 6.0, 12.0) == pytest.approx(own.probs)
    # the paper's NBC: untempered
    nbc = FusionConfig(mode="nbc", probability_floor=FLOOR, neighbour_exponent=0.5)
    assert fuse(own, [other], nbc, 6.0, 12.0) == pytest.approx(
        own.probs * other.probs / np.sum(own.probs * other.probs)
    )
    with pytest.raises(ValueError, match="neighbour_exponent"):
        fuse(own, [other], FusionConfig(mode="wnbc", neighbour_exponent=0.0), 6.0, 12.0)


def test_default_wnbc_never_nan_on_extreme_vectors():
    own = entry(0, 0, 0.0, [1.0, 0.0, 0.0])
    others = [entry(1, 1, 0.0, [0.0, 1.0, 0.0]), entry(2, 2, math.pi, [0.0, 0.0, 1.0])]
    fused = fuse(own, others, FusionConfig(), 6, 10.5)
    assert np.all(np.isfinite(fused)) and fused.sum() == pytest.approx(1.0) and fused.argmax() == 0


def test_class_prior_makes_others_likelihoods_and_keeps_the_own_posterior():
    """Posteriors under class shares pi: two robots' independent views fuse to
    pi * L1 * L2 = q1 * q2 / pi (NBC with full relevance), not q1 * q2."""
    prior = np.array([0.2, 0.2, 0.6])
    own = entry(0, 0, 0.0, [0.3, 0.1, 0.6])
    other = entry(1, 1, 0.0, [0.5, 0.1, 0.4])
    # one hop, same yaw: P(R) = 1
    config = FusionConfig(
        mode="wnbc", probability_floor=FLOOR, hop_relevance="power", neighbour_exponent=1.0
    )
    expected = own.probs * other.probs / prior
    expected /= expected.sum()
    got = fuse(own, [other], config, 6.0, 12.0, class_log_prior=np.log(prior))
    assert got == pytest.approx(expected)
    assert fuse(own, [other], config, 6.0, 12.0) != pytest.approx(expected)  # uniform pi
    # evidence rule: p(z_h | unrelated) = sum_l pi_l p(z_h | l)
    evidence = FusionConfig(
        mode="wnbc", probability_floor=FLOOR, relevance_rule="evidence", neighbour_exponent=1.0
    )
    p_r = 1.0 - 0.5 * 6.0 / 12.0  # overlap reading, one hop: 0.75
    likelihood = other.probs / prior / np.sum(other.probs / prior)
    mixed = p_r * likelihood + (1 - p_r) * (prior @ likelihood)
    want = own.probs * mixed / np.sum(own.probs * mixed)
    assert fuse(own, [other], evidence, 6.0, 12.0, class_log_prior=np.log(prior)) == (
        pytest.approx(want)
    )
    with pytest.raises(ValueError, match="class_log_prior"):
        fuse(own, [other], config, 6.0, 12.0, class_log_prior=np.zeros(2))


def test_fused_exponent_scales_the_evidence_around_the_prior_only_when_others_were_fused():
    prior = np.array([0.25, 0.25, 0.5])
    own = entry(0, 0, 0.0, [0.6, 0.1, 0.3])
    other = entry(1, 1, 0.0, [0.5, 0.1, 0.4])
    base = dict(mode="wnbc", probability_floor=FLOOR, hop_relevance="power", neighbour_exponent=1.0)
    plain = fuse(own, [other], FusionConfig(**base), 6.0, 12.0, class_log_prior=np.log(prior))
    half = FusionConfig(**base, fused_exponent=0.5)
    want = prior * np.sqrt(plain / prior)
    want /= want.sum()
    assert fuse(own, [other], half, 6.0, 12.0, class_log_prior=np.log(prior)) == (
        pytest.approx(want)
    )
    # alone (nobody heard) the own calibrated vector is left as it is
    assert fuse(own, [], half, 6.0, 12.0, class_log_prior=np.log(prior)) == pytest.approx(own.probs)
    with pytest.raises(ValueError, match="fused_exponent"):
        FusionConfig(fused_exponent=0.0)
