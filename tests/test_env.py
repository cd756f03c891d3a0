"""SwarmWorld: seeds, observations without ground truth, dead robots, link overrides."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from world.config import FormationConfig, WorldConfig
from world.env import GroundTruth, Observation, SwarmWorld
from world.robots import unicycle_step


def _observations_equal(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if not np.array_equal(x.image, y.image):
            return False
        if dataclasses.replace(x, image=None) != dataclasses.replace(y, image=None):
            return False
    return True


def test_same_seed_same_observations_every_step(city):
    first, second = SwarmWorld(city, WorldConfig()), SwarmWorld(city, WorldConfig())
    assert _observations_equal(first.reset(seed=7), second.reset(seed=7))
    for _ in range(30):
        assert _observations_equal(first.step(), second.step())
    np.testing.assert_array_equal(first.ground_truth().poses, second.ground_truth().poses)


def test_different_seed_different_observations(city):
    first, second = SwarmWorld(city, WorldConfig()), SwarmWorld(city, WorldConfig())
    first.reset(seed=1)
    second.reset(seed=2)
    a, b = first.step(), second.step()
    assert not np.array_equal(a[0].image, b[0].image)
    assert a[0].odometry_v_mps != b[0].odometry_v_mps
    assert a[0].yaw_rad != b[0].yaw_rad
    # the seed picks the start point on the route (FormationConfig.start = "seeded", the
    # default) ...
    assert not np.allclose(
        first.ground_truth().poses[:, :2], second.ground_truth().poses[:, :2], atol=1.0
    )
    # ... and nothing else of the true motion: from the route's first point both drive the same path
    fixed = WorldConfig(formation=FormationConfig(start="route"))
    first, second = SwarmWorld(city, fixed), SwarmWorld(city, fixed)
    first.reset(seed=1)
    second.reset(seed=2)
    for _ in range(5):
        first.step()
        second.step()
    np.testing.assert_array_equal(first.ground_truth().poses, second.ground_truth().poses)


def test_step_zero_and_one(city):
    world = SwarmWorld(city, WorldConfig(n_robots=5))
    obs = world.reset(seed=0)
    truth = world.ground_truth()
    assert sorted(obs) == world.agents == world.possible_agents == [0, 1, 2, 3, 4]
    o = obs[2]
    assert (o.step, o.time_s, o.odometry_v_mps, o.odometry_eta_radps) == (0, 0.0, 0.0, 0.0)
    assert (
        o.image.shape == (48, 64, 3) and o.image.dtype == np.uint8 and not o.image.flags.writeable
    )
    assert abs(o.yaw_rad - truth.poses[2, 2]) < np.radians(15)
    assert o.neighbours == tuple(sorted(o.neighbours)) and 2 not in o.neighbours
    assert o.neighbours == tuple(np.flatnonzero(truth.adjacency[2]).tolist())
    assert truth.components == [[0, 1, 2, 3, 4]]  # 2 m spacing, 6 m range: connected
    # one step is eq (1) applied to the true poses
    before = truth.poses
    obs = world.step()
    after = world.ground_truth()
    assert after.step == 1 and after.time_s == 0.5 and obs[0].step == 1
    assert city.is_free(after.poses[:, :2]).all()
    assert np.all(np.abs(after.poses[:, :2] - before[:, :2]) < 1.0)


def test_observation_has_no_ground_truth_fields():
    names = {f.name for f in dataclasses.fields(Observation)}
    assert names == {
        "robot_id",
        "step",
        "time_s",
        "image",
        "odometry_v_mps",
        "odometry_eta_radps",
        "yaw_rad",
        "neighbours",
    }
    assert "poses" in {f.name for f in dataclasses.fields(GroundTruth)}


def test_removed_agent_disappears(city):
    world = SwarmWorld(city, WorldConfig(n_robots=5))
    world.reset(seed=3)
    assert 1 in world.step()[0].neighbours
    world.remove_agent(1)
    assert world.agents == [0, 2, 3, 4] and world.possible_agents == [0, 1, 2, 3, 4]
    obs = world.step()
    assert sorted(obs) == [0, 2, 3, 4]
    assert all(1 not in o.neighbours for o in obs.values())
    truth = world.ground_truth()
    assert not truth.adjacency[1].any() and not truth.alive[1]
    assert [1] not in truth.components and sum(len(c) for c in truth.components) == 4
    frozen = truth.poses[1].copy()
    world.step()
    np.testing.assert_array_equal(world.ground_truth().poses[1], frozen)  # a dead robot stops
    with pytest.raises(ValueError, match="already removed"):
        world.remove_agent(1)
    with pytest.raises(ValueError, match="outside the swarm"):
        world.remove_agent(5)


def test_link_overrides_apply_from_next_step(city):
    world = SwarmWorld(city, WorldConfig(n_robots=5))
    world.reset(seed=4)
    world.step()
    world.links.partition([[0, 1], [2, 3, 4]])
    assert len(world.ground_truth().components) == 1  # not yet: applied at the next step
    obs = world.step()
    assert world.ground_truth().components == [[0, 1], [2, 3, 4]]
    assert obs[1].neighbours == (0,) and 1 not in obs[2].neighbours
    world.links.heal()
    world.step()
    assert world.ground_truth().components == [[0, 1, 2, 3, 4]]
    world.links.cut(0, 1)
    world.reset(seed=4)  # reset heals the links
    assert not world.links.active


def test_actions_override_and_seed_validation(city):
    world = SwarmWorld(city, WorldConfig(n_robots=3))
    with pytest.raises(RuntimeError, match="reset"):
        world.step()
    with pytest.raises(ValueError, match="seed"):
        world.reset(seed=-1)
    world.reset(seed=0)
    start = world.ground_truth().poses
    world.step({0: (1.0, 0.0)})
    expected = unicycle_step(start[:1], np.array([1.0]), np.array([0.0]), 0.5)
    np.testing.assert_allclose(world.ground_truth().poses[0], expected[0])
    with pytest.raises(ValueError, match="not an alive agent"):
        world.step({7: (1.0, 0.0)})


def test_sensor_noise_statistics_and_wrap():
    from world import sensors
    from world.config import NoiseConfig

    rng = np.random.default_rng(0)
    noise = NoiseConfig(
        odometry_v_std_mps=0.1, odometry_eta_std_radps=0.02, magnetometer_yaw_std_rad=0.05
    )
    v_bar, eta_bar = sensors.odometry(np.full(20000, 0.8), np.full(20000, -0.3), noise, rng)
    assert abs(v_bar.mean() - 0.8) < 0.005 and abs(v_bar.std() - 0.1) < 0.005
    assert abs(eta_bar.mean() + 0.3) < 0.001 and abs(eta_bar.std() - 0.02) < 0.001
    yaw = sensors.magnetometer(np.full(20000, np.pi), noise, rng)
    assert np.all((yaw > -np.pi) & (yaw <= np.pi)) and (yaw < 0).any()  # wrapped across +-pi
    exact = NoiseConfig(0.0, 0.0, 0.0)
    assert sensors.odometry(np.array([1.0]), np.array([2.0]), exact, rng) == (
        np.array([1.0]),
        np.array([2.0]),
    )
    with pytest.raises(ValueError, match="odometry_v_std_mps"):
        sensors.odometry(np.zeros(2), np.zeros(2), NoiseConfig(odometry_v_std_mps=-1.0), rng)
