"""Agent (robot-side) configuration. Units in names; defaults documented here only."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

from world.checks import check_literals, check_nested, check_number

FusionMode = Literal["single", "nbc", "wnbc", "oracle", "coop"]
HopRelevance = Literal["power", "exp", "overlap"]
RelevanceRule = Literal["prior", "evidence"]
CoopVectors = Literal["wnbc", "single"]
OracleViews = Literal["all", "empty", "landmark"]


@dataclass(frozen=True)
class FusionConfig:
    # single | nbc | wnbc | oracle | coop ("coop" = wnbc vectors + neighbours' belief summaries,
    # agent/cooperation.py)
    mode: FusionMode = "coop"
    # eq (14), p(R | r) with rho = comm_range_m, H = mean_building_size_m (None = from the world
    # config and the map). hop_relevance (see agent/fusion.py): "power" r ** (-rho / H) (1 at one
    # hop); "exp" exp(-d / H); "overlap" 1 - d / H (two parallel cameras d apart aim at one building
    # of size H); d = r * hop_distance_fraction * rho; "exp" and "overlap" are kept at or above
    # min_hop_relevance.
    comm_range_m: float | None = None
    mean_building_size_m: float | None = None
    hop_relevance: HopRelevance = "overlap"
    hop_distance_fraction: float = 0.5
    min_hop_relevance: float = 0.05
    # eq (12): "prior" = as printed; "evidence" = P(R) as the prior of a mixture likelihood (see
    # agent/fusion.py)
    relevance_rule: RelevanceRule = "evidence"
    # eq (6) assumes independent measurements; neighbours 2-8 m apart see the same view with the
    # same confusion, so each other robot's vector enters as p(z_h | O) ** neighbour_exponent: the
    # weight of one neighbour's vector against an independent one (1 = eq 6; how 0.1 was chosen:
    # docs/estimation.md, "Tuning history moved from the code")
    neighbour_exponent: float = 0.1
    # eq (15): p(R | dphi) = ((1 + cos dphi) / 2) ** yaw_concentration
    yaw_concentration: float = 2.0
    # every fused probability is kept at or above this (then renormalised), so that no class is
    # ever ruled out for good
    probability_floor: float = 1e-9
    # mode "coop": how the landmark vectors are fused ("wnbc" as above, calibrated by the model
    # card's fusion_calibration; or "single": the robot's own vector only, the robots then
    # cooperate through their belief summaries alone). "wnbc" since issue 19 (the classifier
    # trained on route views); the measurements: docs/estimation.md section 8
    coop_vectors: CoopVectors = "wnbc"
    # mode "oracle" only (an in-process bound, never on robots): the true label on these views and
    # the robot's own CNN vector on the others. "all": the oracle; "empty": truth only where no
    # landmark is in view; "landmark": truth only where one is. Measured what each kind of CNN
    # mistake costs (docs/estimation.md section 7)
    oracle_views: OracleViews = "all"
    # the fused vector's calibration (modes wnbc and coop with wnbc vectors, when another robot's
    # vector was fused): posterior pi * (p / pi) ** fused_exponent, pi = the classifier's class
    # shares (uniform without a view calibration); 1 = none
    fused_exponent: float = 1.0
    # "card": neighbour_exponent and fused_exponent come from the model card's
    # "fusion_calibration" (fitted on tuning seeds by `swarm classifier calibrate-fusion`, or for
    # the shipped card chosen by localization on tuning seeds: docs/estimation.md section 8e; a mode
    # that fuses vectors with a card without one is an error); "off": the two numbers above
    calibration: Literal["card", "off"] = "card"

    MODES = get_args(FusionMode)
    COOPERATIVE_MODES = ("coop",)  # modes that share belief summaries and use the range likelihood
    HOP_RELEVANCES = get_args(HopRelevance)
    RELEVANCE_RULES = get_args(RelevanceRule)
    COOP_VECTORS = get_args(CoopVectors)
    ORACLE_VIEWS = get_args(OracleViews)

    @property
    def fuses_vectors(self) -> bool:
        """Whether other robots' vectors enter the fused vector (wnbc, nbc, coop with wnbc)."""
        return self.mode in ("wnbc", "nbc") or (self.mode == "coop" and self.coop_vectors == "wnbc")

    def __post_init__(self) -> None:
        check_literals(self)
        check_number(self, "comm_range_m", low=0.0, low_open=True, optional=True)
        check_number(self, "mean_building_size_m", low=0.0, low_open=True, optional=True)
        check_number(self, "hop_distance_fraction", low=0.0, high=1.0, low_open=True)
        check_number(self, "min_hop_relevance", low=0.0, high=1.0)
        check_number(self, "neighbour_exponent", low=0.0, high=1.0, low_open=True)
        check_number(self, "yaw_concentration", low=0.0)
        check_number(self, "probability_floor", low=0.0, high=1.0, high_open=True)
        check_number(self, "fused_exponent", low=0.0, high=1.0, low_open=True)


