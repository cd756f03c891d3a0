"""The robot's input checks: the rules of world.checks, raised as `InvalidInput` with a drop tag.

Each check returns a clean float64 value or raises `InvalidInput` (a ValueError) whose message names
the input and the problem and whose `reason` is a short tag callers use to count drops. What a check
adds to world.checks is said in its docstring (renormalising, wrapping, the expected length).
"""

from __future__ import annotations

import numpy as np

from world import checks
from world.checks import CheckError
from world.geometry import wrap_angle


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
    """A probability vector (world.checks.probabilities), returned as a renormalised float64 copy.

    With `n_landmarks` the length must be m or m+1 ("none" class last); with `expected_length`
    it must be exactly that ('bad_length'); every other failure is 'bad_probs'.
    """
    try:
        vector = checks.probabilities(name, probs)
    except CheckError as error:
        raise InvalidInput("bad_probs", error.message) from None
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
    return vector / float(vector.sum())


def check_yaw(yaw_rad, *, name: str = "yaw_rad") -> float:
    """A finite yaw angle [rad], returned as float wrapped to (-pi, pi] ('bad_yaw')."""
    return float(wrap_angle(check_finite_scalar(yaw_rad, name=name, reason="bad_yaw")))


def check_finite_scalar(value, *, name: str, reason: str = "bad_value") -> float:
    """A finite real number (bools and non-numbers are rejected), tagged `reason`."""
    try:
        return checks.real(name, value)
    except CheckError as error:
        raise InvalidInput(reason, error.message) from None


def check_index(value, *, name: str, reason: str) -> int:
    """An integer >= 0 (a robot id, a step, a hop count), tagged `reason`."""
    try:
        return checks.number(name, value, low=0, integer=True)
    except CheckError as error:
        raise InvalidInput(reason, error.message) from None


def check_robot_id(value, *, name: str = "robot id") -> int:
    """A non-negative integer id ('bad_id')."""
    return check_index(value, name=name, reason="bad_id")
