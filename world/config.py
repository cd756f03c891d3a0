"""World configuration: every number has its unit in its name. Defaults are the project's defaults.

Override from a TOML file (``[world]``, ``[world.camera]``, ... tables, see ``deploy.config``)
or from the CLI.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Literal, get_args

from world.checks import check_literals, check_nested, check_number


@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 64
    height_px: int = 48
    horizontal_fov_rad: float = math.radians(60.0)
    mount_height_m: float = 0.3  # camera above ground (robots are ~20 cm tall)
    pitch_rad: float = math.radians(12.0)  # optical axis tilted up, so facades fill the frame
    range_m: float = 40.0  # beyond this nothing is rendered and the label is "none"
    haze_distance_m: float = 60.0  # distance at which haze reaches 63 % (exp(-d/haze))
    pixel_noise_std: float = 6.0  # Gaussian sensor noise [8-bit intensity levels]
    exposure_jitter: float = 0.15  # multiplicative exposure gain ~ U(1-j, 1+j) per image
    sun_azimuth_rad: float = math.radians(35.0)  # light direction for facade shading (ENU, from +x)
    # facade brightness facing away from the sun (Lambert ambient term)
    ambient_fraction: float = 0.5
    haze_rgb: tuple[int, int, int] = (196, 204, 212)  # colour distant objects fade to
    blur_sigma_px: float = 0.5  # Gaussian optical blur [pixels], 0 = off

    def __post_init__(self) -> None:
        check_number(self, "width_px", low=1, integer=True)
        check_number(self, "height_px", low=1, integer=True)
        check_number(
            self, "horizontal_fov_rad", low=0.0, high=math.pi, low_open=True, high_open=True
        )
        check_number(self, "mount_height_m", low=0.0, low_open=True)
        check_number(
            self,
            "pitch_rad",
            low=-math.radians(60.0),
            high=math.radians(60.0),
            low_open=True,
            high_open=True,
        )
        check_number(self, "range_m", low=0.0, low_open=True)
        check_number(self, "haze_distance_m", low=0.0, low_open=True)
        check_number(self, "pixel_noise_std", low=0.0)
        check_number(self, "exposure_jitter", low=0.0, high=1.0, high_open=True)
        check_number(self, "sun_azimuth_rad")
        check_number(self, "ambient_fraction", low=0.0, high=1.0)
        check_number(self, "blur_sigma_px", low=0.0)
        if not isinstance(self.haze_rgb, tuple) or len(self.haze_rgb) != 3:
            raise ValueError(
                f"CameraConfig.haze_rgb must be a tuple of 3 integers, got {self.haze_rgb!r}"
            )
        for value in self.haze_rgb:
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Integral)
                or not 0 <= value <= 255
            ):
                raise ValueError(
                    f"CameraConfig.haze_rgb must be 3 integers in [0, 255], got {self.haze_rgb!r}"
                )


@dataclass(frozen=True)
class NoiseConfig:
    odometry_v_std_mps: float = 0.05  # std of linear-velocity odometry noise [m/s]
    odometry_eta_std_radps: float = 0.03  # std of angular-velocity odometry noise [rad/s]
    magnetometer_yaw_std_rad: float = math.radians(3.0)

    def __post_init__(self) -> None:
        for name in ("odometry_v_std_mps", "odometry_eta_std_radps", "magnetometer_yaw_std_rad"):
            check_number(self, name, low=0.0)


FormationPreset = Literal["line", "spread", "split"]
FormationStart = Literal["seeded", "route"]


@dataclass(frozen=True)
class FormationConfig:
    speed_mps: float = 0.8  # cruise speed of the formation centre along the route
    spacing_m: float = 2.0  # lateral spacing of the line formation
    heading_sweep_amplitude_rad: float = math.radians(50.0)  # yaw sweep so cameras see facades
    heading_sweep_period_s: float = 12.0
    heading_sweep_phase_step_rad: float = 0.0  # robot i's drive-phase sweep is shifted by i x this
    # look phase: pan towards the facades out to this and back
    look_amplitude_rad: float = math.radians(80.0)
    max_turn_rate_radps: float = 1.5
    max_speed_mps: float = 1.5
    # split (world/formation.py): robots with id >= ceil(n / 2) (group B) leave the formation: their
    # slots fall behind group A's along the route by split_lag_m (ramped over split_ramp_s, held
    # split_hold_s, ramped back), so B drives back along the route (another street) while A goes on,
    # then catches up; 0 = no split
    split_lag_m: float = 0.0
    split_start_s: float = 20.0
    split_ramp_s: float = 30.0
    split_hold_s: float = 50.0
    # name of the preset these values came from (FORMATION_PRESETS)
    preset: FormationPreset = "line"
    # where on the closed route the formation starts: "seeded" = an arc length drawn uniformly from
    # the world's seed (every seed drives its own path past its own buildings: seeds are scenes, not
    # only noise), "route" = the route's first point, the same path for every seed
    start: FormationStart = "seeded"
    # controller tuning (world/formation.py)
    max_per_row: int = 5  # robots per row of the formation
    slot_clearance_m: float = 1.5  # slots keep this from every facade and the bounds
    safety_clearance_m: float = 0.3  # a step that ends closer than this to a facade is not taken
    tracking_gain_per_s: float = 0.6  # slot-tracking gain
    corner_smoothing_m: float = 3.0  # the route direction is smoothed over this length at corners
    look_fraction: float = 0.5  # fraction of each sweep period spent in the look phase
    look_tolerance_m: float = 0.5  # robots farther than this from their slot keep catching up

    def __post_init__(self) -> None:
        check_literals(self)
        for name in (
            "speed_mps",
            "spacing_m",
            "heading_sweep_period_s",
            "max_turn_rate_radps",
            "max_speed_mps",
        ):
            check_number(self, name, low=0.0, low_open=True)
        check_number(
            self,
            "heading_sweep_amplitude_rad",
            low=-math.pi / 2,
            high=math.pi / 2,
            low_open=True,
            high_open=True,
        )
        for name in ("split_lag_m", "split_start_s", "split_ramp_s", "split_hold_s"):
            check_number(self, name, low=0.0)
        if self.split_lag_m > 0.0 and self.split_ramp_s <= 0.0:
            raise ValueError(
                "FormationConfig.split_ramp_s must be > 0 when split_lag_m > 0, got "
                f"{self.split_ramp_s}"
            )
        check_number(self, "heading_sweep_phase_step_rad")
        check_number(self, "look_amplitude_rad", low=0.0, high=math.pi, high_open=True)
        if self.speed_mps >= self.max_speed_mps:
            raise ValueError(
                f"FormationConfig.speed_mps ({self.speed_mps}) must be below max_speed_mps "
                f"({self.max_speed_mps}) so robots can catch up with their slots"
            )
        check_number(self, "max_per_row", low=1, integer=True)
        for name in (
            "slot_clearance_m",
            "safety_clearance_m",
            "tracking_gain_per_s",
            "corner_smoothing_m",
            "look_tolerance_m",
        ):
            check_number(self, name, low=0.0)
        check_number(self, "look_fraction", low=0.0, high=1.0, high_open=True)


# Named formations (`--formation`, or `preset = "..."` in [world.formation]): FormationConfig
# overrides. line: robots side by side, sweeping together. spread: wider spacing, each robot's
# drive-phase sweep shifted by pi from its neighbour's, so neighbours look at different buildings.
# split: the line divides into two groups that take different streets for a while (the comm graph
# splits into two components) and meet again.
FORMATION_PRESETS: dict[FormationPreset, dict[str, float]] = {
    "line": {},
    "spread": {
        "spacing_m": 4.5,
        "heading_sweep_amplitude_rad": math.radians(75.0),
        "heading_sweep_phase_step_rad": math.pi,
    },
    "split": {
        "split_lag_m": 50.0,
        "split_start_s": 20.0,
        "split_ramp_s": 30.0,
        "split_hold_s": 50.0,
    },
}


assert tuple(FORMATION_PRESETS) == get_args(FormationPreset)


def formation_preset(name: str, **overrides: float) -> FormationConfig:
    """FormationConfig of the named preset (FORMATION_PRESETS), with `overrides` on top."""
    if name not in FORMATION_PRESETS:
        raise ValueError(f"unknown formation {name!r} (known: {', '.join(FORMATION_PRESETS)})")
    return FormationConfig(**{**FORMATION_PRESETS[name], **overrides, "preset": name})


@dataclass(frozen=True)
class WorldConfig:
    time_step_s: float = 0.5  # T in eq (1)
    n_robots: int = 5
    comm_range_m: float = 6.0  # r: robots closer than this can talk (before overrides)
    camera: CameraConfig = field(default_factory=CameraConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)

    def __post_init__(self) -> None:
        check_number(self, "time_step_s", low=0.0, low_open=True)
        check_number(self, "n_robots", low=1, integer=True)
        # > 0: robots closer than this can talk; 0 would be a swarm that never communicates
        # (RunConfig's rule)
        check_number(self, "comm_range_m", low=0.0, low_open=True)
        check_nested(self)
