"""Angles and 2-D rays (ENU metres, radians): the one geometry module of world/ and agent/.

Angles: `wrap_angle` (to (-pi, pi]). Rays are ``origin + t * direction`` with unit ``direction``.
The hit rule, everywhere (this module, the camera kernels, the particle ray cast of
agent/facade_index.py and its compiled kernel): a ray hits a segment when ``|cross(d, e)| >
PARALLEL_EPS``, ``t > MIN_HIT_DISTANCE_M`` and ``0 <= s <= 1``. Every helper takes ``N`` rays and
``M`` primitives and returns ``(N, M)`` arrays; a miss is ``inf``. The particle ray cast
(agent/facade_index.py) is a hot path of its own (grid index, compiled kernel); a test holds it
equal to `ray_segment_hits`.
"""

from __future__ import annotations

import math

import numpy as np

# Hits closer than this are ignored, so a ray starting on a wall does not hit that wall at t = 0.
MIN_HIT_DISTANCE_M = 1e-9
PARALLEL_EPS = 1e-12  # |cross(d, e)| at or below this: the ray is parallel to the segment (no hit)


def wrap_angle(angle_rad):
    """Wrap angles to (-pi, pi] (scalars -> float, arrays -> arrays): pi - ((pi - a) mod 2 pi).

    A Python float takes Python's float modulo, which is numpy's for float64 (fmod, then the
    divisor's sign; the same bits) without the cost of an array (a yaw check per gossip entry)."""
    if type(angle_rad) is float:
        return math.pi - ((math.pi - angle_rad) % (2.0 * math.pi))
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle_rad, dtype=np.float64), 2.0 * np.pi)
    return wrapped if wrapped.ndim else float(wrapped)


def unit_directions(yaws_rad: np.ndarray) -> np.ndarray:
    """(N,) yaw angles -> (N, 2) unit direction vectors."""
    yaw = np.asarray(yaws_rad, dtype=float)
    return np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)


def ray_segment_hits(
    origins: np.ndarray, directions: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ray/segment intersections.

    origins, directions: (N, 2); seg_start, seg_end: (M, 2).
    Returns ``(t_m, s)``, both (N, M): distance along each ray (``inf`` on a miss) and the
    segment parameter ``s`` in [0, 1] of the hit point ``start + s * (end - start)``.
    """
    o = np.asarray(origins, dtype=float)[:, None, :]  # (N, 1, 2)
    d = np.asarray(directions, dtype=float)[:, None, :]  # (N, 1, 2)
    a = np.asarray(seg_start, dtype=float)[None, :, :]  # (1, M, 2)
    e = np.asarray(seg_end, dtype=float)[None, :, :] - a  # (1, M, 2) segment vector
    w = a - o  # (N, M, 2)
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]  # cross(d, e)
    safe = np.where(np.abs(denom) > PARALLEL_EPS, denom, 1.0)
    t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / safe  # cross(w, e) / cross(d, e)
    s = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / safe  # cross(w, d) / cross(d, e)
    hit = (np.abs(denom) > PARALLEL_EPS) & (t > MIN_HIT_DISTANCE_M) & (s >= 0.0) & (s <= 1.0)
    return np.where(hit, t, np.inf), np.clip(s, 0.0, 1.0)


def first_ray_segment_hit(
    origins: np.ndarray, directions: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) distance to the nearest segment hit by each ray (``inf`` if none) and (N,) its index
    (-1 if none; ties: the smaller index). Same rule as `ray_segment_hits`."""
    n = len(np.asarray(origins))
    if len(np.asarray(seg_start)) == 0:
        return np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
    t, _ = ray_segment_hits(origins, directions, seg_start, seg_end)
    index = np.argmin(t, axis=1)
    distance = t[np.arange(n), index]
    return distance, np.where(np.isfinite(distance), index, -1)


def ray_circle_hits(
    origins: np.ndarray, directions: np.ndarray, centers: np.ndarray, radii_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ray/circle entry points.

    origins, directions: (N, 2); centers: (M, 2); radii_m: (M,).
    Returns ``(t_m, offset_m)``, both (N, M): distance to the entry point (``inf`` on a miss,
    and also when the origin is inside the circle: a camera inside a tree crown sees through
    it) and the perpendicular distance of the circle centre from the ray's line.
    """
    o = np.asarray(origins, dtype=float)[:, None, :]
    d = np.asarray(directions, dtype=float)[:, None, :]
    c = np.asarray(centers, dtype=float)[None, :, :]
    r = np.asarray(radii_m, dtype=float)[None, :]
    oc = o - c  # (N, M, 2)
    b = np.sum(d * oc, axis=-1)  # d . (o - c)
    cc = np.sum(oc * oc, axis=-1) - r * r
    disc = b * b - cc
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (cc > 0.0) & (t > MIN_HIT_DISTANCE_M)
    offset = np.sqrt(np.maximum(cc + r * r - b * b, 0.0))
    return np.where(hit, t, np.inf), offset


def oriented_box_segments(
    centers: np.ndarray, half_length_m: np.ndarray, half_width_m: np.ndarray, yaws_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges of M oriented rectangles: (4M, 2) starts, (4M, 2) ends (CCW), (4M,) owner index."""
    c = np.asarray(centers, dtype=float).reshape(-1, 2)
    hl = np.asarray(half_length_m, dtype=float).reshape(-1)
    hw = np.asarray(half_width_m, dtype=float).reshape(-1)
    yaw = np.asarray(yaws_rad, dtype=float).reshape(-1)
    local = np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]])  # CCW corners
    lx = local[None, :, 0] * hl[:, None]  # (M, 4)
    ly = local[None, :, 1] * hw[:, None]
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    corners = np.stack([c[:, 0:1] + cos * lx - sin * ly, c[:, 1:2] + sin * lx + cos * ly], axis=-1)
    starts = corners.reshape(-1, 2)
    ends = np.roll(corners, -1, axis=1).reshape(-1, 2)
    owners = np.repeat(np.arange(len(c)), 4)
    return starts, ends, owners