HeadingRule = Literal["new", "mid"]
FacadeIndexKind = Literal["auto", "grid", "brute"]
RayCastBackend = Literal["aot", "numba", "numpy"]
EstimatorKind = Literal["cluster", "mean"]


@dataclass(frozen=True)
class MotionConfig:
    """Time update, eq (17) (agent/motion_model.py)."""

    odometry_v_std_mps: float = 0.08  # motion-model noise of eq (17) (a bit above the true one)
    odometry_eta_std_radps: float = 0.05
    # "new": move along phi_k as eq (1) does; "mid": eq (17)'s mid-angle
    heading_rule: HeadingRule = "new"

    def __post_init__(self) -> None:
        check_literals(self)
        check_number(self, "odometry_v_std_mps", low=0.0)
        check_number(self, "odometry_eta_std_radps", low=0.0)


@dataclass(frozen=True)
class MeasurementConfig:
    """Measurement update, eqs (18)-(20) (agent/measurement_model.py), and the optional magnetometer
    term."""

    camera_range_m: float = 40.0  # expected measurement: nearest facade hit within this range
    # "very low weight" for particles associated to no building
    no_building_likelihood: float = 1e-3
    # tempering p~ ** exponent (1 = eq 20 as printed): the weight of one measurement update against
    # an independent one. The CNN misreads one view for many steps in a row, so consecutive updates
    # are far from independent (how 0.3 was chosen: docs/estimation.md, "Tuning history moved from
    # the code")
    likelihood_exponent: float = 0.3
    # mixes a uniform floor into p_l so that one misidentification cannot kill a good particle
    likelihood_floor: float = 0.02
    # particles off the map or inside a building: "~0 weight" as a finite log-likelihood
    outside_free_space_log_likelihood: float = -30.0
    # "off": the vector as it is (the paper; the default since issue 19: the shipped CNN is trained
    # on the robots' own views, classes balanced, and the calibration cost it 0.4-0.5 m,
    # docs/estimation.md section 8b); "card": the classifier's view calibration (model card
    # "view_calibration", per-class weights for the CNN's mistakes on the robots' own views,
    # agent/classifier/calibration.py) corrects the vector first, an error if the card has none
    # (what `paper.*`, trained on facade images, was measured with)
    view_calibration: Literal["card", "off"] = "off"
    # the CNN's sensor model at landmark corners: a particle whose axis sees no landmark while a ray
    # near_miss_deg to either side hits landmark L expects L with near_miss_weight, "none" with the
    # rest (0 deg: the axis alone, eqs 18-19 as printed). The shipped CNN (trained without shifting
    # its views, docs/estimation.md section 8e) reads such views 1 deg off as L 44 % of the time, as
    # "none" 52 % (default city, tuning seeds 4-7); (1 deg, 0.5) is the fit of the mixture on the
    # three formations' seeds 4-7 (`swarm classifier calibrate-near-miss`; the CNN trained with
    # +-4 px shifts read them as L 81 % of the time and had (2.5 deg, 0.9), section 8c).
    # Fusion mode "oracle" (true labels: the axis rule exactly) uses the axis alone
    near_miss_deg: float = 1.0
    near_miss_weight: float = 0.5
    # the measured yaw also weights the particles (von Mises). The paper uses it in the WNBC only
    # (False); on by default since issue 8: with the yaw known to a few degrees a misread landmark
    # can no longer pull the cloud onto a street seen from another heading (measured:
    # docs/estimation.md, "Tuning history moved from the code")
    use_magnetometer: bool = True
    magnetometer_yaw_std_rad: float = math.radians(5.0)  # von Mises kappa = 1 / std^2 when on

    def __post_init__(self) -> None:
        check_literals(self)
        check_number(self, "camera_range_m", low=0.0, low_open=True)
        check_number(self, "no_building_likelihood", low=0.0, high=1.0, low_open=True)
        check_number(self, "likelihood_exponent", low=0.0, high=1.0, low_open=True)
        check_number(self, "likelihood_floor", low=0.0, high=1.0, high_open=True)
        check_number(self, "outside_free_space_log_likelihood")
        check_number(self, "near_miss_deg", low=0.0, high=30.0)
        check_number(self, "near_miss_weight", low=0.0, high=1.0)
        check_number(self, "magnetometer_yaw_std_rad", low=0.0, low_open=True)


