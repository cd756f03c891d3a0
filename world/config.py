"""World configuration: every number has its unit in its name. Defaults are the project's defaults.

Override from a TOML file (``[world]``, ``[world.camera]``, ... tables, see ``deploy.config``)
or from the CLI.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 64
    height_px: int = 48
    horizontal_fov_rad: float = math.radians(60.0)
    mount_height_m: float = 0.3          # camera above ground (robots are ~20 cm tall)
    pitch_rad: float = math.radians(12.0)  # optical axis tilted up, so facades fill the frame
    range_m: float = 40.0                # beyond this nothing is rendered and the label is "none"
    haze_distance_m: float = 60.0        # distance at which haze reaches 63 % (exp(-d/haze))
    pixel_noise_std: float = 6.0         # Gaussian sensor noise [8-bit intensity levels]
    exposure_jitter: float = 0.15        # multiplicative exposure gain ~ U(1-j, 1+j) per image
    sun_azimuth_rad: float = math.radians(35.0)  # light direction for facade shading (ENU, from +x)
    ambient_fraction: float = 0.5        # facade brightness facing away from the sun (Lambert ambient term)
    haze_rgb: tuple[int, int, int] = (196, 204, 212)  # colour distant objects fade to
    blur_sigma_px: float = 0.5           # Gaussian optical blur [pixels], 0 = off


@dataclass(frozen=True)
class NoiseConfig:
    odometry_v_std_mps: float = 0.05     # std of linear-velocity odometry noise [m/s]
    odometry_eta_std_radps: float = 0.03  # std of angular-velocity odometry noise [rad/s]
    magnetometer_yaw_std_rad: float = math.radians(3.0)


@dataclass(frozen=True)
class FormationConfig:
    speed_mps: float = 0.8               # cruise speed of the formation centre along the route
    spacing_m: float = 2.0               # lateral spacing of the line formation
    heading_sweep_amplitude_rad: float = math.radians(50.0)  # yaw sweep so cameras see facades
    heading_sweep_period_s: float = 12.0
    heading_sweep_phase_step_rad: float = 0.0  # robot i's drive-phase sweep is shifted by i x this
    look_amplitude_rad: float = math.radians(80.0)  # look phase: pan towards the facades out to this and back
    max_turn_rate_radps: float = 1.5
    max_speed_mps: float = 1.5
    # split (world/formation.py): robots with id >= ceil(n / 2) (group B) leave the formation: their slots fall
    # behind group A's along the route by split_lag_m (ramped over split_ramp_s, held split_hold_s, ramped back),
    # so B drives back along the route (another street) while A goes on, then catches up; 0 = no split
    split_lag_m: float = 0.0
    split_start_s: float = 20.0
    split_ramp_s: float = 30.0
    split_hold_s: float = 50.0
    preset: str = "line"                 # name of the preset these values came from (FORMATION_PRESETS)
    # where on the closed route the formation starts: "seeded" = an arc length drawn uniformly from the
    # world's seed (every seed drives its own path past its own buildings: seeds are scenes, not only
    # noise), "route" = the route's first point, the same path for every seed
    start: str = "seeded"

    STARTS = ("seeded", "route")


# Named formations (`--formation`, or `preset = "..."` in [world.formation]): FormationConfig overrides.
# line: robots side by side, sweeping together. spread: wider spacing, each robot's drive-phase sweep shifted
# by pi from its neighbour's, so neighbours look at different buildings. split: the line divides into two
# groups that take different streets for a while (the comm graph splits into two components) and meet again.
FORMATION_PRESETS: dict[str, dict[str, float]] = {
    "line": {},
    "spread": {"spacing_m": 4.5, "heading_sweep_amplitude_rad": math.radians(75.0),
               "heading_sweep_phase_step_rad": math.pi},
    "split": {"split_lag_m": 50.0, "split_start_s": 20.0, "split_ramp_s": 30.0, "split_hold_s": 50.0},
}


def formation_preset(name: str, **overrides: float) -> FormationConfig:
    """FormationConfig of the named preset (FORMATION_PRESETS), with `overrides` on top."""
    if name not in FORMATION_PRESETS:
        raise ValueError(f"unknown formation {name!r} (known: {', '.join(FORMATION_PRESETS)})")
    return FormationConfig(**{**FORMATION_PRESETS[name], **overrides, "preset": name})


@dataclass(frozen=True)
class WorldConfig:
    time_step_s: float = 0.5             # T in eq (1)
    n_robots: int = 5
    comm_range_m: float = 6.0            # r: robots closer than this can talk (before overrides)
    camera: CameraConfig = field(default_factory=CameraConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
