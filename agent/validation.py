"""Input checks for everything that enters the localization core from outside.

Each check returns a clean float64 value or raises `InvalidInput` (a ValueError) whose message names
the input and the problem and whose `reason` is a short tag callers use to count drops.
"""

from __future__ import annotations

import math

import numpy as np

from world.geometry import wrap_angle

# |sum - 1| above this is "far from 1": the one tolerance of the project (agent inputs and the wire,
# protocol/validation.py). Every vector is made in float64 (classifier softmax, fusion) and is
# ~1e-16
# off; a float32 softmax of <= 64 classes is < 64 * 6e-8 ~ 4e-6 off worst case, ~1e-7 typically.
PROBABILITY_SUM_TOLERANCE = 1e-6


class InvalidInput(ValueError):
    """Rejected input; `reason` is a short tag for drop counters ('bad_probs', 'bad_yaw', ...)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def check_probability_vector(
    probs,
    n_landmarks: int | None = None,
    *,
    name: str = "probability vector",
    expected_length: int | None = None,
) -> np.ndarray:
    """Validate a class-probability vector; returns a renormalised float64 copy.

    With `n_landmarks` the length must be m or m+1 ("none" class last); with `expected_length`
    it must be exactly that.
    """
    try:
        vector = np.asarray(probs, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InvalidInput("bad_probs", f"{name}: not a numeric vector ({error})") from None
    if vector.ndim != 1 or vector.size == 0:
        raise InvalidInput(
            "bad_probs", f"{name}: expected a non-empty 1-D vector, got shape {vector.shape}"
        )
    if expected_length is not None and vector.size != expected_length:
        raise InvalidInput(
            "bad_length", f"{name}: length {vector.size}, expected {expected_length}"
        )
    if n_landmarks is not None and vector.size not in (n_landmarks, n_landmarks + 1):
        raise InvalidInput(
            "bad_length",
            f"{name}: length {vector.size}, expected {n_landmarks} landmarks "
            f"or {n_landmarks + 1} (with the 'none' class)",
        )
    if not np.all(np.isfinite(vector)):
        raise InvalidInput("bad_probs", f"{name}: contains NaN or inf")
    if np.any(vector < 0.0):
        raise InvalidInput(
            "bad_probs", f"{name}: contains negative entries (min {vector.min():.3g})"
        )
    total = float(vector.sum())
    if abs(total - 1.0) > PROBABILITY_SUM_TOLERANCE:
        raise InvalidInput("bad_probs", f"{name}: sums to {total:.6g}, expected 1")
    return vector / total


def check_yaw(yaw_rad, *, name: str = "yaw_rad") -> float:
    """A finite yaw angle [rad], returned as float wrapped to (-pi, pi]."""
    value = check_finite_scalar(yaw_rad, name=name, reason="bad_yaw")
    return float(wrap_angle(value))


def check_finite_scalar(value, *, name: str, reason: str = "bad_value") -> float:
    """A finite real number (bools and non-numbers are rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInput(reason, f"{name}: expected a real number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidInput(reason, f"{name}: not finite ({number})")
    return number


def check_robot_id(value, *, name: str = "robot id") -> int:
    """A non-negative integer id."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InvalidInput("bad_id", f"{name}: expected a non-negative integer, got {value!r}")
    return int(value)
