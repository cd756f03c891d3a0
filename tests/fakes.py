"""Fakes that several test modules construct (not a test module)."""

from __future__ import annotations

import numpy as np


class FakeClassifier:
    """Deterministic stand-in for the CNN: 17 landmarks + none, picks a class from the image
    mean."""

    n_classes = 18

    def predict(self, image):
        p = np.full(self.n_classes, 0.02)
        p[int(image.mean()) % self.n_classes] = 1.0
        return p / p.sum()
