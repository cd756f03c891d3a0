"""Weighted Naive Bayes Classifier (WNBC), eqs (12)-(16) of section 3.2.

Robot i starts from its own classifier output p(z_i|O^i) (uniform prior p(O^i)) and folds in every
other robot h's vector with eq (12):

    posterior = P(R) * normalise(prior * p(z_h|O)) + (1 - P(R)) * prior,

where normalise() is the alpha of eq (11) and P(R) is the relevance of eq (16).

Readings of the paper (its typesetting of eq (14) is garbled, "1 / r_i^(r/H)"):
  eq (14)  p(R | r) = r ** (-rho / H): r = hops (communication distance, >= 1), rho = communication
           range [m], H = mean building size [m]. One hop -> 1; farther robots count less, faster
           when the radio range is large compared with a building (each hop covers more ground).
  eq (15)  p(R | dphi) = ((1 + cos dphi) / 2) ** yaw_concentration: 1 when both look the same way,
           0 when they look in opposite directions (the paper only says "close to pi -> unlikely").
  eq (16)  P(R) = p(R | dphi) * p(R | r) (independence).

Eq (12) is not commutative when P(R) < 1, so others are folded in the canonical order (hops, owner):
the result does not depend on the arrival order of gossip messages.

Vectors have m entries, or m+1 with the "none" class last; "none" is treated as one more class.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from agent.config import FusionConfig
from agent.gossip import GossipEntry
from agent.validation import InvalidInput, check_probability_vector, check_yaw


def relevance_from_hops(hops, comm_range_m: float, mean_building_size_m: float) -> np.ndarray:
    """eq (14): p(R | r) = r ** (-rho / H) for r >= 1 hops."""
    r = np.asarray(hops, dtype=np.float64)
    if np.any(r < 1):
        raise ValueError(f"eq (14) needs hops >= 1, got {r.min()}")
    if not (comm_range_m > 0 and mean_building_size_m > 0):
        raise ValueError(f"eq (14) needs comm_range_m > 0 and mean_building_size_m > 0, "
                         f"got {comm_range_m}, {mean_building_size_m}")
    return r ** (-comm_range_m / mean_building_size_m)                      # eq (14)


def relevance_from_yaw(delta_yaw_rad, yaw_concentration: float) -> np.ndarray:
    """eq (15): p(R | phi_i - phi_h) = ((1 + cos dphi) / 2) ** yaw_concentration."""
    if yaw_concentration < 0:
        raise ValueError(f"yaw_concentration must be >= 0, got {yaw_concentration}")
    return ((1.0 + np.cos(np.asarray(delta_yaw_rad, dtype=np.float64))) / 2.0) ** yaw_concentration  # eq (15)


def relevance(hops, delta_yaw_rad, comm_range_m: float, mean_building_size_m: float,
              yaw_concentration: float) -> np.ndarray:
    """eq (16): P(R) = p(R | dphi) * p(R | r)."""
    return (relevance_from_yaw(delta_yaw_rad, yaw_concentration)
            * relevance_from_hops(hops, comm_range_m, mean_building_size_m))  # eq (16)


def wnbc_update(prior: np.ndarray, likelihood: np.ndarray, relevance_prob: float,
                probability_floor: float) -> np.ndarray:
    """eq (12) with alpha of eq (11); never NaN (a zero normaliser keeps the prior)."""
    product = prior * likelihood
    alpha_inverse = product.sum()                                            # eq (11): p(z_h)
    if not np.isfinite(alpha_inverse) or alpha_inverse <= 0.0:
        return prior.copy()
    posterior = relevance_prob * (product / alpha_inverse) + (1.0 - relevance_prob) * prior  # eq (12), (13)
    return _floor_and_normalise(posterior, probability_floor)


def _floor_and_normalise(probs: np.ndarray, probability_floor: float) -> np.ndarray:
    floored = np.maximum(probs, probability_floor)
    return floored / floored.sum()


def fuse(own: GossipEntry, others: Iterable[GossipEntry], fusion_config: FusionConfig,
         comm_range_m: float, mean_building_size_m: float, *, oracle_label: int | None = None,
         n_landmarks: int | None = None) -> np.ndarray:
    """Fused vector p(O^i | Z_Phi) of robot `own.owner` (eqs 12-16), according to fusion_config.mode.

    "single": own vector only; "nbc": P(R) = 1 for all; "wnbc": P(R) from eq (16); "oracle":
    one-hot on `oracle_label` (in-process baseline only; needs `n_landmarks`; -1 = "none" -> last
    index if the vector has the "none" class, else the uniform vector: a perfect classifier without
    a "none" class cannot say more). Raises InvalidInput (ValueError) on a bad vector or yaw.
    """
    mode = fusion_config.mode
    if mode not in FusionConfig.MODES:
        raise ValueError(f"unknown fusion mode {mode!r}; expected one of {FusionConfig.MODES}")
    own_probs = check_probability_vector(own.probs, name=f"own vector of robot {own.owner}")
    own_yaw = check_yaw(own.yaw_rad, name=f"yaw of robot {own.owner}")
    floor = fusion_config.probability_floor
    if mode == "oracle":
        return _oracle_vector(oracle_label, own_probs.size, n_landmarks)
    fused = _floor_and_normalise(own_probs, floor)
    if mode == "single":
        return fused
    ordered = sorted(others, key=lambda e: (e.hops, e.owner))                 # canonical order
    owners = [e.owner for e in ordered]
    if own.owner in owners or len(set(owners)) != len(owners):
        raise InvalidInput("duplicate_owner", f"robot {own.owner}: duplicate owners in fused entries {owners}")
    for entry in ordered:
        likelihood = check_probability_vector(entry.probs, name=f"vector of robot {entry.owner}",
                                              expected_length=own_probs.size)
        yaw = check_yaw(entry.yaw_rad, name=f"yaw of robot {entry.owner}")
        if mode == "nbc":
            relevance_prob = 1.0
        else:
            relevance_prob = float(relevance(max(int(entry.hops), 1), own_yaw - yaw, comm_range_m,
                                             mean_building_size_m, fusion_config.yaw_concentration))
        fused = wnbc_update(fused, likelihood, relevance_prob, floor)
    return fused


def _oracle_vector(oracle_label: int | None, n_classes: int, n_landmarks: int | None) -> np.ndarray:
    if oracle_label is None or n_landmarks is None:
        raise ValueError("fusion mode 'oracle' needs the true label (oracle_label) and n_landmarks")
    if n_classes not in (n_landmarks, n_landmarks + 1):
        raise InvalidInput("bad_length", f"vector length {n_classes} does not fit {n_landmarks} landmarks")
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
