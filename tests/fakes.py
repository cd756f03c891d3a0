"""Fakes that several test modules construct (not a test module)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np


class FakeClassifier:
    """Deterministic stand-in for the CNN: `n_classes` classes (the default city's 17 landmarks +
    none), picks a class from the image mean; `floor` on the other classes before normalising."""

    view_calibration = None  # no view calibration: the vector is taken as it is
    fusion_calibration: ClassVar[dict] = {"neighbour_exponent": 0.1, "fused_exponent": 1.0}

    def __init__(self, n_classes: int = 18, floor: float = 0.02) -> None:
        self.n_classes = n_classes
        self.floor = floor

    def predict(self, image):
        p = np.full(self.n_classes, self.floor)
        p[int(image.mean()) % self.n_classes] = 1.0
        return p / p.sum()
