"""Proprioceptive sensors of section 2: odometry u_i(k) = (v_bar, eta_bar) and the magnetometer yaw
phi_bar.

Noise is additive Gaussian with the standard deviations of ``NoiseConfig``; every draw comes from
the generator passed in.
"""

from __future__ import annotations

import numpy as np

from world.config import NoiseConfig
from world.geometry import wrap_angle


def odometry(
    v_mps: np.ndarray, eta_radps: np.ndarray, noise: NoiseConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy odometry (v_bar [m/s], eta_bar [rad/s]) of the true commands, each (n,)."""
    v = np.asarray(v_mps, dtype=float)
    eta = np.asarray(eta_radps, dtype=float)
    if v.shape != eta.shape or v.ndim != 1:
        raise ValueError(
            f"v_mps and eta_radps must be (n,) arrays of one shape, got {v.shape} and {eta.shape}"
        )
    _check_std(noise.odometry_v_std_mps, "odometry_v_std_mps")
    _check_std(noise.odometry_eta_std_radps, "odometry_eta_std_radps")
    draws = rng.standard_normal((2, v.shape[0]))
    v_bar = v + noise.odometry_v_std_mps * draws[0]
    eta_bar = eta + noise.odometry_eta_std_radps * draws[1]
    return v_bar, eta_bar


def magnetometer(yaw_rad: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """Noisy yaw phi_bar = wrap(phi + noise) [rad], (n,)."""
    yaw = np.asarray(yaw_rad, dtype=float)
    if yaw.ndim != 1:
        raise ValueError(f"yaw_rad must be an (n,) array, got shape {yaw.shape}")
    _check_std(noise.magnetometer_yaw_std_rad, "magnetometer_yaw_std_rad")
    return wrap_angle(yaw + noise.magnetometer_yaw_std_rad * rng.standard_normal(yaw.shape[0]))


def _check_std(value: float, name: str) -> None:
    if not np.isfinite(value) or value < 0.0:
        raise ValueError(f"NoiseConfig.{name} must be a non-negative finite number, got {value}")
