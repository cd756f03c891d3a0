"""Robot motion: the discrete unicycle of eq (1).

Poses are ``(n, 3)`` arrays ``(x_m, y_m, yaw_rad)`` in ENU; yaw is wrapped to (-pi, pi].
The formation controller that produces the commands lives in ``world.formation``.
"""

from __future__ import annotations

import numpy as np

from world.geometry import wrap_angle


def unicycle_step(
    poses: np.ndarray, v_mps: np.ndarray, eta_radps: np.ndarray, dt_s: float
) -> np.ndarray:
    """One step of eq (1) for n robots: the heading is updated first and the NEW heading moves x, y.

    poses: (n, 3); v_mps, eta_radps: (n,) (or scalars, broadcast); dt_s: T > 0.
    Returns a new (n, 3) array.
    """
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses must have shape (n, 3), got {p.shape}")
    n = p.shape[0]
    v = _per_robot(v_mps, n, "v_mps")
    eta = _per_robot(eta_radps, n, "eta_radps")
    if not np.isfinite(dt_s) or dt_s <= 0.0:
        raise ValueError(f"dt_s must be a positive finite number, got {dt_s}")
    if not np.all(np.isfinite(p)):
        raise ValueError("poses contain NaN or infinite values")
    phi = p[:, 2] + dt_s * eta  # eq (1): phi(k) = phi(k-1) + T eta(k)
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + dt_s * np.cos(phi) * v  # eq (1): x(k) = x(k-1) + T cos(phi(k)) v(k)
    out[:, 1] = p[:, 1] + dt_s * np.sin(phi) * v  # eq (1): y(k) = y(k-1) + T sin(phi(k)) v(k)
    out[:, 2] = wrap_angle(phi)
    return out


def _per_robot(values, n: int, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) to match poses, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a
