"""Pose estimate of a particle cloud: `estimate(particles, log_weights) -> (pose (3,), covariance
(3, 3))`.

`MeanEstimator`: eq (21), the weighted mean (circular mean for yaw). `ClusterEstimator` (the
default, a documented deviation from eq 21): the weighted mean of the dominant mode only, so a
multimodal cloud does not give a pose between its modes (inside a building). Either way the
covariance is taken over the whole cloud about that pose (yaw residuals wrapped), so it shows the
other modes.
"""

from __future__ import annotations

import math

import numpy as np

from agent.config import EstimatorConfig
from world.geometry import wrap_angle

_MEAN_SHIFT_STEPS = 3
# a dense mode-seeking grid over the occupied cells' box up to this many cells
DENSE_CLUSTER_CELLS = 1 << 20


def _pose_and_covariance(
    particles: np.ndarray, w: np.ndarray, wm: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pose from the normalised weights wm, covariance of the whole cloud (weights w) about it."""
    x, y, yaw = particles[:, 0], particles[:, 1], particles[:, 2]
    wm = wm / wm.sum()
    # sums of elementwise products, not BLAS `@`: the same bits on any BLAS and thread count
    mean_x, mean_y = float(np.sum(wm * x)), float(np.sum(wm * y))  # eq (21) (over the cluster)
    mean_yaw = float(np.arctan2(np.sum(wm * np.sin(yaw)), np.sum(wm * np.cos(yaw))))
    pose = np.array([mean_x, mean_y, mean_yaw])
    residual = (x - mean_x, y - mean_y, wrap_angle(yaw - mean_yaw))
    covariance = np.empty((3, 3))
    for i in range(3):
        weighted = w * residual[i]
        for j in range(i, 3):
            covariance[i, j] = covariance[j, i] = np.sum(weighted * residual[j])
    return pose, covariance


def _normalised_weights(log_weights: np.ndarray) -> np.ndarray:
    w = np.exp(log_weights)
    return w / w.sum()


class MeanEstimator:
    """eq (21): the weighted mean of the whole cloud."""

    def estimate(
        self, particles: np.ndarray, log_weights: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        w = _normalised_weights(log_weights)
        return _pose_and_covariance(particles, w, w)


class ClusterEstimator:
    """The weighted mean of the dominant mode of the xy cloud (see `dominant_cluster`)."""

    def __init__(self, bounds: tuple[float, float, float, float], config: EstimatorConfig) -> None:
        self.bounds = bounds
        self.cell_m = config.cluster_cell_m
        self.radius_m = config.cluster_radius_m

    def estimate(
        self, particles: np.ndarray, log_weights: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        w = _normalised_weights(log_weights)
        return _pose_and_covariance(particles, w, w * self.dominant_cluster(particles, w))

    def dominant_cluster(self, particles: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(N,) bool: particles within radius_m of the heaviest mode of the xy cloud.

        The mode is seeded at the grid cell (cell_m) whose 3 x 3 neighbourhood holds most weight
        (ties: the first cell in x-major order), then moved by a few mean-shift steps (flat kernel
        of radius radius_m). The window sums are taken on a dense grid over the occupied cells'
        bounding box; when that box is larger than DENSE_CLUSTER_CELLS (a wide cloud on a large
        map) only occupied cells and their neighbours are looked at. Same sums, same answer either
        way, and the cost does not grow with the map's area.
        """
        cell_m, radius_m = self.cell_m, self.radius_m
        xmin, ymin, xmax, ymax = self.bounds
        nx = int(np.ceil((xmax - xmin) / cell_m)) + 1
        ny = int(np.ceil((ymax - ymin) / cell_m)) + 1
        x, y = particles[:, 0], particles[:, 1]
        ix = np.clip(_cell_index(x - xmin, cell_m), 0, nx - 1)
        iy = np.clip(_cell_index(y - ymin, cell_m), 0, ny - 1)
        offsets = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
        # the occupied cells' bounding box, one cell wider (clipped to the grid): every cell whose
        # 3 x 3 window holds weight is inside it, so a dense grid over it has the whole grid's sums
        x0, y0 = max(int(ix.min()) - 1, 0), max(int(iy.min()) - 1, 0)
        x1, y1 = min(int(ix.max()) + 1, nx - 1), min(int(iy.max()) + 1, ny - 1)
        bw, bh = x1 - x0 + 1, y1 - y0 + 1
        if bw * bh <= DENSE_CLUSTER_CELLS:  # a dense grid over the occupied box
            mass = np.bincount((ix - x0) * bh + (iy - y0), weights=w, minlength=bw * bh)
            padded = np.zeros((bw + 2, bh + 2))
            padded[1:-1, 1:-1] = mass.reshape(bw, bh)
            # the 3 x 3 window sums, added in the order of `offsets` (in place: the same bits)
            box = padded[0:bw, 0:bh].copy()
            for dx, dy in offsets[1:]:
                box += padded[1 + dx : 1 + dx + bw, 1 + dy : 1 + dy + bh]
            # x-major order inside the box is x-major order on the grid: the same first maximum
            local = int(np.argmax(box))
            best = (x0 + local // bh) * ny + (y0 + local % bh)
        else:  # a wide cloud on a large map: occupied cells and their neighbours only
            occupied, inverse = np.unique(ix * ny + iy, return_inverse=True)
            # same sums as the dense grid
            mass = np.bincount(inverse, weights=w, minlength=len(occupied))
            ox, oy = occupied // ny, occupied % ny
            cx = (ox[:, None] + np.array([d[0] for d in offsets])).ravel()
            cy = (oy[:, None] + np.array([d[1] for d in offsets])).ravel()
            keep = (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
            candidates = np.unique(cx[keep] * ny + cy[keep])  # sorted: argmax ties as dense
            box = 0
            for dx, dy in offsets:  # 3 x 3 window, same order
                nb_x, nb_y = candidates // ny + dx, candidates % ny + dy
                inside = (nb_x >= 0) & (nb_x < nx) & (nb_y >= 0) & (nb_y < ny)
                code = np.where(inside, nb_x * ny + nb_y, -1)
                slot = np.minimum(np.searchsorted(occupied, code), len(occupied) - 1)
                box = box + np.where(inside & (occupied[slot] == code), mass[slot], 0.0)
            best = int(candidates[int(np.argmax(box))])
        bx, by = best // ny, best % ny
        members = (np.abs(ix - bx) <= 1) & (np.abs(iy - by) <= 1)
        centre = _weighted_centre(particles, w, members)
        for _ in range(_MEAN_SHIFT_STEPS):
            near = np.hypot(x - centre[0], y - centre[1]) <= radius_m
            if not near.any() or float(np.sum(w[near])) <= 0.0:
                break
            members = near
            centre = _weighted_centre(particles, w, members)
        return members


def _cell_index(offset_m: np.ndarray, cell_m: float) -> np.ndarray:
    """floor(offset / cell) as int64, equal to ``offset // cell``; for a power-of-two cell (the
    default 2 m) the division is exact, so a multiply and np.floor give the same integers ~6x
    faster than float floor division."""
    mantissa, _ = math.frexp(cell_m)
    if mantissa == 0.5:  # cell_m = 2 ** k: x / cell_m == x * (1 / cell_m), exactly
        q = np.floor(offset_m * (1.0 / cell_m))
        # ... unless it underflows (a negative offset below 2 ** -1074 * cell_m): -1 like `//`
        q -= q * cell_m > offset_m
        return q.astype(np.int64)
    return (offset_m // cell_m).astype(np.int64)


def _weighted_centre(
    particles: np.ndarray, w: np.ndarray, members: np.ndarray
) -> tuple[float, float]:
    wm = w[members]
    total = max(float(np.sum(wm)), 1e-300)
    return float(np.sum(wm * particles[members, 0])) / total, float(
        np.sum(wm * particles[members, 1])
    ) / total


def make_estimator(bounds: tuple[float, float, float, float], config: EstimatorConfig):
    """The estimator config.kind names."""
    return ClusterEstimator(bounds, config) if config.kind == "cluster" else MeanEstimator()
