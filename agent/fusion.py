"""Weighted Naive Bayes Classifier (WNBC), eqs (12)-(16) of section 3.2.

Robot i starts from its own classifier output p(z_i|O^i) (uniform prior p(O^i)) and folds in every
other robot h's vector with eq (12):

    posterior = P(R) * normalise(prior * p(z_h|O)) + (1 - P(R)) * prior,

where normalise() is the alpha of eq (11) and P(R) is the relevance of eq (16).

FusionConfig chooses among these readings of the paper (its typesetting of eq (14) is garbled,
"1 / r_i^(r/H)"):
  eq (14)  p(R | r), r = hops (communication distance, >= 1), rho = communication range [m],
           H = mean building size [m]; hop_relevance:
           "power"   r ** (-rho / H): exactly 1 at one hop, so in a one-hop group WNBC == NBC.
           "overlap" max(min, 1 - d / H), d = r * hop_distance_fraction * rho: two parallel cameras
                     d apart, the first aiming at a uniform point of a facade of width H, aim at the
                     same building with probability 1 - d / H; a hop covers about rho / 2 on
                     average. rho = 6 m, H = 10.5 m: one hop 0.71, two hops 0.43. (Measured in the
                     line run: when one robot sees a landmark, a robot 2 / 4 / 6 / 8 m away sees the
                     same one about 90 / 80 / 70 / 60 % of the time.)
           "exp"     max(min, exp(-d / H)), same d.
  eq (15)  p(R | dphi) = ((1 + cos dphi) / 2) ** yaw_concentration: 1 when both look the same way,
           0 when they look in opposite directions (the paper only says "close to pi -> unlikely").
  eq (16)  P(R) = p(R | dphi) * p(R | r) (independence).
  eq (12)  relevance_rule "prior" is eq (12) as printed. "evidence" keeps eq (9)'s mixture over
           R but lets z_h inform it: p(z_h | O^i) = P(R) p(z_h | O) + (1 - P(R)) p(z_h | R-bar) with
           p(z_h | R-bar) = mean_l p(z_h | O = l). In eq (12) alpha = 1 / p(z_h) grows when z_h
           disagrees with the estimate, so a disagreeing vector pulls harder; here it pulls less.
  eq (6)   assumes conditionally independent measurements. Robots a few metres apart see nearly the
           same image, and the CNN makes the same mistake for both (measured: when the centre robot
           is wrong its neighbour is wrong 82 % of the time, against 20 % overall), so the NBC
           product is overconfident. neighbour_exponent w < 1 counts each other robot's vector as w
           of an independent one: p(z_h | O) ** w, normalised (a log-linear pool).

Eq (12) is not commutative when P(R) < 1, so others are folded in the canonical order (hops, owner):
the result does not depend on the arrival order of gossip messages.

Vectors have m entries, or m+1 with the "none" class last; "none" is treated as one more class.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np

from agent.config import FusionConfig
from agent.gossip import GossipEntry
from agent.validation import InvalidInput, check_probability_vector, check_yaw


def relevance_from_hops(
    hops,
    comm_range_m: float,
    mean_building_size_m: float,
    reading: str = "power",
    hop_distance_fraction: float = 0.5,
    min_relevance: float = 0.05,
) -> np.ndarray:
    """eq (14), p(R | r) for r >= 1 hops, in one of FusionConfig.HOP_RELEVANCES (module
    docstring)."""
    r = np.asarray(hops, dtype=np.float64)
    if np.any(r < 1):
        raise ValueError(f"eq (14) needs hops >= 1, got {r.min()}")
    if not (comm_range_m > 0 and mean_building_size_m > 0):
        raise ValueError(
            f"eq (14) needs comm_range_m > 0 and mean_building_size_m > 0, "
            f"got {comm_range_m}, {mean_building_size_m}"
        )
    if not (0 < hop_distance_fraction <= 1 and 0 <= min_relevance <= 1):
        raise ValueError(
            f"eq (14) needs hop_distance_fraction in (0, 1] and min_relevance in [0, 1], "
            f"got {hop_distance_fraction}, {min_relevance}"
        )
    ratio = comm_range_m / mean_building_size_m
    if reading == "power":
        return r ** (-ratio)  # eq (14), power reading
    distance_over_size = r * hop_distance_fraction * ratio  # d / H, d = r * f * rho
    if reading == "exp":
        return np.maximum(np.exp(-distance_over_size), min_relevance)  # eq (14), exp reading
    if reading == "overlap":
        return np.maximum(1.0 - distance_over_size, min_relevance)  # eq (14), overlap reading
    raise ValueError(
        f"unknown hop relevance reading {reading!r}; expected one of {FusionConfig.HOP_RELEVANCES}"
    )


def relevance_from_yaw(delta_yaw_rad, yaw_concentration: float) -> np.ndarray:
    """eq (15): p(R | phi_i - phi_h) = ((1 + cos dphi) / 2) ** yaw_concentration."""
    if yaw_concentration < 0:
        raise ValueError(f"yaw_concentration must be >= 0, got {yaw_concentration}")
    return (
        (1.0 + np.cos(np.asarray(delta_yaw_rad, dtype=np.float64))) / 2.0
    ) ** yaw_concentration  # eq (15)


def relevance(
    hops,
    delta_yaw_rad,
    comm_range_m: float,
    mean_building_size_m: float,
    yaw_concentration: float,
    hop_reading: str = "power",
    hop_distance_fraction: float = 0.5,
    min_relevance: float = 0.05,
) -> np.ndarray:
    """eq (16): P(R) = p(R | dphi) * p(R | r)."""
    # eq (16)
    return relevance_from_yaw(delta_yaw_rad, yaw_concentration) * relevance_from_hops(
        hops, comm_range_m, mean_building_size_m, hop_reading, hop_distance_fraction, min_relevance
    )


def wnbc_update(
    prior: np.ndarray,
    likelihood: np.ndarray,
    relevance_prob: float,
    probability_floor: float,
    rule: str = "prior",
    class_prior: np.ndarray | None = None,
) -> np.ndarray:
    """eq (12) with alpha of eq (11); never NaN (a zero normaliser keeps the prior).

    rule "prior": eq (12) as printed, P(R) is not updated by z_h. rule "evidence": P(R) is the
    prior of the mixture p(z_h | O) = P(R) p(z_h | O, R) + P(R-bar) p(z_h | R-bar), with
    p(z_h | R-bar) = sum_l pi_l p(z_h | O = l) (z_h then says nothing about O^i; pi = the class
    shares `class_prior`, uniform when None), so the posterior is
    normalise(prior * (P(R) * likelihood + (1 - P(R)) * p(z_h | R-bar))): a vector that disagrees
    with the current estimate also lowers the belief that both robots see one object.
    """
    if rule == "evidence":
        # eqs (9), (13)
        unrelated = likelihood.mean() if class_prior is None else float(class_prior @ likelihood)
        mixed = relevance_prob * likelihood + (1.0 - relevance_prob) * unrelated
        product = prior * mixed
        total = product.sum()  # eq (11)
        if not np.isfinite(total) or total <= 0.0:
            return prior.copy()
        return _floor_and_normalise(product / total, probability_floor)
    if rule != "prior":
        raise ValueError(
            f"unknown relevance rule {rule!r}; expected one of {FusionConfig.RELEVANCE_RULES}"
        )
    product = prior * likelihood
    alpha_inverse = product.sum()  # eq (11): p(z_h)
    if not np.isfinite(alpha_inverse) or alpha_inverse <= 0.0:
        return prior.copy()
    # eq (12), (13)
    posterior = relevance_prob * (product / alpha_inverse) + (1.0 - relevance_prob) * prior
    return _floor_and_normalise(posterior, probability_floor)


def temper(likelihood: np.ndarray, exponent: float) -> np.ndarray:
    """normalise(p(z_h | O) ** exponent): a dependent measurement counted as `exponent` of one."""
    if exponent == 1.0:
        return likelihood
    powered = np.power(np.maximum(likelihood, 0.0), exponent)
    return powered / powered.sum()


def _floor_and_normalise(probs: np.ndarray, probability_floor: float) -> np.ndarray:
    floored = np.maximum(probs, probability_floor)
    return floored / floored.sum()


def fuse(
    own: GossipEntry,
    others: Iterable[GossipEntry],
    fusion_config: FusionConfig,
    comm_range_m: float,
    mean_building_size_m: float,
    *,
    oracle_label: int | None = None,
    n_landmarks: int | None = None,
    class_log_prior: np.ndarray | None = None,
) -> np.ndarray:
    """Fused vector p(O^i | Z_Phi) of robot `own.owner` (eqs 12-16), according to
    fusion_config.mode.

    Vectors are posteriors p(O | z) under the class shares pi (`class_log_prior` = log pi, the
    classifier's view calibration; None = uniform, the paper): the own vector is the prior of the
    fusion, and another robot's vector enters as its likelihood p(z_h | O) ~ p(O | z_h) / pi.

    "single": own vector only; "nbc": P(R) = 1 for all (eq 7, untempered: the paper's baseline);
    "wnbc" (and "coop" with coop_vectors "wnbc"): P(R) from eq (16), neighbour_exponent and
    relevance_rule as configured, then the fused vector's calibration fused_exponent (the posterior
    pi * (p / pi) ** fused_exponent); "coop" with coop_vectors "single": own vector only;
    "oracle": one-hot on `oracle_label` (in-process baseline only; needs `n_landmarks`; -1 =
    "none" -> last index if the vector has the "none" class, else the uniform vector: a perfect
    classifier without a "none" class cannot say more); with oracle_views "empty" / "landmark"
    only on that kind of view (true label < 0 / >= 0), the own vector on the others. Raises
    InvalidInput (ValueError) on a bad vector or yaw.
    """
    mode = fusion_config.mode
    own_probs = check_probability_vector(own.probs, name=f"own vector of robot {own.owner}")
    own_yaw = check_yaw(own.yaw_rad, name=f"yaw of robot {own.owner}")
    floor = fusion_config.probability_floor
    if mode == "oracle":
        truth = _oracle_vector(oracle_label, own_probs.size, n_landmarks)  # checks the label
        views = fusion_config.oracle_views
        if views == "all" or (views == "empty") == (oracle_label < 0):
            return truth
        return _floor_and_normalise(own_probs, floor)  # the CNN on the other kind of view
    fused = _floor_and_normalise(own_probs, floor)
    if mode == "single" or (mode == "coop" and fusion_config.coop_vectors == "single"):
        return fused
    ordered = sorted(others, key=lambda e: (e.hops, e.owner))  # canonical order
    owners = [e.owner for e in ordered]
    if own.owner in owners or len(set(owners)) != len(owners):
        raise InvalidInput(
            "duplicate_owner", f"robot {own.owner}: duplicate owners in fused entries {owners}"
        )
    class_prior = None
    if class_log_prior is not None:
        log_prior = np.asarray(class_log_prior, dtype=np.float64)
        if log_prior.shape != own_probs.shape or not np.all(np.isfinite(log_prior)):
            raise ValueError(
                f"class_log_prior must be {own_probs.size} finite numbers, got {log_prior.shape}"
            )
        class_prior = np.exp(log_prior - log_prior.max())
        class_prior /= class_prior.sum()
    exponent = fusion_config.neighbour_exponent
    for entry in ordered:
        likelihood = check_probability_vector(
            entry.probs, name=f"vector of robot {entry.owner}", expected_length=own_probs.size
        )
        yaw = check_yaw(entry.yaw_rad, name=f"yaw of robot {entry.owner}")
        if class_prior is not None:
            likelihood = _floor_and_normalise(likelihood / class_prior, floor)  # p(z_h | O)
        if mode == "nbc":  # eq (7), as published
            fused = wnbc_update(fused, likelihood, 1.0, floor)
            continue
        likelihood = temper(likelihood, exponent)
        relevance_prob = float(
            relevance(
                max(int(entry.hops), 1),
                own_yaw - yaw,
                comm_range_m,
                mean_building_size_m,
                fusion_config.yaw_concentration,
                fusion_config.hop_relevance,
                fusion_config.hop_distance_fraction,
                fusion_config.min_hop_relevance,
            )
        )
        fused = wnbc_update(
            fused, likelihood, relevance_prob, floor, fusion_config.relevance_rule, class_prior
        )
    if mode != "nbc" and fusion_config.fused_exponent != 1.0 and ordered:
        fused = _calibrate_fused(fused, class_prior, fusion_config.fused_exponent, floor)
    return fused


def fused_owners(own_owner: int, others: Iterable[GossipEntry], mode: str) -> tuple[int, ...]:
    """Sorted ids of the robots whose gossip entries a fusion `mode` uses: "oracle" none,
    "single" the own, else the own and every other entry's owner (vectors fused or, in mode
    "coop", vectors and/or belief summaries)."""
    if mode == "oracle":
        return ()
    if mode == "single":
        return (own_owner,)
    return tuple(sorted([own_owner] + [e.owner for e in others]))


def _calibrate_fused(
    fused: np.ndarray, class_prior: np.ndarray | None, exponent: float, floor: float
) -> np.ndarray:
    """The fused vector's calibration: pi * (p / pi) ** exponent, normalised (the evidence the
    neighbours added, counted `exponent` times: correlated views)."""
    log_prior = 0.0 if class_prior is None else np.log(class_prior)
    log_p = np.log(np.maximum(fused, 1e-300))
    z = log_prior + exponent * (log_p - log_prior)
    z = np.exp(z - z.max())
    return _floor_and_normalise(z / z.sum(), floor)


def calibrated_fusion(fusion_config: FusionConfig, record: dict | None) -> FusionConfig:
    """The fusion config a robot runs: with calibration "card", neighbour_exponent and
    fused_exponent of the model card's "fusion_calibration" `record` (checked by the classifier's
    loader); "off", or a mode that fuses no vectors, the config as it is. Raises ValueError when
    the card's numbers are needed and missing."""
    if fusion_config.calibration != "card" or not fusion_config.fuses_vectors:
        return fusion_config
    if fusion_config.mode == "nbc":  # eq (7) as published takes the vectors untempered
        return fusion_config
    if record is None:
        raise ValueError(
            "the model card has no fusion_calibration, which fusion mode "
            f"{fusion_config.mode!r} with agent.fusion.calibration = 'card' needs"
        )
    return dataclasses.replace(
        fusion_config,
        neighbour_exponent=float(record["neighbour_exponent"]),
        fused_exponent=float(record["fused_exponent"]),
    )


def _oracle_vector(oracle_label: int | None, n_classes: int, n_landmarks: int | None) -> np.ndarray:
    if oracle_label is None or n_landmarks is None:
        raise ValueError("fusion mode 'oracle' needs the true label (oracle_label) and n_landmarks")
    if n_classes not in (n_landmarks, n_landmarks + 1):
        raise InvalidInput(
            "bad_length", f"vector length {n_classes} does not fit {n_landmarks} landmarks"
        )
    has_none_class = n_classes == n_landmarks + 1
    if isinstance(oracle_label, bool) or not isinstance(oracle_label, (int, np.integer)):
        raise ValueError(f"oracle_label must be an int, got {oracle_label!r}")
    if not -1 <= oracle_label < n_landmarks:
        raise ValueError(f"oracle_label {oracle_label} outside [-1, {n_landmarks - 1}]")
    vector = np.zeros(n_classes)
    if oracle_label >= 0:
        vector[oracle_label] = 1.0
    elif has_none_class:
        vector[-1] = 1.0
    else:
        vector[:] = 1.0 / n_classes
    return vector
