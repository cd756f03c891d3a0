"""RobotPipeline: per-step contract, drop counting, seeds, and a closed-loop sanity run."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from agent.config import AgentConfig, FilterConfig, FusionConfig, InjectionConfig, MeasurementConfig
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
    assert (
        np.argmax(estimates[0].own_probs) == block_city.n_landmarks
    )  # looking down the street: none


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
    """measurement.view_calibration "card" hands the classifier's weights to the measurement
    model; "off" (the paper) and a classifier without a calibration give the vector as it is."""
    classifier = PoseOracleClassifier(block_city)
    weights = np.linspace(-1.0, 1.0, classifier.n_classes)
    classifier.view_log_weights = weights
    for setting, expected in (("card", weights), ("off", None)):
        config = AgentConfig(
            filter=FilterConfig(
                n_particles=200, measurement=MeasurementConfig(view_calibration=setting)
            )
        )
        robot = RobotPipeline(0, block_city, config, classifier, 3, 0.5, 6.0)
        got = robot.filter.measurement_model.class_weights
        if expected is None:
            assert got is None
        else:
            assert np.log(got) - np.log(got).mean() == pytest.approx(weights - weights.mean())
    plain = RobotPipeline(
        0, block_city, AgentConfig(), PoseOracleClassifier(block_city), 3, 0.5, 6.0
    )
    assert plain.filter.measurement_model.class_weights is None
    with pytest.raises(ValueError, match="view_calibration"):
        MeasurementConfig(view_calibration="confusion")
