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

    def resample(self, particles: np.ndarray, log_weights: np.ndarray, rng: np.random.Generator,
                 n_out: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """n_out (default: as many as given) equally weighted particles."""
        n = len(particles) if n_out is None else int(n_out)
        if n < 1:
            raise ValueError(f"n_out must be >= 1, got {n_out}")
        weights = np.exp(normalise_log_weights(log_weights))
        cumulative = np.cumsum(weights)
        cumulative[-1] = 1.0                                   # guard against round-off below 1
        positions = (rng.uniform(0.0, 1.0) + np.arange(n)) / n
        chosen = np.minimum(np.searchsorted(cumulative, positions, side="right"), len(particles) - 1)
        return particles[chosen].copy(), np.full(n, -np.log(n))


def kld_sample_size(particles: np.ndarray, bin_size: tuple[float, float, float], epsilon: float,
                    z_quantile: float, n_min: int) -> int:
    """KLD-sampling (Fox 2003): the smallest prefix n of `particles` (a random-order sample of the
    posterior) with n >= (k - 1) / (2 epsilon) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3,
    k = number of (x, y, yaw) bins occupied by the first n particles; at least n_min, at most all."""
    keys = np.floor(particles / np.asarray(bin_size, dtype=np.float64)).astype(np.int64)
    _, first = np.unique(_bin_codes(keys), return_index=True)      # first particle of each occupied bin
    is_new = np.zeros(len(particles), dtype=bool)
    is_new[first] = True
    k = np.cumsum(is_new)                                       # occupied bins among the first n
    km1 = np.maximum(k - 1, 1).astype(np.float64)
    a = 2.0 / (9.0 * km1)
    bound = np.where(k > 1, km1 / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z_quantile) ** 3, 1.0)
    enough = (np.arange(1, len(particles) + 1) >= bound) & (np.arange(1, len(particles) + 1) >= n_min)
    return int(np.argmax(enough)) + 1 if enough.any() else len(particles)


def _bin_codes(keys: np.ndarray) -> np.ndarray:
    """One int64 per row of (N, D) integer bin keys, equal iff the rows are equal (a 1-D unique is
    ~20x faster than np.unique(axis=0)); rows as a void view when the mixed radix would overflow."""
    low = keys.min(axis=0) if len(keys) else np.zeros(keys.shape[1], dtype=np.int64)
    span = (keys.max(axis=0) - low + 1) if len(keys) else np.ones(keys.shape[1], dtype=np.int64)
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:
        rows = np.ascontiguousarray(keys)
        return rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    code = np.zeros(len(keys), dtype=np.int64)
    for d in range(keys.shape[1]):
        code = code * span[d] + (keys[:, d] - low[d])
    return code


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