@dataclass(frozen=True)
class RayCastConfig:
    """The first-facade ray cast of eqs (18)-(19) (agent/facade_index.py)."""

    # uniform-grid spatial index over facades, or every facade
    facade_index: FacadeIndexKind = "auto"
    facade_index_min_facades: int = 400  # "auto" uses the grid from this many facades on
    grid_cell_size_m: float | None = None  # None = camera_range_m / 4
    # aot (compiled ahead) | numba (JIT) | numpy (the plain twin): same answers; also the backend
    # of KLD-sampling's sizing (agent/resampling_kernels.py)
    backend: RayCastBackend = "aot"

    def __post_init__(self) -> None:
        check_literals(self)
        check_number(self, "facade_index_min_facades", low=0, integer=True)
        check_number(self, "grid_cell_size_m", low=0.0, low_open=True, optional=True)


@dataclass(frozen=True)
class ResamplingConfig:
    """When and how many (agent/resampling.py): ESS trigger, systematic resampling, KLD-sampling."""

    ess_fraction: float = 0.5  # resample when N_eff < fraction * N
    # KLD-sampling (Fox 2003) when kld_max_factor > 1: the global start uses kld_max_factor *
    # n_particles, and every resampling keeps as many as the occupied (x, y, yaw) bins need, within
    # [n_particles, kld_max_factor * n_particles]
    kld_max_factor: float = 10.0  # 1 = fixed size n_particles (no KLD-sampling)
    kld_epsilon: float = 0.05
    kld_z_quantile: float = 2.33  # upper 1 % quantile of the standard normal
    kld_bin_m: float = 2.0
    kld_bin_yaw_rad: float = 0.35

    def __post_init__(self) -> None:
        check_number(self, "ess_fraction", low=0.0, high=1.0)
        check_number(self, "kld_max_factor", low=1.0)
        check_number(self, "kld_epsilon", low=0.0, low_open=True)
        check_number(self, "kld_z_quantile")
        check_number(self, "kld_bin_m", low=0.0, low_open=True)
        check_number(self, "kld_bin_yaw_rad", low=0.0, low_open=True)


@dataclass(frozen=True)
class RougheningConfig:
    """Jitter added to resampled particles (against sample impoverishment), agent/resampling.py."""

    position_std_m: float = 0.2
    yaw_std_rad: float = 0.02

    def __post_init__(self) -> None:
        check_number(self, "position_std_m", low=0.0)
        check_number(self, "yaw_std_rad", low=0.0)


