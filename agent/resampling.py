"""Resamplers (Stone Soup style): `resample(particles, log_weights, rng) -> (particles,
log_weights)`.

`SystematicResampler` draws; `KLDResampler` wraps it and sizes the result (KLD-sampling, Fox 2003);
`ESSResampler` wraps either and resamples only when the effective sample size is low. `Roughening`
jitters resampled particles (against sample impoverishment).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agent.config import ResamplingConfig, RougheningConfig
from world.geometry import wrap_angle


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

    def resample(
        self,
        particles: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
        n_out: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """n_out (default: as many as given) equally weighted particles."""
        chosen = self.indices(log_weights, rng, len(particles) if n_out is None else n_out)
        return particles[chosen], np.full(len(chosen), -np.log(len(chosen)))

    def indices(self, log_weights: np.ndarray, rng: np.random.Generator, n_out: int) -> np.ndarray:
        """Which of the weighted particles the n_out draws pick (indices, in position order)."""
        n = int(n_out)
        if n < 1:
            raise ValueError(f"n_out must be >= 1, got {n_out}")
        weights = np.exp(normalise_log_weights(log_weights))
        cumulative = np.cumsum(weights)
        cumulative[-1] = 1.0  # guard against round-off below 1
        positions = (rng.uniform(0.0, 1.0) + np.arange(n)) / n
        return np.minimum(np.searchsorted(cumulative, positions, side="right"), len(weights) - 1)


def kld_sample_size(
    particles: np.ndarray,
    bin_size: tuple[float, float, float],
    epsilon: float,
    z_quantile: float,
    n_min: int,
) -> int:
    """KLD-sampling (Fox 2003): the smallest prefix n of `particles` (a random-order sample of the
    posterior) with n >= (k - 1) / (2 epsilon) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3,
    k = number of (x, y, yaw) bins occupied by the first n particles; at least n_min, at most
    all."""
    bounds = kld_bounds(len(particles), epsilon, z_quantile)
    n = _kld_prefix(particles, bin_size, bounds, n_min)
    return len(particles) if n is None else n


def kld_bounds(max_bins: int, epsilon: float, z_quantile: float) -> np.ndarray:
    """(max_bins + 1,) the sample size KLD-sampling asks for with k occupied bins, k = 0..max_bins
    (1 for k <= 1; kld_sample_size's bound)."""
    k = np.arange(int(max_bins) + 1)
    km1 = np.maximum(k - 1, 1).astype(np.float64)
    a = 2.0 / (9.0 * km1)
    return np.where(k > 1, km1 / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z_quantile) ** 3, 1.0)


def _kld_prefix(
    particles: np.ndarray,
    bin_size: tuple[float, float, float] | np.ndarray,
    bounds: np.ndarray,
    n_min: int,
) -> int | None:
    """kld_sample_size's n if some prefix of `particles` is enough, else None (`bounds`:
    kld_bounds over at least len(particles) bins). The bins of the first n particles do not
    depend on the rest, so a prefix of a longer sample gives the longer sample's answer whenever
    it gives one."""
    keys = np.floor(particles / np.asarray(bin_size, dtype=np.float64)).astype(np.int64)
    _, first = np.unique(_bin_codes(keys), return_index=True)  # first particle of each occupied bin
    is_new = np.zeros(len(particles), dtype=bool)
    is_new[first] = True
    k = np.cumsum(is_new)  # occupied bins among the first n
    count = np.arange(1, len(particles) + 1)
    enough = (count >= bounds[k]) & (count >= n_min)
    return int(np.argmax(enough)) + 1 if enough.any() else None


def _bin_codes(keys: np.ndarray) -> np.ndarray:
    """One int64 per row of (N, D) integer bin keys, equal iff the rows are equal (a 1-D unique is
    ~20x faster than np.unique(axis=0)); rows as a void view when the mixed radix would overflow."""
    low = keys.min(axis=0) if len(keys) else np.zeros(keys.shape[1], dtype=np.int64)
    span = (keys.max(axis=0) - low + 1) if len(keys) else np.ones(keys.shape[1], dtype=np.int64)
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:
        rows = np.ascontiguousarray(keys)
        return rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    code = np.zeros(len(keys), dtype=np.int64)
    for d in range(keys.shape[1]):
        code = code * span[d] + (keys[:, d] - low[d])
    return code


