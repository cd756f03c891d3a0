"""RobotPipeline: per-step contract, drop counting, seeds, and a closed-loop sanity run."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import pytest

from agent.classifier.calibration import ViewCalibration
from agent.config import (
    AgentConfig,
    FilterConfig,
    FusionConfig,
    InjectionConfig,
    MeasurementConfig,
    MotionConfig,
    ResamplingConfig,
)
from agent.gossip import run_lockstep_gossip
from agent.measurement_model import FacadeMeasurementModel
from agent.robot import RobotPipeline
from agent.validation import InvalidInput
from deploy.bench.synthetic_city import city_from_footprints, square
from world.geometry import wrap_angle


@dataclass(frozen=True)
class FakeObservation:
    robot_id: int
    step: int
    time_s: float
    image: np.ndarray
    odometry_v_mps: float
    odometry_eta_radps: float
    yaw_rad: float
    neighbours: tuple[int, ...]


class PoseOracleClassifier:
    """Fake classifier whose 'image' is the true pose: `hit_prob` on the building the camera
    sees."""

    view_calibration = None  # the vector is taken as it is
    fusion_calibration: ClassVar[dict] = {"neighbour_exponent": 0.1, "fused_exponent": 1.0}

    def __init__(self, city, hit_prob=0.9):
        self.city = city
        self.n_classes = city.n_landmarks + 1
        self.hit_prob = hit_prob
        self.model = FacadeMeasurementModel(city, MeasurementConfig())

    def predict(self, image):
        label = int(self.model.expected_building(np.asarray(image, dtype=float)[None, :])[0])
        probs = np.full(self.n_classes, (1.0 - self.hit_prob) / (self.n_classes - 1))
        probs[label] = self.hit_prob  # -1 -> "none" (last)
        return probs


@pytest.fixture(scope="module")
def block_city():
    """Four 10 m buildings around a crossroads, streets 14 m wide, outer ring to +-30 m."""
    return city_from_footprints(
        "block",
        [square(12, 12, 5), square(-12, 12, 5), square(-12, -12, 5), square(12, -12, 5)],
        (-30.0, -30.0, 30.0, 30.0),
    )


def pipeline(city, robot_id=0, seed=3, n_particles=1500, mode="wnbc", **filter_parts):
    config = AgentConfig(
        fusion=FusionConfig(mode=mode), filter=FilterConfig(n_particles=n_particles, **filter_parts)
    )
    return RobotPipeline(robot_id, city, config, PoseOracleClassifier(city), seed, 0.5, 6.0)


def observation(robot_id, step, pose, v=0.0, eta=0.0, neighbours=()):
    return FakeObservation(
        robot_id,
        step,
        0.5 * step,
        np.asarray(pose, float),
        v,
        eta,
        float(pose[2]),
        tuple(neighbours),
    )


def test_one_step_with_three_robots_fuses_component(block_city):
    robots = {i: pipeline(block_city, i) for i in range(3)}
    poses = {0: (0.0, 0.0, 0.0), 1: (0.0, 2.0, 0.0), 2: (0.0, 4.0, 0.0)}
    links = {0: (1,), 1: (0, 2), 2: (1,)}
    states = {
        i: robots[i].begin_step(observation(i, 0, poses[i], neighbours=links[i])) for i in robots
    }
    run_lockstep_gossip(states)
    estimates = {i: robots[i].finish_step(states[i]) for i in robots}
    assert estimates[0].fused_owners == (0, 1, 2)
    assert estimates[0].pose.shape == (3,) and estimates[0].covariance.shape == (3, 3)
    assert estimates[0].fused_probs.sum() == pytest.approx(1.0)
    # looking down the street: none
    assert np.argmax(estimates[0].own_probs) == block_city.n_landmarks


def test_same_seed_same_estimates_different_robot_different(block_city):
    def run(robot_id, seed):
        robot = pipeline(block_city, robot_id, seed, n_particles=300)
        state = robot.begin_step(observation(robot_id, 0, (0.0, 0.0, 0.7)))
        run_lockstep_gossip({robot_id: state})
        return robot.finish_step(state).pose

    assert np.array_equal(run(1, 9), run(1, 9))
    assert not np.array_equal(run(1, 9), run(2, 9))


def test_bad_observations_rejected_and_counted(block_city):
    robot = pipeline(block_city, 0, n_particles=200)
    with pytest.raises(InvalidInput, match="robot 1"):
        robot.begin_step(observation(1, 0, (0.0, 0.0, 0.0)))
    with pytest.raises(InvalidInput, match="yaw"):
        robot.begin_step(replace(observation(0, 0, (0.0, 0.0, 0.0)), yaw_rad=float("nan")))
    with pytest.raises(InvalidInput, match="odometry"):
        robot.begin_step(replace(observation(0, 0, (0.0, 0.0, 0.0)), odometry_v_mps=float("inf")))
    robot.begin_step(observation(0, 4, (0.0, 0.0, 0.0)))
    with pytest.raises(InvalidInput, match="step"):
        robot.begin_step(observation(0, 4, (0.0, 0.0, 0.0)))
    assert robot.drops == {"wrong_robot": 1, "bad_yaw": 1, "bad_odometry": 1, "stale_step": 1}


def test_bad_classifier_output_rejected(block_city):
    robot = pipeline(block_city, 0, n_particles=200)
    robot.classifier.predict = lambda image: np.full(robot.classifier.n_classes, np.nan)
    with pytest.raises(InvalidInput, match="classifier output"):
        robot.begin_step(observation(0, 0, (0.0, 0.0, 0.0)))
    assert robot.drops["bad_probs"] == 1


def drive_loop(city, robot, n_steps, rng, dt=0.5, speed=1.2):
    """Truth drives a square loop around the block (|x|,|y| = 22 m) with a heading sweep; returns
    errors."""
    corners = np.array([[22.0, -22.0], [22.0, 22.0], [-22.0, 22.0], [-22.0, -22.0]])
    pose = np.array([-22.0, -22.0, 0.0])
    target, errors = 0, []
    for step in range(n_steps):
        if np.hypot(*(corners[target] - pose[:2])) < 2.0:
            target = (target + 1) % 4
        bearing = math.atan2(*(corners[target] - pose[:2])[::-1])
        desired = bearing + 1.0 * math.sin(0.6 * step)  # sweep the camera over the facades
        eta = float(np.clip(wrap_angle(desired - pose[2]) / dt, -2.0, 2.0))
        if step:
            yaw_next = pose[2] + dt * eta  # eq (1), no noise on the truth
            mid = 0.5 * (yaw_next + pose[2])
            pose = np.array(
                [
                    pose[0] + dt * speed * math.cos(mid),
                    pose[1] + dt * speed * math.sin(mid),
                    wrap_angle(yaw_next),
                ]
            )
        odometry_v, odometry_eta = speed + rng.normal(0, 0.05), eta + rng.normal(0, 0.03)
        state = robot.begin_step(observation(0, step, pose, odometry_v, odometry_eta))
        run_lockstep_gossip({0: state})
        estimate = robot.finish_step(state)
        errors.append(float(np.hypot(*(estimate.pose[:2] - pose[:2]))))
    return np.array(errors)


@pytest.mark.parametrize("magnetometer", [False, True])
def test_closed_loop_error_shrinks(block_city, magnetometer):
    measurement = MeasurementConfig(use_magnetometer=magnetometer)
    robot = pipeline(block_city, 0, seed=11, n_particles=1500, measurement=measurement)
    errors = drive_loop(block_city, robot, 160, np.random.default_rng(4))
    if not magnetometer:  # starts lost (global initialisation; yaw unknown in the symmetric block)
        assert errors[:5].mean() > 5.0
    assert np.median(errors[-40:]) < 3.0
    assert errors[-40:].max() < 8.0


def test_recovers_from_a_filter_collapsed_on_a_wrong_place(block_city):
    # augmented-MCL injection is turned on here (FilterConfig.injection.max_fraction), with the
    # untempered likelihood (eq 20 as printed): tempering (the default 0.3) slows this recovery down
    robot = pipeline(
        block_city,
        0,
        seed=2,
        n_particles=1500,
        injection=InjectionConfig(max_fraction=0.1),
        measurement=MeasurementConfig(likelihood_exponent=1.0),
    )
    robot.classifier.hit_prob = 0.6  # a mediocre classifier
    robot.filter.particles[:] = [20.0, 0.0, 1.0]  # every particle at one wrong pose
    errors = drive_loop(block_city, robot, 220, np.random.default_rng(2))
    assert errors[0] > 30.0
    assert np.median(errors[-50:]) < 3.0
    assert robot.filter.stats["injected"] > 0


def test_view_calibration_from_the_classifier_unless_off(block_city):
    """measurement.view_calibration "card" takes the classifier's view calibration: the own
    vector becomes q = softmax(log p + b) and the measurement model divides by the class shares
    pi (weights 1 / pi); "off" (the paper) and a classifier without one give the vector as it is."""
    classifier = PoseOracleClassifier(block_city)
    shares = np.linspace(1.0, 3.0, classifier.n_classes)
    offsets = np.linspace(-1.0, 1.0, classifier.n_classes)
    classifier.view_calibration = ViewCalibration(offsets, shares)
    for setting in ("card", "off"):
        config = AgentConfig(
            filter=FilterConfig(
                n_particles=200, measurement=MeasurementConfig(view_calibration=setting)
            )
        )
        robot = RobotPipeline(0, block_city, config, classifier, 3, 0.5, 6.0)
        got = robot.filter.measurement_model.class_weights
        if setting == "off":
            assert got is None and robot.view_calibration is None
        else:
            assert robot.view_calibration is classifier.view_calibration
            log_w = -np.log(shares / shares.sum())
            assert np.log(got) - np.log(got).mean() == pytest.approx(log_w - log_w.mean())
            p = np.full(classifier.n_classes, 1.0 / classifier.n_classes)
            q = robot.view_calibration.posterior(p)
            assert q == pytest.approx(np.exp(offsets) / np.exp(offsets).sum())
    plain = RobotPipeline(
        0, block_city, AgentConfig(), PoseOracleClassifier(block_city), 3, 0.5, 6.0
    )
    assert plain.filter.measurement_model.class_weights is None
    with pytest.raises(ValueError, match="view_calibration"):
        MeasurementConfig(view_calibration="confusion")


# ---- skipped frames (realtime, behind the world): their motion still counts ---------------------
def noiseless_pipeline(city, **parts):
    """A pipeline whose time update is exact: no odometry noise in eq (17)."""
    return pipeline(
        city,
        n_particles=300,
        motion=MotionConfig(odometry_v_std_mps=0.0, odometry_eta_std_radps=0.0),
        **parts,
    )


def test_skipped_frames_apply_their_own_odometry_in_step_order(block_city):
    robot = noiseless_pipeline(block_city, measurement=MeasurementConfig(use_magnetometer=False))
    state = robot.begin_step(observation(0, 0, (0.0, 0.0, 0.0)))
    run_lockstep_gossip({0: state})
    robot.finish_step(state)
    start = robot.filter.particles.copy()
    weights = robot.filter.log_weights.copy()
    odometry = {1: (1.0, 0.4), 2: (0.0, -0.8), 3: (2.0, 0.0), 4: (0.5, 0.2)}  # v [m/s], eta [rad/s]
    for step in (1, 2, 3):
        robot.skip_step(observation(0, step, (0.0, 0.0, 0.0), *odometry[step]))
    assert np.array_equal(robot.filter.log_weights, weights)  # no measurement: weights kept
    robot.begin_step(observation(0, 4, (0.0, 0.0, 0.0), *odometry[4]))
    # by hand: eq (1) step by step (heading rule "new"), dt = 0.5 s each
    expected = start.copy()
    for step in (1, 2, 3, 4):
        v, eta = odometry[step]
        expected[:, 2] = expected[:, 2] + 0.5 * eta
        expected[:, 0] += 0.5 * v * np.cos(expected[:, 2])
        expected[:, 1] += 0.5 * v * np.sin(expected[:, 2])
    expected[:, 2] = wrap_angle(expected[:, 2])
    assert robot.filter.particles == pytest.approx(expected, abs=1e-9)
    # what skipping used to do: the newest odometry over the whole gap (1 m in 2 s, not 1.75 m)
    v, eta = odometry[4]
    yaw = start[:, 2] + 2.0 * eta
    old = start[:, :2] + 2.0 * v * np.column_stack([np.cos(yaw), np.sin(yaw)])
    assert np.hypot(*(robot.filter.particles[:, :2] - old).T).min() > 0.5


def test_skipped_frame_weights_by_the_magnetometer_only(block_city):
    std = 0.1
    robot = noiseless_pipeline(
        block_city,
        measurement=MeasurementConfig(magnetometer_yaw_std_rad=std),
        resampling=ResamplingConfig(kld_max_factor=1.0, ess_fraction=0.0),
    )
    robot.skip_step(observation(0, 0, (0.0, 0.0, 1.0)))  # the first yaw seeds the cloud's yaw
    assert np.mean(robot.filter.particles[:, 2]) == pytest.approx(1.0, abs=0.03)
    assert np.ptp(robot.filter.log_weights) < 1e-9
    robot.skip_step(observation(0, 1, (0.0, 0.0, 1.2)))  # then the von Mises term alone
    offset = robot.filter.particles[:, 2] - 1.2
    by_hand = (np.cos(offset) - 1.0) / std**2
    assert robot.filter.log_weights == pytest.approx(by_hand - np.log(np.exp(by_hand).sum()))
    assert robot.filter.last_view_log_ratio == 0.0  # no landmark term: augmented MCL untouched
    with pytest.raises(InvalidInput, match="step"):
        robot.skip_step(observation(0, 1, (0.0, 0.0, 1.2)))
    with pytest.raises(InvalidInput, match="yaw"):
        robot.skip_step(replace(observation(0, 2, (0.0, 0.0, 0.0)), yaw_rad=float("inf")))
    assert robot.drops == {"stale_step": 1, "bad_yaw": 1}


def test_belief_summary_after_skipped_frames_is_dead_reckoned_through_them(block_city):
    robot = noiseless_pipeline(block_city, measurement=MeasurementConfig(use_magnetometer=False))
    robot.cooperative = True  # belief summaries, as in fusion mode "coop"
    state = robot.begin_step(observation(0, 0, (0.0, 0.0, 0.0)))
    run_lockstep_gossip({0: state})
    pose = robot.finish_step(state).pose
    robot.skip_step(observation(0, 1, (0.0, 0.0, 0.0), 1.0, np.pi))  # half a turn in 0.5 s ...
    robot.skip_step(observation(0, 2, (0.0, 0.0, 0.0), 2.0, 0.0))  # ... then 1 m straight on
    state = robot.begin_step(observation(0, 3, (0.0, 0.0, 0.0), 0.0, 0.0))
    yaw = pose[2] + 0.5 * np.pi
    expected = (
        pose[:2] + 0.5 * np.array([np.cos(yaw), np.sin(yaw)]) + np.array([np.cos(yaw), np.sin(yaw)])
    )
    assert state.own_entry.belief.position_m == pytest.approx(expected, abs=1e-9)


def test_relocalize_starts_again_from_a_global_cloud(block_city):
    robot = pipeline(block_city, n_particles=300)
    robot.cooperative = True  # belief summaries, as in fusion mode "coop"
    for step in range(3):
        state = robot.begin_step(observation(0, step, (0.0, 0.0, 0.3), 1.0, 0.0))
        run_lockstep_gossip({0: state})
        robot.finish_step(state)
    assert robot.last_step == 2
    robot.relocalize()
    assert robot.last_step is None and robot.monitor.status == "global"
    assert len(robot.filter.particles) == robot.filter.initial_particles == 3000
    assert np.all(robot.filter.measurement_model.is_free(robot.filter.particles[:, :2]))
    before = robot.filter.particles.copy()
    state = robot.begin_step(observation(0, 40, (0.0, 0.0, 0.3), 1.0, 0.0))  # not stale
    assert np.array_equal(robot.filter.particles, before)  # no time update from nowhere
    assert state.own_entry.belief is None  # no estimate to summarise any more


@pytest.mark.parametrize("start_from_neighbours", [True, False])
def test_a_first_update_starts_in_a_confident_neighbours_range_disk(
    block_city, start_from_neighbours
):
    """A (re)started robot whose direct neighbour is confident starts its cloud in that
    neighbour's range disk (6 m) instead of the whole map; with the option off, globally."""
    from agent.config import RecoveryConfig
    from agent.cooperation import BeliefSummary
    from agent.gossip import GossipState

    config = AgentConfig(
        fusion=FusionConfig(mode="coop"),
        filter=FilterConfig(n_particles=500),
        recovery=RecoveryConfig(start_from_neighbours=start_from_neighbours),
    )
    robot = RobotPipeline(0, block_city, config, PoseOracleClassifier(block_city), 3, 0.5, 6.0)
    state = robot.begin_step(observation(0, 0, (20.0, 0.0, 0.0), neighbours=(1,)))
    confident = BeliefSummary(np.array([20.0, 2.0]), np.eye(2) * 0.25, 0.95)
    probs = np.full(block_city.n_landmarks + 1, 1.0 / (block_city.n_landmarks + 1))
    neighbour = GossipState(1, 0, probs, 0.0, (0,), confident, block_city.bounds)
    run_lockstep_gossip({0: state, 1: neighbour})
    robot.finish_step(state)
    near = np.hypot(robot.filter.particles[:, 0] - 20.0, robot.filter.particles[:, 1] - 2.0) < 8.0
    if start_from_neighbours:
        assert robot.monitor.stats["neighbour_starts"] == 1
        assert near.mean() > 0.95
    else:
        assert robot.monitor.stats["neighbour_starts"] == 0 and near.mean() < 0.5


def test_no_neighbour_start_without_a_confident_direct_neighbour(block_city):
    """Summaries of a robot two hops away give no start; a direct one's range disk does."""
    from agent.config import CooperationConfig, RecoveryConfig
    from agent.cooperation import BeliefSummary, RangeNeighbour
    from agent.recovery import RecoveryMonitor

    monitor = RecoveryMonitor(RecoveryConfig(), CooperationConfig(), 6.0)
    far = RangeNeighbour(2, 2, BeliefSummary(np.array([0.0, 0.0]), np.eye(2), 0.9))
    assert monitor.start_xy([far], 100, np.random.default_rng(0)).shape == (0, 2)
    near = RangeNeighbour(1, 1, BeliefSummary(np.array([5.0, 5.0]), np.eye(2) * 0.0, 0.9))
    xy = monitor.start_xy([near, far], 101, np.random.default_rng(0))
    assert xy.shape == (101, 2) and np.all(np.hypot(xy[:, 0] - 5.0, xy[:, 1] - 5.0) <= 6.0 + 1e-9)