@dataclass(frozen=True)
class InjectionConfig:
    """Augmented MCL (Thrun et al., as nav2_amcl): random-particle injection, agent/injection.py;
    gentle by default (see agent/particle_filter.py)."""

    alpha_slow: float = 0.001
    alpha_fast: float = 0.05
    # at most this fraction of particles replaced per resampling; 0 = off
    max_fraction: float = 0.05
    min_score: float = 1.0  # smoothed likelihood / random-pose likelihood below this -> inject
    reference_poses: int = 256  # free-space poses that give the "random guess" likelihood scale
    # a view the (calibrated) vector reads as "none" neither moves w_slow / w_fast nor injects: on
    # a real map most views show no landmark, and a long stretch of them looked like a divergence
    # (w_fast fell to the none views' score while w_slow kept the landmark views'): Helsinki,
    # oracle, tuning seed 1, 100 "none" steps of 5 % uniform particles per resampling, then a
    # 700 m jump of every robot (docs/real-maps.md)
    skip_none_views: bool = True

    def __post_init__(self) -> None:
        check_number(self, "alpha_slow", low=0.0, high=1.0)
        check_number(self, "alpha_fast", low=0.0, high=1.0)
        check_number(self, "max_fraction", low=0.0, high=1.0)
        check_number(self, "min_score", low=0.0)
        check_number(self, "reference_poses", low=0, integer=True)


@dataclass(frozen=True)
class LandmarkInjectionConfig:
    """Landmark-conditioned sensor resetting (agent/landmark_injection.py): when the vector names a
    landmark the cloud does not explain, some particles are re-drawn where that landmark is on the
    camera axis."""

    max_fraction: float = 0.1  # at most this share of the particles per resampling; 0 = off
    # the (calibrated) fused vector names landmark l when p_l >= this
    min_probability: float = 0.5
    # reset only while the cloud's weight on poses that see l is below this (scaled down to it)
    support_mass: float = 0.05
    min_distance_m: float = 1.0  # drawn poses are this far at least from the facade they face

    def __post_init__(self) -> None:
        check_number(self, "max_fraction", low=0.0, high=1.0)
        check_number(self, "min_probability", low=0.0, high=1.0, low_open=True)
        check_number(self, "support_mass", low=0.0, high=1.0, low_open=True)
        check_number(self, "min_distance_m", low=0.0)


@dataclass(frozen=True)
class EstimatorConfig:
    """The pose estimate (agent/estimators.py): "cluster" = weighted mean of the dominant mode (a
    deviation from eq 21), "mean" = eq (21)."""

    kind: EstimatorKind = "cluster"
    cluster_cell_m: float = 2.0  # grid cell that seeds the dominant mode (3 x 3 cells window)
    cluster_radius_m: float = 4.0  # mean-shift radius of the dominant mode

    def __post_init__(self) -> None:
        check_literals(self)
        check_number(self, "cluster_cell_m", low=0.0, low_open=True)
        check_number(self, "cluster_radius_m", low=0.0, low_open=True)


