"""What robots know at the start (agent/start.py): global, an initial pose +- sigma, a region."""

import dataclasses

import numpy as np
import pytest
from typer.testing import CliRunner

from agent.config import FilterConfig, StartConfig
from agent.particle_filter import ParticleFilter
from agent.start import StartPrior, check_start, inside_polygon
from deploy.cli.app import app
from deploy.config import RunConfig, config_from_dict
from deploy.run_setup import resolve_start, start_descriptions
from world.env import SwarmWorld


def _filter(city, seed=0):
    return ParticleFilter.from_config(
        city, FilterConfig(n_particles=400), np.random.default_rng(seed)
    )


def test_initial_pose_cloud_has_the_stated_mean_and_spread(city):
    pose = (64.0, 40.0, 3.0)
    pf = _filter(city)
    pf.initialize(StartPrior(StartConfig(kind="pose", pose=pose, sigma_xy_m=3.0)))
    p = pf.particles
    assert len(p) == 4000  # kld_max_factor x n_particles, as the global start
    assert city.is_free(p[:, :2]).all()
    assert np.allclose(p[:, :2].mean(axis=0), pose[:2], atol=0.5)
    assert 2.0 < p[:, 0].std() < 3.2
    dyaw = np.angle(np.exp(1j * (p[:, 2] - pose[2])))
    assert abs(dyaw.mean()) < 0.02 and 0.17 < dyaw.std() < 0.23
    assert not pf.start_yaw_pending  # the stated yaw stays (von Mises weights it)


def test_region_cloud_stays_in_the_polygon_and_free_space(city):
    triangle = (0.0, 0.0, 120.0, 0.0, 0.0, 120.0)
    pf = _filter(city)
    pf.initialize(StartPrior(StartConfig(kind="region", region=triangle)))
    p = pf.particles[:, :2]
    assert city.is_free(p).all()
    assert inside_polygon(p, np.reshape(triangle, (-1, 2))).all()
    assert (p.sum(axis=1) <= 120.0).all()
    assert pf.start_yaw_pending  # no stated yaw: the magnetometer gives it


def test_global_start_is_the_old_global_start(city):
    a, b = _filter(city, 3), _filter(city, 3)
    a.initialize_global()
    b.initialize(StartPrior(StartConfig()))
    assert np.array_equal(a.particles, b.particles)


def test_inside_polygon_hand_made():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    points = np.array([[1.0, 1.0], [3.0, 1.0], [-0.5, 1.0], [1.0, 1.9]])
    assert inside_polygon(points, square).tolist() == [True, False, False, True]


@pytest.mark.parametrize(
    "start, message",
    [
        (StartConfig(kind="pose", pose=(500.0, 0.0, 0.0)), "is off the map"),
        (StartConfig(kind="pose", pose=(67.0, 24.0, 0.0)), "is inside a building"),
        (StartConfig(kind="pose", pose=(64.0, 40.0, 0.0), sigma_xy_m=900.0), "wider than the map"),
        (StartConfig(kind="pose", poses=((64.0, 40.0, 0.0),) * 2), "2 poses for 5 robots"),
        (StartConfig(kind="region", region=(66.0, 23.0, 68.0, 25.0)), "has no free space"),
        (StartConfig(kind="region", region=(900.0, 900.0, 990.0, 990.0)), "has no free space"),
    ],
)
def test_bad_start_on_the_map_is_one_line(city, start, message):
    with pytest.raises(ValueError, match=message) as error:
        check_start(start, city, 5)
    assert "\n" not in str(error.value)


def test_bad_start_config_values():
    for changes, message in (
        ({"kind": "pose"}, "needs a pose"),
        ({"kind": "region", "region": (0.0, 0.0, 1.0)}, "region must be"),
        ({"sigma_xy_m": -1.0}, "sigma_xy_m"),
        ({"sigma_yaw_rad": 7.0}, "sigma_yaw_rad"),
    ):
        with pytest.raises(ValueError, match=message):
            StartConfig(**changes)


def test_formation_pose_is_the_formation_centre_not_each_robot(city):
    """pose_source "formation": every robot is told the formation centre's start (the route point
    of the seeded start, facing along the route), not its own true pose."""
    config = config_from_dict(
        {"seed": 1003, "agent": {"start": {"kind": "pose", "pose_source": "formation"}}}
    )
    told = resolve_start(config, city).agent.start
    world = SwarmWorld(city, config.world)
    world.reset(1003)
    truth = world.ground_truth().poses
    assert told.pose_source == "given" and told.poses == ()
    assert np.allclose(told.pose[:2], truth[:, :2].mean(axis=0))  # one row: the centre
    assert not any(np.allclose(told.pose[:2], p[:2]) for p in truth[[0, 1, 3, 4]])
    assert np.isclose(told.pose[2], truth[0, 2])  # the route direction at the start
    other = resolve_start(dataclasses.replace(config, seed=1004), city).agent.start
    assert not np.allclose(other.pose, told.pose)  # seeded: another seed, another start
    assert start_descriptions(config, city)[0].startswith("initial pose (")


def test_cli_start_options_are_checked_before_anything_starts(tmp_path):
    runner = CliRunner()
    for args, message in (
        (["--initial-pose", "67,24,0"], "--initial-pose / agent.start.pose [67.0, 24.0, 0.0]"),
        (["--initial-pose", "1,2"], "expected 3 numbers"),
        (["--initial-pose", "64,40,0", "--initial-sigma", "-1,0.2"], "--initial-sigma"),
        (["--initial-sigma", "3,0.1"], "--initial-sigma needs --initial-pose"),
        (["--start-region", "66,23,68,25"], "--start-region / agent.start.region"),
        (["--start-region", "1,2,3"], "expected xmin,ymin,xmax,ymax or a polygon"),
        (["--initial-pose", "64,40,0", "--start-region", "0,0,9,9"], "not both"),
    ):
        out = tmp_path / "never"
        result = runner.invoke(app, ["sim", "--steps", "2", "--out", str(out), *args])
        assert result.exit_code == 2, (args, result.output)
        assert message in result.output, (args, result.output)
        assert not out.exists()


def test_cli_and_toml_give_the_same_start(tmp_path):
    toml = tmp_path / "start.toml"
    toml.write_text(
        '[agent.start]\nkind = "pose"\npose = [64.0, 40.0, 3.0]\nsigma_xy_m = 5.0\n',
        encoding="utf-8",
    )
    from deploy.cli.common import build_config, start_changes

    from_cli = build_config(
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        start=start_changes(["64,40,3"], "5,0.2", None),
    )
    from_toml = build_config(toml, None, None, None, None, None, None, None)
    assert from_cli == from_toml
    assert RunConfig().agent.start.kind == "global"  # the default stays the global start


def test_start_config_round_trips_through_toml(tmp_path):
    """swarm run hands the config to every agent as TOML: the start must come back equal."""
    from deploy.config import load_config, write_config

    for start in (
        {"kind": "pose", "pose": [1.0, 2.0, 0.5], "sigma_xy_m": 3.0},
        {"kind": "pose", "poses": [[1.0, 2.0, 0.5], [3.0, 4.0, -1.0]]},
        {"kind": "pose", "pose_source": "formation"},
        {"kind": "region", "region": [0.0, 0.0, 5.0, 0.0, 0.0, 5.0]},
    ):
        config = RunConfig().replace(**{"agent.start": start})
        write_config(config, tmp_path / "c.toml")
        assert load_config(tmp_path / "c.toml") == config
