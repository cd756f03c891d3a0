"""Agent (robot-side) configuration. Units in names; defaults documented here only."""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class FusionConfig:
    mode: str = "wnbc"                   # single | nbc | wnbc | oracle
    # eq (14), p(R | r) with rho = comm_range_m, H = mean_building_size_m (None = from the world config
    # and the map). hop_relevance (see agent/fusion.py): "power" r ** (-rho / H) (1 at one hop);
    # "exp" exp(-d / H); "overlap" 1 - d / H (two parallel cameras d apart aim at one building of
    # size H); d = r * hop_distance_fraction * rho; "exp"/"overlap" are kept >= min_hop_relevance.
    comm_range_m: float | None = None
    mean_building_size_m: float | None = None
    hop_relevance: str = "overlap"
    hop_distance_fraction: float = 0.5
    min_hop_relevance: float = 0.05
    # eq (12): "prior" = as printed; "evidence" = P(R) as the prior of a mixture likelihood (fusion.py)
    relevance_rule: str = "evidence"
    # eq (6) assumes independent measurements; neighbours 2-8 m apart see the same view with the same
    # confusion, so each other robot's vector enters as p(z_h | O) ** neighbour_exponent (1 = eq 6).
    # Measured (line, seeds 0-3, with the defaults above and likelihood_exponent 0.3), wnbc mean error:
    # 0.3 -> 1.95 m, 0.15 -> 1.68 m, 0.1 -> 1.54 m, 0.05 -> 1.52 m (single: 1.36 m)
    neighbour_exponent: float = 0.1
    # eq (15): p(R | dphi) = ((1 + cos dphi) / 2) ** yaw_concentration
    yaw_concentration: float = 2.0
    # every fused probability is kept >= this (then renormalised), so no class is ever ruled out for good
    probability_floor: float = 1e-9

    MODES = ("single", "nbc", "wnbc", "oracle")
    HOP_RELEVANCES = ("power", "exp", "overlap")
    RELEVANCE_RULES = ("prior", "evidence")


@dataclass(frozen=True)
class FilterConfig:
    n_particles: int = 2000              # (minimum) number of particles
    # KLD-sampling (Fox 2003) when kld_max_factor > 1: the global start uses kld_max_factor * n_particles and
    # every resampling keeps as many as the occupied (x, y, yaw) bins need, within [n_particles, that max]
    kld_max_factor: float = 10.0         # 1 = fixed size n_particles (no KLD-sampling)
    kld_epsilon: float = 0.05
    kld_z_quantile: float = 2.33         # upper 1 % quantile of the standard normal
    kld_bin_m: float = 2.0
    kld_bin_yaw_rad: float = 0.35
    odometry_v_std_mps: float = 0.08     # motion-model noise of eq (17) (a bit above the true one)
    odometry_eta_std_radps: float = 0.05
    motion_heading_rule: str = "new"     # "new": move along phi_k as eq (1) does; "mid": eq (17)'s mid-angle
    camera_range_m: float = 40.0         # expected measurement: nearest facade hit within this range
    no_building_likelihood: float = 1e-3  # "very low weight" for particles associated to no building
    # tempering p~ ** exponent (1 = eq 20 as printed): the CNN misreads one view for many steps in a
    # row, so consecutive updates are far from independent; 0.3 measured best (line, seeds 0-3, calibrated
    # CNN: single 3.19 m at 1.0 -> 1.47 at 0.5 -> 1.36 at 0.3 -> 1.36 at 0.2)
    likelihood_exponent: float = 0.3
    likelihood_floor: float = 0.02       # mixes a uniform floor into p_l so one misidentification cannot kill
    # particles off the map or inside a building: "~0 weight" as a finite log-likelihood
    outside_free_space_log_likelihood: float = -30.0
    resample_ess_fraction: float = 0.5   # resample when N_eff < fraction * N
    roughening_position_std_m: float = 0.2   # jitter added to resampled particles (against impoverishment)
    roughening_yaw_std_rad: float = 0.02
    # augmented MCL (Thrun et al., as nav2_amcl): random-particle injection; gentle by default (see particle_filter)
    injection_alpha_slow: float = 0.001
    injection_alpha_fast: float = 0.05
    injection_max_fraction: float = 0.05  # at most this fraction of particles replaced per resampling; 0 = off
    injection_min_score: float = 1.0     # smoothed likelihood / random-pose likelihood below this -> inject
    injection_reference_poses: int = 256  # free-space poses that give the "random guess" likelihood scale
    facade_index: str = "auto"           # auto | grid | brute: uniform-grid spatial index over facades
    facade_index_min_facades: int = 400  # "auto" uses the grid from this many facades on
    grid_cell_size_m: float | None = None  # None = camera_range_m / 4
    ray_cast_backend: str = "aot"        # aot (compiled ahead) | numba (JIT) | numpy (the plain twin): same answers
    use_magnetometer: bool = False       # paper: yaw is used by the WNBC only, not in the filter
    magnetometer_yaw_std_rad: float = math.radians(5.0)  # von Mises kappa = 1 / std^2 when on

    # estimate: "cluster" = weighted mean of the dominant mode (deviation from eq 21), "mean" = eq (21)
    estimator: str = "cluster"
    cluster_cell_m: float = 2.0          # grid cell that seeds the dominant mode (3 x 3 cells window)
    cluster_radius_m: float = 4.0        # mean-shift radius of the dominant mode

    FACADE_INDEXES = ("auto", "grid", "brute")
    ESTIMATORS = ("cluster", "mean")


@dataclass(frozen=True)
class AgentConfig:
    fusion: FusionConfig = field(default_factory=FusionConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    torch_threads: int = 1
    gossip_round_timeout_s: float = 0.5  # distributed only: a neighbour silent this long counts as done
