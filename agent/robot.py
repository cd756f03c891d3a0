"""The per-robot pipeline shared by the in-process simulation and the distributed (Zenoh) agent.

state = pipeline.begin_step(observation)   # classify, time update (eq 17), open the gossip (eq 3)
... drive `state` (run_lockstep_gossip in-process, or messages over the network) ...
estimate = pipeline.finish_step(state)     # fuse (eqs 12-16), measurement update (18-20), eq (21)

pipeline.skip_step(observation)            # instead, for a frame the robot is too late to look at
                                           # (realtime, behind): eq (17) and the magnetometer only
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from agent.config import AgentConfig, FusionConfig, MeasurementConfig
from agent.cooperation import (
    BeliefSummary,
    CommunicationRangeTerm,
    range_measurement,
    usable_neighbours,
)
from agent.fusion import calibrated_fusion, fuse, fused_owners
from agent.gossip import GossipEntry, GossipState, check_gossip_limits
from agent.particle_filter import ParticleFilter
from agent.recovery import RecoveryMonitor
from agent.start import StartPrior
from agent.validation import (
    InvalidInput,
    check_finite_scalar,
    check_index,
    check_probability_vector,
    check_robot_id,
    check_yaw,
)
from world.checks import MAX_BELIEF_VARIANCE_M2
from world.city_map import CityMap
from world.geometry import wrap_angle

# an own summary wider than this is sent scaled down to it, as not confident (_belief_summary);
# below the limit receivers reject (world.checks.MAX_BELIEF_VARIANCE_M2) by a safe margin
_OWN_VARIANCE_CAP_M2 = 0.5 * MAX_BELIEF_VARIANCE_M2


def applied_view_calibration(classifier, measurement: MeasurementConfig):
    """The classifier's view calibration as a robot applies it: the card's with
    measurement.view_calibration = "card", else None (the CNN's vector as it is)."""
    return classifier.view_calibration if measurement.view_calibration == "card" else None


@dataclass(frozen=True)
class Estimate:
    """One robot's output at step k (what the recorder stores; no ground truth)."""

    robot_id: int
    step: int
    pose: np.ndarray  # (3,) x [m], y [m], yaw [rad]
    covariance: np.ndarray  # (3, 3)
    fused_probs: np.ndarray  # p(O^i | Z_Phi)
    own_probs: np.ndarray  # p(z_i | O^i)
    fused_owners: tuple[
        int, ...
    ]  # sorted ids whose gossip entries were used: vectors fused or, in mode "coop",
    # vectors and/or belief summaries ("single": own; "oracle": none)
    status: str = "tracking"  # global | tracking | lost (agent/recovery.py)


class RobotPipeline:
    """Classifier -> gossip state -> WNBC -> particle filter, for robot `robot_id`."""

    def __init__(
        self,
        robot_id: int,
        city: CityMap,
        agent_config: AgentConfig,
        classifier,
        seed: int,
        time_step_s: float,
        comm_range_m: float,
        swarm_size: int | None = None,
    ) -> None:
        """`swarm_size`: the number of robots (ids 0 .. n - 1), known from the deployment's
        config: the gossip then ends a round sooner once every robot is heard (agent/gossip.py);
        None = not known."""
        if not hasattr(classifier, "predict") or not hasattr(classifier, "n_classes"):
            raise TypeError("classifier must have .predict(image) and .n_classes")
        if classifier.n_classes not in (city.n_landmarks, city.n_landmarks + 1):
            raise ValueError(
                f"classifier has {classifier.n_classes} classes; map {city.name!r} has "
                f"{city.n_landmarks} landmarks (expected m or m+1 with 'none')"
            )
        if not time_step_s > 0:
            raise ValueError(f"time_step_s must be > 0, got {time_step_s}")
        self.robot_id = check_robot_id(robot_id, name="robot_id")
        check_gossip_limits(self.robot_id, agent_config.gossip_max_hops, swarm_size)  # at start
        self.swarm_size = swarm_size
        self.city = city
        self.config = agent_config
        self.classifier = classifier
        self.time_step_s = float(time_step_s)
        fusion = agent_config.fusion
        self.comm_range_m = float(
            fusion.comm_range_m if fusion.comm_range_m is not None else comm_range_m
        )
        self.mean_building_size_m = float(
            fusion.mean_building_size_m
            if fusion.mean_building_size_m is not None
            else city.mean_building_size_m
        )
        rng = np.random.default_rng(np.random.SeedSequence([seed, 1, self.robot_id]))
        # the classifier's view calibration (None: a classifier without one, or "off"): the own
        # vector becomes the posterior q under the robots' own class shares pi, the fusion takes
        # others' vectors as likelihoods q / pi, and the filter divides the fused posterior by pi
        self.view_calibration = applied_view_calibration(
            classifier, agent_config.filter.measurement
        )
        self.class_log_prior = (
            None if self.view_calibration is None else self.view_calibration.log_prior
        )
        # the fusion as run: the card's fusion calibration (agent.fusion.calibrated_fusion)
        self.fusion = calibrated_fusion(fusion, classifier.fusion_calibration)
        self.cooperative = fusion.mode in FusionConfig.COOPERATIVE_MODES
        # measurement terms: landmark (eqs 18-20), the range term in mode "coop", the magnetometer
        range_terms = (
            (CommunicationRangeTerm(self.comm_range_m, agent_config.cooperation),)
            if self.cooperative
            else ()
        )
        filter_config = agent_config.filter
        if fusion.mode == "oracle":
            # true labels follow the axis rule exactly: the CNN's near-miss model does not apply
            filter_config = replace(
                filter_config,
                measurement=replace(filter_config.measurement, near_miss_deg=0.0),
            )
        self.filter = ParticleFilter.from_config(
            city,
            filter_config,
            rng,
            None if self.class_log_prior is None else -self.class_log_prior,
            extra_terms=range_terms,
        )
        # what the robot knows at the start (agent/start.py): global unless the user said more
        self.start = StartPrior(agent_config.start, self.robot_id)
        self.drops: Counter[str] = Counter()
        self.relocalize(self.start)

    def begin_step(self, observation) -> GossipState:
        """Validate, classify, predict with odometry, and open this step's gossip."""
        try:
            step, yaw, v, eta, neighbours = self._check_observation(observation)
            own_probs = check_probability_vector(
                self.classifier.predict(observation.image),
                expected_length=self.classifier.n_classes,
                name="classifier output",
            )
            if self.view_calibration is not None:
                own_probs = self.view_calibration.posterior(own_probs)
        except InvalidInput as error:
            self.drops[error.reason] += 1
            raise
        dt_s = self._predict_to(step, v, eta)
        self._open = {step: (own_probs, yaw)}
        belief = self._belief_summary(v, eta, dt_s) if self.cooperative else None
        return GossipState(
            self.robot_id,
            step,
            own_probs,
            yaw,
            neighbours,
            belief,
            self.city.bounds,
            max_hops=self.config.gossip_max_hops,
            swarm_size=self.swarm_size,
        )

    def skip_step(self, observation) -> None:
        """A frame the robot is too late to look at (realtime, behind the world): its motion still
        counts. The time update of eq (17) with the frame's odometry, and its yaw as the one
        measurement of an update (the magnetometer term, when on); the last estimate is
        dead-reckoned along (the next belief summary starts from there). No camera, classifier,
        gossip, landmark update or estimate. Raises InvalidInput (counted) on a bad frame."""
        try:
            step, yaw, v, eta, _ = self._check_observation(observation)
        except InvalidInput as error:
            self.drops[error.reason] += 1
            raise
        dt_s = self._predict_to(step, v, eta)
        self.filter.update({"magnetometer": yaw})
        if self._last_estimate is not None:
            pose = self._dead_reckoned(v, eta, dt_s)
            pose[2] = wrap_angle(pose[2])
            self._last_estimate = (pose, self._last_estimate[1])
        self._open = {}

    @property
    def last_step(self) -> int | None:
        """The last step whose frame moved the filter (begun or skipped); None before the first."""
        return self._last_step

    def relocalize(self, start: StartPrior | None = None) -> None:
        """Start from the first cloud of ``start`` (what the robot knows at the start; None: a
        global cloud, status "global"): at the first step, and for a robot that cannot know how
        it moved meanwhile (frames it never received), which starts globally since its start
        knowledge no longer holds. Its first update then starts from its confident neighbours'
        summaries where agent.recovery allows."""
        if start is None:
            self.filter.initialize_global()
        else:
            self.filter.initialize(start)
        self.monitor = RecoveryMonitor(
            self.config.recovery, self.config.cooperation, self.comm_range_m
        )
        # pose (3,), covariance (3, 3)
        self._last_estimate: tuple[np.ndarray, np.ndarray] | None = None
        self._last_step: int | None = None
        self._first_update = True  # agent.recovery: a first cloud from the neighbours
        self._open: dict[int, tuple[np.ndarray, float]] = {}  # step -> (own probs, yaw)

    def _predict_to(self, step: int, v: float, eta: float) -> float:
        """Move the particles from the last step to ``step`` with its odometry; returns dt [s]."""
        dt_s = 0.0 if self._last_step is None else (step - self._last_step) * self.time_step_s
        if self._last_step is not None:
            self.filter.predict(v, eta, dt_s)  # eq (17)
        self._last_step = step
        return dt_s

    def _dead_reckoned(self, v: float, eta: float, dt_s: float) -> np.ndarray:
        """The last estimate's pose moved by the odometry (eq 1, noiseless), inside the map."""
        pose, _ = self._last_estimate
        yaw = pose[2] + eta * dt_s
        position = pose[:2] + v * dt_s * np.array([np.cos(yaw), np.sin(yaw)])
        xmin, ymin, xmax, ymax = self.city.bounds
        position = np.clip(position, [xmin, ymin], [xmax, ymax])
        return np.array([position[0], position[1], yaw])

    def _belief_summary(self, v: float, eta: float, dt_s: float) -> BeliefSummary | None:
        """The last estimate moved by the odometry (eq 1, noiseless), its xy covariance, the
        confidence."""
        if self._last_estimate is None:
            return None
        position = self._dead_reckoned(v, eta, dt_s)[:2]
        _, covariance = self._last_estimate
        xy = covariance[:2, :2]
        xy = 0.5 * (xy + xy.T)
        confidence = self.monitor.confidence
        largest = max(float(xy[0, 0]), float(xy[1, 1]))
        if largest > _OWN_VARIANCE_CAP_M2:
            # a wide or multi-modal cloud (a global start on a big map) is a normal state, not an
            # error: its summary says "nowhere in particular" (variances scaled down to the cap,
            # still positive semi-definite) and is not confident, so no neighbour uses it
            xy = xy * (_OWN_VARIANCE_CAP_M2 / largest)
            confidence = 0.0
        return BeliefSummary(position, xy, confidence)

    def _check_observation(self, observation):
        try:
            robot_id, step = observation.robot_id, observation.step
            image, neighbours = observation.image, observation.neighbours
            yaw_raw, v_raw, eta_raw = (
                observation.yaw_rad,
                observation.odometry_v_mps,
                observation.odometry_eta_radps,
            )
        except AttributeError as error:
            raise InvalidInput("bad_observation", f"observation lacks a field: {error}") from None
        if robot_id != self.robot_id:
            raise InvalidInput(
                "wrong_robot", f"observation for robot {robot_id} given to robot {self.robot_id}"
            )
        step = check_index(step, name="observation step", reason="bad_observation")
        if self._last_step is not None and step <= self._last_step:
            raise InvalidInput(
                "stale_step", f"robot {self.robot_id}: step {step} after step {self._last_step}"
            )
        if image is None or not hasattr(image, "shape"):
            raise InvalidInput("bad_observation", "observation image is not an array")
        yaw = check_yaw(yaw_raw, name="observation yaw_rad")
        v = check_finite_scalar(v_raw, name="odometry_v_mps", reason="bad_odometry")
        eta = check_finite_scalar(eta_raw, name="odometry_eta_radps", reason="bad_odometry")
        try:
            neighbour_ids = tuple(int(j) for j in neighbours if int(j) != self.robot_id)
        except (TypeError, ValueError):
            raise InvalidInput(
                "bad_observation", f"neighbours must be robot ids, got {neighbours!r}"
            ) from None
        return step, yaw, v, eta, neighbour_ids

    def finish_step(self, state: GossipState, oracle_label: int | None = None) -> Estimate:
        """Fuse the gossiped entries (bad ones dropped and counted; eqs 12-16), update the filter
        with this step's measurements (eqs 18-20, magnetometer, range), estimate (eq 21), observe
        the status (agent/recovery.py)."""
        if state.robot_id != self.robot_id or state.step not in self._open:
            raise ValueError(
                f"robot {self.robot_id}: gossip state of robot {state.robot_id} step {state.step} "
                f"does not belong to the open step {sorted(self._open)}"
            )
        own_probs, yaw = self._open.pop(state.step)
        for reason, count in state.drops.items():
            self.drops[f"gossip_{reason}"] += count
        own = GossipEntry(self.robot_id, 0, yaw, own_probs)
        # GossipState checked every entry it took in (ids, hops, yaw, vector length, belief on the
        # map): nothing to re-check here
        others = [e for e in state.known_entries() if e.owner != self.robot_id]
        fused = fuse(
            own,
            others,
            self.fusion,
            self.comm_range_m,
            self.mean_building_size_m,
            oracle_label=oracle_label,
            n_landmarks=self.city.n_landmarks,
            class_log_prior=self.class_log_prior,
        )
        coop = self.config.cooperation
        # confident summaries; the range term also uses those from beyond max_hops ("not within rho
        # of me", out_of_range), the status and the re-draws only those within max_hops
        ranged = (
            usable_neighbours(others, coop, any_hops=coop.out_of_range) if self.cooperative else []
        )
        neighbours = [n for n in ranged if n.hops <= coop.max_hops]
        if self._first_update:
            self._first_update = False
            self._start_from_neighbours(neighbours)
        status = self.monitor.status
        measurements = {
            "landmark": fused,
            "magnetometer": yaw,
            "range": range_measurement(ranged, status == "tracking", coop),
        }
        # landmark-conditioned resetting while lost, or while global unless the user gave an
        # initial pose (resets ignore that prior: a misread view would open modes far from where
        # the robot was said to be)
        resetting = status == "lost" or (status == "global" and self.start.kind != "pose")
        self.filter.update(measurements, resetting=resetting)  # eqs (18)-(20) + the other terms
        pose, covariance = self.filter.estimate()  # eq (21)
        covariance = self.monitor.reported_covariance(covariance)
        status = self._observe(pose, covariance, neighbours, yaw)
        self._last_estimate = (pose, covariance)
        owners = fused_owners(self.robot_id, others, self.fusion.mode)
        return Estimate(
            self.robot_id, state.step, pose, covariance, fused, own_probs, owners, status
        )

    def _start_from_neighbours(self, neighbours) -> None:
        """First update (a start or a restart): the cloud in the confident direct neighbours'
        range disks when there are any (agent.recovery), else the global start stays."""
        recovery = self.config.recovery
        if not (self.cooperative and recovery.enabled and recovery.start_from_neighbours):
            return
        if not any(n.hops == 1 for n in neighbours):
            return
        rng = self.filter.rng
        if self.filter.start_from(lambda m: self.monitor.start_xy(neighbours, m, rng)):
            self.monitor.stats["neighbour_starts"] += 1

    def _observe(self, pose: np.ndarray, covariance: np.ndarray, neighbours, yaw: float) -> str:
        """Status from the recovery monitor; in mode "coop" also re-draw particles while global /
        lost."""
        mass = self.filter.mass_near(pose, self.config.filter.estimator.cluster_radius_m)
        largest_std_m = float(np.sqrt(max(np.linalg.eigvalsh(covariance[:2, :2])[-1], 0.0)))
        status = self.monitor.observe(
            self.filter.last_view_log_ratio,
            mass,
            largest_std_m,
            pose[:2],
            covariance[:2, :2],
            neighbours,
        )
        if self.cooperative and self.config.recovery.enabled and status != "tracking":
            poses, _ = self.monitor.redraw_poses(
                neighbours,
                len(self.filter.particles),
                yaw,
                self.filter.rng,
                self.filter.sample_free_poses,
            )
            if len(poses):
                self.filter.insert_poses(poses)
        return status