class Resampler(Protocol):
    def resample(
        self, particles: np.ndarray, log_weights: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]: ...


class KLDResampler:
    """KLD-sampling (Fox 2003) around a systematic resampler: draw max_particles, shuffle, and keep
    the shortest prefix whose occupied (x, y, yaw) bins it covers well enough (kld_sample_size), at
    least min_particles.

    `backend`: "aot" (the compiled sizing of agent/resampling_kernels.py, built ahead of time with
    the ray cast: agent/facade_aot.py), "numba" (the same source, JIT) or "numpy"; the same sizes.
    """

    def __init__(
        self,
        resampler: SystematicResampler,
        min_particles: int,
        max_particles: int,
        config: ResamplingConfig,
        backend: str = "numpy",
    ) -> None:
        self.resampler = resampler
        self.min_particles = int(min_particles)
        self.max_particles = int(max_particles)
        self.bin_size = np.array([config.kld_bin_m, config.kld_bin_m, config.kld_bin_yaw_rad])
        self.bounds = kld_bounds(self.max_particles, config.kld_epsilon, config.kld_z_quantile)
        self._kernel = _sizing_kernel(backend)

    def resample(
        self, particles: np.ndarray, log_weights: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        chosen = self.resampler.indices(log_weights, rng, self.max_particles)
        order = chosen[rng.permutation(self.max_particles)]  # a random-order posterior sample
        n = self._size(particles, order)
        return particles[order[:n]], np.full(n, -np.log(n))

    def _size(self, particles: np.ndarray, order: np.ndarray) -> int:
        """kld_sample_size of particles[order]."""
        if self._kernel is not None:  # one pass, stops at the answer
            n = self._kernel(
                np.ascontiguousarray(particles, dtype=np.float64),
                np.ascontiguousarray(order, dtype=np.int64),
                self.bin_size,
                self.bounds,
                self.min_particles,
                self.max_particles,
            )
            return self.max_particles if n < 0 else int(n)
        # numpy: a prefix first, twice the cloud's size (a tracking cloud of min_particles is
        # sized from 2 x min_particles draws, not from all max_particles): the same n as over all
        # the draws, and all of them are binned only where it needs them
        size = min(self.max_particles, 2 * max(len(particles), self.min_particles))
        while True:
            n = _kld_prefix(particles[order[:size]], self.bin_size, self.bounds, self.min_particles)
            if n is not None:
                return n
            if size == self.max_particles:
                return self.max_particles
            size = min(self.max_particles, 2 * size)


def _sizing_kernel(backend: str):
    """kld_prefix_size of the backend, None for "numpy"."""
    if backend == "numpy":
        return None
    if backend == "numba":
        from agent import resampling_kernels  # lazy: numba and LLVM, backend "numba" only

        return resampling_kernels.kld_prefix_size
    if backend == "aot":
        from agent import facade_aot

        return facade_aot.load().kld_prefix_size
    raise ValueError(f"unknown KLD-sizing backend {backend!r}; expected aot, numba or numpy")


class ESSResampler:
    """Resample with the wrapped resampler only when N_eff < threshold_fraction * N (or when
    forced)."""

    def __init__(self, resampler: Resampler, threshold_fraction: float = 0.5) -> None:
        self.resampler = resampler
        self.threshold_fraction = float(threshold_fraction)

    def needs_resampling(self, log_weights: np.ndarray) -> bool:
        return effective_sample_size(log_weights) < self.threshold_fraction * len(log_weights)

    def resample(
        self,
        particles: np.ndarray,
        log_weights: np.ndarray,
        rng: np.random.Generator,
        force: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """`force`: resample whatever N_eff is (the filter does so when it injects particles)."""
        if not force and not self.needs_resampling(log_weights):
            return particles, normalise_log_weights(log_weights)
        return self.resampler.resample(particles, log_weights, rng)


class Roughening:
    """Gaussian jitter (position_std_m, position_std_m, yaw_std_rad) added to resampled
    particles."""

    def __init__(self, config: RougheningConfig) -> None:
        self.std = [config.position_std_m, config.position_std_m, config.yaw_std_rad]

    def roughen(self, particles: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """New (N, 3) particles, yaw wrapped to (-pi, pi]."""
        jitter = rng.normal(0.0, 1.0, (len(particles), 3)) * self.std
        roughened = particles + jitter
        roughened[:, 2] = wrap_angle(roughened[:, 2])
        return roughened
