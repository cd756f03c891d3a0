"""Time update of the particle filter: the unicycle of eq (1) with odometry noise, eq (17).

heading_rule "mid" is eq (17) as printed: x, y move along the mid-angle (phi_k + phi_{k-1}) / 2.
"new" (the default, a documented deviation) moves them along the new heading phi_k, which is how
eq (1) -- the simulated robots' own kinematics -- moves them: with "mid" the dead-reckoned
formation drifts by ~2.5 m in 400 steps even without noise (the sweeps turn while driving), a
bias no measurement in the paper corrects quickly. The noise terms are eq (17)'s either way.
"""

from __future__ import annotations

import numpy as np

from agent.config import MotionConfig
from agent.validation import check_finite_scalar
from world.geometry import wrap_angle


class UnicycleMotionModel:
    """Particles (N, 3) = (x [m], y [m], yaw [rad]) moved by noisy odometry (v [m/s], eta
    [rad/s])."""

    def __init__(self, config: MotionConfig) -> None:
        self.heading_rule = config.heading_rule
        self.v_std_mps = float(config.odometry_v_std_mps)
        self.eta_std_radps = float(config.odometry_eta_std_radps)

    def predict(
        self,
        particles: np.ndarray,
        v_mps: float,
        eta_radps: float,
        dt_s: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """New (N, 3) particles; yaw wrapped to (-pi, pi]. The input is not modified."""
        v = check_finite_scalar(v_mps, name="odometry v_mps", reason="bad_odometry")
        eta = check_finite_scalar(eta_radps, name="odometry eta_radps", reason="bad_odometry")
        dt = check_finite_scalar(dt_s, name="dt_s", reason="bad_odometry")
        if dt < 0:
            raise ValueError(f"dt_s must be >= 0, got {dt}")
        n = len(particles)
        noise_v = rng.normal(0.0, self.v_std_mps, n) if self.v_std_mps > 0 else np.zeros(n)  # nu_v
        # nu_eta
        noise_eta = (
            rng.normal(0.0, self.eta_std_radps, n) if self.eta_std_radps > 0 else np.zeros(n)
        )
        yaw_prev = particles[:, 2]
        yaw_next = yaw_prev + dt * (eta + noise_eta)  # eq (17)
        if self.heading_rule == "mid":
            move_yaw = 0.5 * (yaw_next + yaw_prev)  # eq (17) mid-angle
        else:
            move_yaw = yaw_next  # eq (1) new heading
        step_m = dt * (v + noise_v)
        moved = np.empty_like(particles, dtype=np.float64)
        moved[:, 0] = particles[:, 0] + step_m * np.cos(move_yaw)  # eq (17)
        moved[:, 1] = particles[:, 1] + step_m * np.sin(move_yaw)  # eq (17)
        moved[:, 2] = wrap_angle(yaw_next)
        return moved