@dataclass(frozen=True)
class FilterConfig:
    """The particle filter (agent/particle_filter.py), one nested config per part."""

    # (minimum) number of particles; >= 1: every part is exact for any N (a hand-built test uses 2),
    # and how many a good estimate needs is a question of tuning, not of validity
    n_particles: int = 2000
    motion: MotionConfig = field(default_factory=MotionConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    ray_cast: RayCastConfig = field(default_factory=RayCastConfig)
    resampling: ResamplingConfig = field(default_factory=ResamplingConfig)
    roughening: RougheningConfig = field(default_factory=RougheningConfig)
    injection: InjectionConfig = field(default_factory=InjectionConfig)
    landmark_injection: LandmarkInjectionConfig = field(default_factory=LandmarkInjectionConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        check_number(self, "n_particles", low=1, integer=True)
        check_nested(self)


@dataclass(frozen=True)
class CooperationConfig:
    """Fusion mode "coop": the communication graph as a measurement (agent/cooperation.py)."""

    # a message from robot j at hops r means |x_i - x_j| <= r * comm_range; entries farther than
    # this are unused
    max_hops: int = 2
    # p(in range | x) = Phi((r * rho - |x - mu_j|) / s), s^2 = (largest variance of j's summary) +
    # softness^2
    range_softness_m: float = 1.0
    # a summary is used only if its confidence is at least min_confidence and its largest std at
    # most max_belief_std_m
    min_confidence: float = 0.5
    max_belief_std_m: float = 4.0
    # robust mixture: p = (1 - a) + a * p(in range | x), with
    # a = (1 - outlier_probability) * confidence_j
    outlier_probability: float = 0.1
    # the same neighbour's summary every step is far from independent evidence: the range term's
    # log-likelihood is multiplied by likelihood_exponent while global or lost, and by
    # tracking_likelihood_exponent while tracking, where a full-strength term would chain the
    # neighbours' small biases along the row (measured: docs/estimation.md, "Tuning history moved
    # from the code")
    likelihood_exponent: float = 0.5
    tracking_likelihood_exponent: float = 0.05
    # a summary that reached me over 2 or more hops also says "j is not within rho of me" (no
    # direct link)
    out_of_range: bool = True

    def __post_init__(self) -> None:
        check_number(self, "max_hops", low=1, integer=True)
        check_number(self, "range_softness_m", low=0.0, low_open=True)
        check_number(self, "min_confidence", low=0.0, high=1.0)
        check_number(self, "max_belief_std_m", low=0.0, low_open=True)
        check_number(self, "outlier_probability", low=0.0, high=1.0)
        check_number(self, "likelihood_exponent", low=0.0)
        check_number(self, "tracking_likelihood_exponent", low=0.0)


@dataclass(frozen=True)
class RecoveryConfig:
    """Status global|tracking|lost and re-localization (agent/recovery.py); on in fusion mode
    "coop"."""

    enabled: bool = True
    # view score: EMA of the tempered log(mean likelihood of the cloud / mean likelihood of random
    # free poses)
    view_score_alpha: float = 0.05
    lost_view_score: float = -0.05  # view score below this for lost_after_steps steps -> lost
    lost_after_steps: int = 30
    # a confident neighbour summary with P(my estimate within its range) below
    # conflict_probability is a conflict
    conflict_probability: float = 0.01
    conflict_after_steps: int = 10  # conflicts (and no support) this many steps in a row -> lost
    # tracking: dominant-cluster mass >= tracking_mass and largest position std <= tracking_std_m
    tracking_mass: float = 0.8
    tracking_std_m: float = 3.0
    # while global or lost: this fraction of particles per step re-drawn around confident
    # neighbours' summaries (disk of the range), and global_fraction of them uniformly in free space
    # (lost only)
    neighbour_sample_fraction: float = 0.1
    global_sample_fraction: float = 0.05
    # re-drawn particles face the measured yaw +- this (magnetometer)
    sample_yaw_std_rad: float = 0.3
    # added to the x and y variances of the reported covariance [m^2] (model error of the map and
    # the classifier), in the estimate and the summary, so that the 99 % ellipse holds the truth
    # (measured: docs/estimation.md, "Tuning history moved from the code")
    covariance_floor_m2: float = 2.0
    # a robot's first update (a start, or a restart into a running swarm): when confident
    # neighbours one hop away sent summaries, the cloud starts in their range disks instead of
    # the whole map (agent.recovery.RecoveryMonitor.start_xy); global otherwise
    start_from_neighbours: bool = True

    def __post_init__(self) -> None:
        check_number(self, "view_score_alpha", low=0.0, high=1.0, low_open=True)
        check_number(self, "lost_view_score")
        check_number(self, "lost_after_steps", low=1, integer=True)
        check_number(self, "conflict_after_steps", low=1, integer=True)
        for name in (
            "neighbour_sample_fraction",
            "global_sample_fraction",
            "tracking_mass",
            "conflict_probability",
        ):
            check_number(self, name, low=0.0, high=1.0)
        check_number(self, "tracking_std_m", low=0.0, low_open=True)
        check_number(self, "sample_yaw_std_rad", low=0.0)
        check_number(self, "covariance_floor_m2", low=0.0)


StartKind = Literal["global", "pose", "region"]
PoseSource = Literal["given", "formation"]


@dataclass(frozen=True)
class StartConfig:
    """What a robot knows at the start (agent/start.py), as AMCL's initial pose. The filter starts
    from it; the robots never see the truth, only what the user states here."""

    # "global": uniform over the map's free space (no knowledge, the default); "pose": a Gaussian
    # about an initial pose; "region": uniform over the free space of a box or polygon
    kind: StartKind = "global"
    # kind "pose": "given" = `pose` (every robot: the user's estimate of the formation) or `poses`
    # (one per robot id); "formation" = the world config's formation start (the route point the
    # start is drawn at, facing along the route: what a user who placed the formation there would
    # state), worked out per run from (world config, seed) by deploy.run_setup.resolve_start
    pose_source: PoseSource = "given"
    pose: tuple[float, float, float] | None = None  # x [m], y [m], yaw [rad]
    poses: tuple[tuple[float, float, float], ...] = ()  # robot i's own, overrides `pose`
    # kind "pose": standard deviations of the user's pose (x and y alike [m], yaw [rad])
    sigma_xy_m: float = 10.0
    sigma_yaw_rad: float = 0.2
    # kind "region": (xmin, ymin, xmax, ymax) or a polygon x0, y0, x1, y1, ... (>= 3 vertices) [m]
    region: tuple[float, ...] = ()

    KINDS = get_args(StartKind)

    def __post_init__(self) -> None:
        check_literals(self)
        # > 0: a zero spread would put every particle on one pose; upper bounds: a spread wider
        # than any map (or than a full turn) is no initial pose but a typo for a global start
        check_number(self, "sigma_xy_m", low=0.0, high=1e5, low_open=True)
        check_number(self, "sigma_yaw_rad", low=0.0, high=math.pi, low_open=True)
        if (
            self.kind == "pose"
            and self.pose_source == "given"
            and self.pose is None
            and not self.poses
        ):
            raise ValueError("StartConfig.kind 'pose' needs a pose (or poses, one per robot)")
        if self.kind == "region" and not (
            len(self.region) == 4 or (len(self.region) >= 6 and len(self.region) % 2 == 0)
        ):
            raise ValueError(
                "StartConfig.region must be xmin,ymin,xmax,ymax or a polygon x0,y0,x1,y1,x2,y2,... "
                f"(>= 3 vertices); got {len(self.region)} numbers"
            )
        if len(self.region) == 4 and not (
            self.region[0] < self.region[2] and self.region[1] < self.region[3]
        ):
            raise ValueError(
                f"StartConfig.region {list(self.region)} must have xmin < xmax and ymin < ymax"
            )


@dataclass(frozen=True)
class AgentConfig:
    fusion: FusionConfig = field(default_factory=FusionConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    cooperation: CooperationConfig = field(default_factory=CooperationConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    start: StartConfig = field(default_factory=StartConfig)
    torch_threads: int = 1
    # distributed only: a neighbour silent this long counts as done
    gossip_round_timeout_s: float = 0.5
    # the gossip's horizon H [hops] (agent/gossip.py): a robot hears the robots within H hops and
    # sends at most H messages per step, whatever the swarm's size; None = the whole connected
    # component (the paper). What a horizon of 2 costs and saves: docs/deploy.md, estimation.md
    gossip_max_hops: int | None = None

    def __post_init__(self) -> None:
        check_nested(self)
        check_number(self, "torch_threads", low=1, integer=True)
        check_number(self, "gossip_round_timeout_s", low=0.0, low_open=True)
        check_number(self, "gossip_max_hops", low=1, integer=True, optional=True)
