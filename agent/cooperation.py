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

In the particle filter this is one measurement term (``CommunicationRangeTerm``, name "range"),
whose measurement for a step is ``range_measurement(...)``: the usable neighbours and the exponent
for the robot's status.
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
        """sqrt of the largest eigenvalue of the covariance [m], computed once (frozen summary)."""
        std = self.__dict__.get("_largest_std_m")
        if std is None:
            std = math.sqrt(max(float(np.linalg.eigvalsh(self.covariance_m2)[-1]), 0.0))
            object.__setattr__(self, "_largest_std_m", std)
        return std


def check_belief(
    belief, bounds: tuple[float, float, float, float] | None = None, *, name: str = "belief summary"
) -> BeliefSummary:
    """A clean BeliefSummary (the rules of world.checks.belief, inside `bounds` (xmin, ymin, xmax,
    ymax) when given) or InvalidInput("bad_belief"). A BeliefSummary holds read-only float64
    copies of its numbers (its __post_init__): they are checked as they are and the summary itself
    is returned (every receiver checks every new gossip entry: agent.gossip)."""
    try:
        if type(belief) is BeliefSummary:
            position, covariance = belief.position_m, belief.covariance_m2
            if position.shape == (2,) and covariance.shape == (2, 2):
                numbers = position.tolist() + covariance.ravel().tolist() + [belief.confidence]
                checks.belief_numbers(name, numbers, bounds)
                return belief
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
    """Phi(z) = (1 + erf(z / sqrt 2)) / 2, elementwise (any shape)."""
    z = np.asarray(z, dtype=np.float64)
    phi = _erf(z.reshape(-1) / math.sqrt(2.0))
    phi += 1.0
    phi *= 0.5
    return phi.reshape(z.shape)


def _erf(x: np.ndarray) -> np.ndarray:
    """Vectorised erf of a 1-d float64 array (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7):
    numpy has no erf. sign(x) (1 - t (a1 + t (a2 + ... + t a5)) exp(-x^2)), t = 1 / (1 + p |x|),
    evaluated in place: the range term's cost is mostly these passes (the same operations in the
    same order as the one-expression form, so the same bits)."""
    a = np.abs(x)
    t = 0.3275911 * a
    t += 1.0
    np.divide(1.0, t, out=t)
    poly = t * 1.061405429
    for coefficient in (-1.453152027, 1.421413741, -0.284496736, 0.254829592):
        poly += coefficient
        poly *= t
    np.multiply(a, a, out=a)
    np.negative(a, out=a)
    np.exp(a, out=a)
    poly *= a
    np.subtract(1.0, poly, out=poly)
    poly *= np.sign(x)
    return poly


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
    config.tracking_likelihood_exponent, see CooperationConfig). The neighbours' terms are
    computed RANGE_ROWS at a time as (rows, N) arrays, the same operations on the same numbers as
    one neighbour at a time, and added up in neighbour order."""
    log_like = np.zeros(len(particles))
    used = [n for n in neighbours if n.hops <= config.max_hops or config.out_of_range]
    for start in range(0, len(used), RANGE_ROWS):
        for row in _range_log_terms(
            particles, used[start : start + RANGE_ROWS], comm_range_m, config
        ):
            log_like += row
    return (config.likelihood_exponent if exponent is None else exponent) * log_like


# neighbours per (rows, N) block of range_log_likelihood: bounds its memory, and a block of
# 16 x 2000 particles keeps its ~20 temporaries in cache (49 summaries x 2000 particles: 5.5 ms
# per call at 16 rows, 6.8 ms at 32, 5.7 ms at 8; 5 rounds each, one process, same bits)
RANGE_ROWS = 16


@dataclass(frozen=True)
class RangeMeasurement:
    """What one step's gossip says about where the robot is: the usable neighbour summaries and
    the tempering exponent of the range likelihood for this step."""

    neighbours: tuple[RangeNeighbour, ...]
    exponent: float


def range_measurement(
    neighbours: list[RangeNeighbour], tracking: bool, config: CooperationConfig
) -> RangeMeasurement | None:
    """This step's range measurement: the neighbours, tempered by tracking_likelihood_exponent
    while the robot is tracking, else by likelihood_exponent (module docstring); None when there is
    nothing to weigh (no neighbour, or exponent 0)."""
    exponent = config.tracking_likelihood_exponent if tracking else config.likelihood_exponent
    if not neighbours or not exponent > 0:
        return None
    return RangeMeasurement(tuple(neighbours), float(exponent))


class CommunicationRangeTerm:
    """The communication graph as a measurement term of the filter (name "range"): log p("these
    neighbours reached me" | particle), range_log_likelihood of a RangeMeasurement."""

    name = "range"

    def __init__(self, comm_range_m: float, config: CooperationConfig) -> None:
        self.comm_range_m = float(comm_range_m)
        self.config = config

    def log_likelihood(self, particles: np.ndarray, z: RangeMeasurement) -> np.ndarray:
        """(N,) finite log-likelihood of the neighbours of `z`, tempered by its exponent."""
        return range_log_likelihood(
            particles, list(z.neighbours), self.comm_range_m, self.config, z.exponent
        )


def _range_log_terms(
    particles: np.ndarray, neighbours: list[RangeNeighbour], comm_range_m: float, config
) -> np.ndarray:
    """(K, N) log((1 - a_j) + a_j p_j(x)) of range_log_likelihood, one row per neighbour j."""
    xy = np.asarray(particles, dtype=np.float64)[:, :2]
    hops = np.array([n.hops for n in neighbours])
    means = np.array([n.belief.position_m for n in neighbours])
    spreads = np.array(
        [math.sqrt(n.belief.largest_std_m() ** 2 + config.range_softness_m**2) for n in neighbours]
    )[:, None]
    distance = np.hypot(xy[None, :, 0] - means[:, None, 0], xy[None, :, 1] - means[:, None, 1])
    near = hops <= config.max_hops
    p_in = np.ones(distance.shape)
    if near.any():
        ranges = (hops[near] * comm_range_m)[:, None]
        p_in[near] = _normal_cdf((ranges - distance[near]) / spreads[near])
    # beyond max_hops: too many hops to bound the distance from above (p_in = 1)
    far = (hops >= 2) & config.out_of_range
    if far.any():
        # the message did not come directly: j is farther than rho (the missing link is a
        # measurement too; a cut link breaks this, which the robust mixture below bounds like
        # any outlier)
        not_in = _normal_cdf((comm_range_m - distance[far]) / spreads[far])
        np.subtract(1.0, not_in, out=not_in)
        p_in[far] = p_in[far] * not_in
    keep = 1.0 - config.outlier_probability
    weights = (keep * np.array([n.belief.confidence for n in neighbours]))[:, None]  # a in [0, 1)
    # robust mixture (1 - a) + a p, >= log(outlier), in place
    p_in *= weights
    p_in += 1.0 - weights
    return np.log(p_in, out=p_in)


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
