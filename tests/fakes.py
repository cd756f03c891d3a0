"""Fakes that several test modules construct (not a test module)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np


class FakeClassifier:
    """Deterministic stand-in for the CNN: 17 landmarks + none, picks a class from the image
    mean."""

    n_classes = 18
    view_calibration = None  # no view calibration: the vector is taken as it is
    fusion_calibration: ClassVar[dict] = {"neighbour_exponent": 0.1, "fused_exponent": 1.0}

    def predict(self, image):
        p = np.full(self.n_classes, 0.02)
        p[int(image.mean()) % self.n_classes] = 1.0
        return p / p.sum()
