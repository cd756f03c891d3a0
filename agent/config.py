"""Agent (robot-side) configuration. Units in names; defaults documented here only."""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class FusionConfig:
    mode: str = "wnbc"                   # single | nbc | wnbc | oracle
    # eq (14): p(R | r) = r ** (-comm_range_m / mean_building_size_m); both come from the map/world
    # unless given here (None = take them from the world config and the map).
    comm_range_m: float | None = None
    mean_building_size_m: float | None = None
    # eq (15): p(R | dphi) = ((1 + cos dphi) / 2) ** yaw_concentration
    yaw_concentration: float = 2.0

    MODES = ("single", "nbc", "wnbc", "oracle")


@dataclass(frozen=True)
class FilterConfig:
    n_particles: int = 2000
    odometry_v_std_mps: float = 0.08     # motion-model noise of eq (17) (a bit above the true one)
    odometry_eta_std_radps: float = 0.05
    camera_range_m: float = 40.0         # expected measurement: nearest facade hit within this range
    no_building_likelihood: float = 1e-3  # "very low weight" for particles associated to no building
    likelihood_floor: float = 0.02       # mixes a uniform floor into p_l so one misidentification cannot kill
    resample_ess_fraction: float = 0.5   # resample when N_eff < fraction * N
    injection_alpha_slow: float = 0.001  # augmented MCL (Thrun et al., as nav2_amcl): random-particle injection
    injection_alpha_fast: float = 0.1
    use_magnetometer: bool = False       # paper: yaw is used by the WNBC only, not in the filter


@dataclass(frozen=True)
class AgentConfig:
    fusion: FusionConfig = field(default_factory=FusionConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    torch_threads: int = 1
    gossip_round_timeout_s: float = 0.5  # distributed only: a neighbour silent this long counts as done
