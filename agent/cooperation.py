"""Fusion mode "coop": the communication graph as a measurement (beyond the paper, keeping its
premise).

The paper's robots measure nothing about each other. But a message S_i^j of eq (3) that reaches
robot i after r hops says that j is at most r * rho away (rho = communication range). In mode "coop"
every gossip entry also carries a compact, bounded summary of its owner's belief (``BeliefSummary``:
position, 2 x 2 covariance, confidence in [0, 1]) and robot i weights its particles x by

    p(j within r * rho | x) ~= Phi((r * rho - |x - mu_j|) / s),  s^2 = lambda_max(Sigma_j) +
    softness^2

(the chance that the neighbour, distributed about mu_j, is inside the disk; Phi = standard normal
CDF), robustly:

  - only confident summaries are used (confidence >= min_confidence, largest std <=
  max_belief_std_m);
    a robot that is lost or still global sends confidence 0 (agent/recovery.py);
  - a robust mixture, not a hard gate: p = (1 - a) + a * p(in range | x), a = (1 - outlier) * c_j,
    so a summary lowers a particle by at most a factor 1 - a; a neighbour whose belief is far from
    all of my particles multiplies every particle by about the same 1 - a: no pull at all;
  - tempered by likelihood_exponent: the same neighbour's summary, step after step, is far from
    independent evidence (and partly made of what I told it before); a robot that is tracking uses
    the much weaker tracking_likelihood_exponent, which still wears down far-away modes of its
    cloud but does not pull its main mode towards the neighbours' (slightly biased) estimates.

A lost robot therefore cannot drag a neighbour that is tracking; it is re-localized by its own
recovery (agent/recovery.py), which samples around the confident neighbours' summaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.config import CooperationConfig
from agent.validation import InvalidInput
from world import checks
from world.checks import CheckError


@dataclass(frozen=True, eq=False)
class BeliefSummary:
    """What robot j tells about its own position: mean [m], 2 x 2 covariance [m^2], confidence in
    [0, 1]."""

    position_m: np.ndarray
    covariance_m2: np.ndarray
    confidence: float

    def __post_init__(self) -> None:
        position = np.array(self.position_m, dtype=np.float64).reshape(-1)
        covariance = np.array(self.covariance_m2, dtype=np.float64)
        position.setflags(write=False)
        covariance.setflags(write=False)
        object.__setattr__(self, "position_m", position)
        object.__setattr__(self, "covariance_m2", covariance)
        object.__setattr__(self, "confidence", float(self.confidence))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BeliefSummary):
            return NotImplemented
        return (
            np.array_equal(self.position_m, other.position_m)
            and np.array_equal(self.covariance_m2, other.covariance_m2)
            and self.confidence == other.confidence
        )

    __hash__ = None  # type: ignore[assignment]

    def largest_std_m(self) -> float:
        return math.sqrt(max(float(np.linalg.eigvalsh(self.covariance_m2)[-1]), 0.0))


def check_belief(
    belief, bounds: tuple[float, float, float, float] | None = None, *, name: str = "belief summary"
) -> BeliefSummary:
    """A clean BeliefSummary (the rules of world.checks.belief, inside `bounds` (xmin, ymin, xmax,
    ymax) when given) or InvalidInput("bad_belief")."""
    try:
        position = np.asarray(belief.position_m, dtype=np.float64)
        covariance = np.asarray(belief.covariance_m2, dtype=np.float64)
        confidence = checks.real(f"{name} confidence", belief.confidence)
        if position.shape != (2,) or covariance.shape != (2, 2):
            raise CheckError(
                "bad_belief",
                f"{name}: shapes {position.shape}, {covariance.shape}, expected (2,), (2, 2)",
            )
        values = checks.belief(
            name, np.concatenate([position, covariance.reshape(4), [confidence]]), bounds
        )
    except CheckError as error:
        raise InvalidInput("bad_belief", error.message) from None
    except (AttributeError, TypeError, ValueError) as error:
        raise InvalidInput("bad_belief", f"{name}: not a belief summary ({error})") from None
    return BeliefSummary(values[:2], values[2:6].reshape(2, 2), float(values[6]))


@dataclass(frozen=True)
class RangeNeighbour:
    """One usable neighbour summary for the range likelihood."""

    owner: int
    hops: int
    belief: BeliefSummary


def usable_neighbours(
    entries, config: CooperationConfig, *, any_hops: bool = False
) -> list[RangeNeighbour]:
    """Entries (GossipEntry, own excluded) whose summaries are confident enough, in (hops, owner)
    order; within config.max_hops hops, or at any hop count with ``any_hops`` (for the
    out-of-range term)."""
    out = []
    for entry in sorted(entries, key=lambda e: (e.hops, e.owner)):
        belief = getattr(entry, "belief", None)
        if belief is None or entry.hops < 1 or (entry.hops > config.max_hops and not any_hops):
            continue
        if (
            belief.confidence < config.min_confidence
            or belief.largest_std_m() > config.max_belief_std_m
        ):
            continue
        out.append(RangeNeighbour(int(entry.owner), int(entry.hops), belief))
    return out


def _normal_cdf(z: np.ndarray) -> np.ndarray:
    from math import erf  # noqa: F401  (vectorised below through np.vectorize would be slow)

    return 0.5 * (1.0 + _erf(z / math.sqrt(2.0)))


def _erf(x: np.ndarray) -> np.ndarray:
    """Vectorised erf (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7): numpy has no erf."""
    sign = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    return sign * (1.0 - poly * np.exp(-a * a))


def in_range_probability(
    points_xy: np.ndarray, belief: BeliefSummary, range_m: float, softness_m: float
) -> np.ndarray:
    """(N,) p(the neighbour is within range_m of each point): Phi((range - |x - mu|) / s)."""
    delta = np.asarray(points_xy, dtype=np.float64)[:, :2] - belief.position_m
    distance = np.hypot(delta[:, 0], delta[:, 1])
    spread = math.sqrt(belief.largest_std_m() ** 2 + softness_m**2)
    return _normal_cdf((range_m - distance) / spread)


def range_log_likelihood(
    particles: np.ndarray,
    neighbours: list[RangeNeighbour],
    comm_range_m: float,
    config: CooperationConfig,
    exponent: float | None = None,
) -> np.ndarray:
    """(N,) finite log-likelihood of "these neighbours reached me" (module docstring), 0 with none.

    ``exponent``: tempering (default config.likelihood_exponent; tracking robots use
    config.tracking_likelihood_exponent, see CooperationConfig)."""
    log_like = np.zeros(len(particles))
    keep = 1.0 - config.outlier_probability
    for neighbour in neighbours:
        weight = keep * neighbour.belief.confidence  # a in [0, 1 - outlier]
        if neighbour.hops <= config.max_hops:
            p_in = in_range_probability(
                particles, neighbour.belief, neighbour.hops * comm_range_m, config.range_softness_m
            )
        elif config.out_of_range:
            p_in = np.ones(len(particles))  # too many hops to bound the distance from above
        else:
            continue
        if neighbour.hops >= 2 and config.out_of_range:
            # the message did not come directly: j is farther than rho (the missing link is a
            # measurement too; a cut link breaks this, which the robust mixture below bounds like
            # any outlier)
            p_in = p_in * (
                1.0
                - in_range_probability(
                    particles, neighbour.belief, comm_range_m, config.range_softness_m
                )
            )
        log_like += np.log((1.0 - weight) + weight * p_in)  # robust mixture, >= log(outlier)
    return (config.likelihood_exponent if exponent is None else exponent) * log_like


def support_probability(
    position_m: np.ndarray,
    covariance_m2: np.ndarray,
    neighbour: RangeNeighbour,
    comm_range_m: float,
    config: CooperationConfig,
) -> float:
    """p(my estimate is within the neighbour's range), both uncertainties included."""
    combined = BeliefSummary(
        neighbour.belief.position_m,
        np.asarray(neighbour.belief.covariance_m2) + np.asarray(covariance_m2)[:2, :2],
        neighbour.belief.confidence,
    )
    return float(
        in_range_probability(
            np.asarray(position_m, dtype=np.float64)[None, :2],
            combined,
            neighbour.hops * comm_range_m,
            config.range_softness_m,
        )[0]
    )
