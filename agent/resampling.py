"""Resamplers (Stone Soup style): `resample(particles, log_weights, rng) -> (particles, log_weights)`."""
from __future__ import annotations

import numpy as np


def normalise_log_weights(log_weights: np.ndarray) -> np.ndarray:
    """log w - logsumexp(log w); all -inf / NaN -> uniform (never NaN, never all zero)."""
    log_w = np.asarray(log_weights, dtype=np.float64)
    finite = np.isfinite(log_w)
    if not finite.any():
        return np.full(log_w.shape, -np.log(log_w.size))
    log_w = np.where(finite, log_w, -np.inf)
    top = log_w[finite].max()
    return log_w - (top + np.log(np.exp(log_w - top).sum()))


def effective_sample_size(log_weights: np.ndarray) -> float:
    """N_eff = 1 / sum w^2 for normalised weights."""
    weights = np.exp(normalise_log_weights(log_weights))
    return float(1.0 / np.sum(weights * weights))


class SystematicResampler:
    """One uniform offset, N evenly spaced positions on the cumulative weights."""

    def resample(self, particles: np.ndarray, log_weights: np.ndarray,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        n = len(particles)
        weights = np.exp(normalise_log_weights(log_weights))
        cumulative = np.cumsum(weights)
        cumulative[-1] = 1.0                                   # guard against round-off below 1
        positions = (rng.uniform(0.0, 1.0) + np.arange(n)) / n
        chosen = np.minimum(np.searchsorted(cumulative, positions, side="right"), n - 1)
        return particles[chosen].copy(), np.full(n, -np.log(n))


class ESSResampler:
    """Resample with the wrapped resampler only when N_eff < threshold_fraction * N."""

    def __init__(self, resampler: SystematicResampler, threshold_fraction: float = 0.5) -> None:
        if not 0.0 <= threshold_fraction <= 1.0:
            raise ValueError(f"threshold_fraction must be in [0, 1], got {threshold_fraction}")
        self.resampler = resampler
        self.threshold_fraction = float(threshold_fraction)

    def needs_resampling(self, log_weights: np.ndarray) -> bool:
        return effective_sample_size(log_weights) < self.threshold_fraction * len(log_weights)

    def resample(self, particles: np.ndarray, log_weights: np.ndarray,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        if not self.needs_resampling(log_weights):
            return particles, normalise_log_weights(log_weights)
        return self.resampler.resample(particles, log_weights, rng)
