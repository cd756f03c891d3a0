"""The robots' own views as data: route trajectories, route-view sampling, the route dataset."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner
from world_test_city import grid_city

from agent.classifier.dataset import LandmarkDataset, validation_split
from deploy.cli.app import app
from deploy.config import RunConfig
from deploy.sim.route_dataset import filter_labeller, label_rule
from world.camera import CameraRenderer
from world.config import WorldConfig, formation_preset
from world.env import SwarmWorld, formation_start_progress_m
from world.route_views import (
    RouteViewConfig,
    formation_trajectory,
    near_edge,
    route_view_poses,
)


@pytest.fixture(scope="module")
def grid():
    return grid_city()


@pytest.mark.parametrize("formation", ["line", "split"])
def test_trajectory_is_the_worlds_true_path(grid, formation):
    config = replace(WorldConfig(n_robots=3), formation=formation_preset(formation))
    world = SwarmWorld(grid, config)
    world.reset(17)
    truth = [world.ground_truth().poses]
    for _ in range(24):
        world.step()
        truth.append(world.ground_truth().poses)
    assert np.array_equal(formation_trajectory(grid, config, 17, 25), np.array(truth))
    other = formation_trajectory(grid, config, 18, 25)
    assert not np.array_equal(other, np.array(truth))  # the seed moves the start
    length = world.controller.route_length_m
    assert 0.0 <= formation_start_progress_m(17, config, length) < length


def test_near_edge_by_hand(row_city):
    """Building 0 spans y in [-5, 5] at x = 10: from (0, 0) a ray is on it out to atan(5/10)."""

    def labeller(poses):
        return CameraRenderer(row_city, WorldConfig().camera).labels(poses)

    edge_yaw = np.arctan2(5.0, 10.0)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, edge_yaw - 0.05], [0.0, 0.0, edge_yaw + 0.3]])
    assert near_edge(labeller, poses, np.radians(10.0)).tolist() == [False, True, False]
    assert not near_edge(labeller, poses, 0.0).any()


def test_route_views_are_labelled_weighted_and_grouped(grid):
    renderer = CameraRenderer(grid, WorldConfig().camera)
    config = RouteViewConfig(steps=40, stride=2)
    views = route_view_poses(
        grid,
        WorldConfig(n_robots=3),
        ["line"],
        [5, 6],
        200,
        renderer.labels,
        np.random.default_rng(0),
        config,
    )
    assert views["poses"].shape == (200, 3) and set(views["groups"]) <= {5, 6}
    assert np.array_equal(views["labels"], renderer.labels(views["poses"]))
    assert np.all(grid.is_free(views["poses"][:, :2]))
    assert views["weights"].mean() == pytest.approx(1.0) and np.all(views["weights"] > 0)
    assert views["candidates"] == sum(views["candidate_label_counts"].values())
    # rare classes are drawn more often than their share: their weights are smaller
    counts = views["candidate_label_counts"]
    common = max(counts, key=counts.get)
    rare = [label for label in set(views["labels"]) if counts[label] < counts[common] / 4]
    if rare:
        mask = views["labels"] == rare[0]
        assert views["weights"][mask].mean() < views["weights"][views["labels"] == common].mean()
    with pytest.raises(ValueError, match="candidates"):
        route_view_poses(
            grid,
            WorldConfig(n_robots=3),
            ["line"],
            [5],
            10**6,
            renderer.labels,
            np.random.default_rng(0),
            config,
        )


def test_validation_split_by_seed_never_holds_out_facade_images():
    labels = np.arange(12) % 3
    groups = np.array([100] * 4 + [101] * 4 + [-1] * 4)
    for seed in range(5):
        train, val = validation_split(labels, groups, 0.5, np.random.default_rng(seed))
        assert len(set(groups[val])) == 1 and -1 not in set(groups[val])
        assert sorted(np.concatenate([train, val])) == list(range(12))


def test_cli_route_dataset_and_its_bad_input(tmp_path):
    runner = CliRunner()
    out = tmp_path / "data"
    args = ["classifier", "dataset", "--out", str(out), "--steps", "12", "--formation", "line"]
    result = runner.invoke(
        app,
        [
            *args,
            "--seeds",
            "100-101",
            "--test-seeds",
            "900",
            "--n-train",
            "60",
            "--n-test",
            "20",
            "--facade-per-class",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    train = LandmarkDataset.load(out / "train.npz")
    test = LandmarkDataset.load(out / "test.npz")
    n_classes = train.n_classes
    assert len(train.labels) == 60 + n_classes and len(test.labels) == 20
    assert set(train.groups) == {100, 101, -1} and set(test.groups) == {900}
    assert train.metadata["views"] == "route" and train.images.shape[1:] == (48, 64, 3)
    route = train.groups >= 0
    assert np.all(train.weights[~route] == 1.0)
    assert train.metadata["label_rule"] == {"rule": "axis", "near_miss_deg": 0.0}
    axis_only = tmp_path / "axis.toml"
    axis_only.write_text("[agent.filter.measurement]\nnear_miss_deg = 0.0\n")
    for bad, message in (
        (["--labels", "filter", "--config", str(axis_only)], "expects no landmark beside"),
        (["--seeds", "100-101", "--test-seeds", "1000"], "evaluation"),
        (["--seeds", "100-101", "--test-seeds", "101"], "must not share"),
        (["--seeds", "1x", "--test-seeds", "900"], "--seeds"),
        (["--seeds", "100", "--test-seeds", "900", "--n-train", "100000"], "candidates"),
        (["--seeds", "100", "--formation", "circle"], "--formation"),
    ):
        result = runner.invoke(app, [*args, *bad])
        assert result.exit_code == 2 and message in result.output, result.output
        assert "Traceback" not in result.output


def test_route_views_are_labelled_by_the_filters_expected_measurement(row_city):
    """From (0, 0) building 0's corner is at atan(5 / 10): 1.5 deg past it the axis sees nothing
    and a ray 2.5 deg back hits building 0; 4 deg past it no ray does."""
    corner = np.arctan2(5.0, 10.0)
    poses = np.array(
        [[0.0, 0.0, 0.0], [0.0, 0.0, corner + np.radians(1.5)], [0.0, 0.0, corner + 0.07]]
    )
    # the near-miss term the shipped model had before section 8e (the default's 1 deg / 0.5 expects
    # "none" as much as the landmark beside: its "filter" labels are the axis rule's)
    base = RunConfig().replace(
        **{
            "agent.filter.measurement.near_miss_deg": 2.5,
            "agent.filter.measurement.near_miss_weight": 0.9,
        }
    )
    assert filter_labeller(row_city, base, "filter")(poses).tolist() == [0, 0, -1]
    assert label_rule(base, "filter") == {"rule": "axis+near-miss", "near_miss_deg": 2.5}
    assert filter_labeller(row_city, base)(poses).tolist() == [0, -1, -1]  # "axis", the default
    assert label_rule(base) == {"rule": "axis", "near_miss_deg": 0.0}
    for change in ({"near_miss_weight": 0.4}, {"near_miss_weight": 0.5}, {"near_miss_deg": 0.0}):
        axis = base.replace(**{f"agent.filter.measurement.{k}": v for k, v in change.items()})
        assert filter_labeller(row_city, axis)(poses).tolist() == [0, -1, -1]
        with pytest.raises(ValueError, match="expects no landmark beside the axis"):
            filter_labeller(row_city, axis, "filter")  # not silently the axis rule
    with pytest.raises(ValueError, match="label rule"):
        filter_labeller(row_city, base, "band")
