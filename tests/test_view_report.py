"""The per-view report and the near-miss fit (deploy/sim/view_report.py) on hand-built views."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from agent.config import FusionConfig, MeasurementConfig
from deploy.cli.app import app
from deploy.sim.view_report import (
    NEAR_MISS_DEGREES,
    NEAR_MISS_WEIGHTS,
    NEIGHBOUR_EXPONENTS,
    fit_fusion,
    fit_near_miss,
    near_miss_as_label,
    near_miss_landmark,
    near_miss_log_likelihood,
    view_metrics,
)


def test_near_miss_landmark_is_the_ray_beside_an_empty_axis():
    labels = np.array([-1, -1, -1, 2, -1])
    minus = np.array([1, -1, 0, 1, -1])
    plus = np.array([-1, 3, 4, -1, -1])
    # +deg first; an axis on a landmark is never a near miss; nothing beside it: -1
    assert list(near_miss_landmark(labels, minus, plus)) == [1, 3, 4, -1, -1]


def test_view_metrics_rows_by_hand():
    # classes: landmarks 0, 1 and none = 2
    vectors = np.array(
        [
            [0.1, 0.1, 0.8],  # empty, read none
            [0.7, 0.1, 0.2],  # empty, near miss of landmark 0, read 0
            [0.1, 0.6, 0.3],  # empty, no near miss, read 1
            [0.9, 0.05, 0.05],  # landmark 0, right
            [0.2, 0.2, 0.6],  # landmark 1, read none
        ]
    )
    labels = np.array([2, 2, 2, 0, 1])
    edge = np.array([False, True, False, False, True])
    near = np.array([-1, 0, -1, -1, -1])
    rows = view_metrics(vectors, labels, edge, near)
    assert rows["empty_read_as_landmark"] == pytest.approx(2 / 3)
    assert rows["empty_read_as_landmark_beyond_near_miss"] == pytest.approx(1 / 2)
    assert rows["near_miss_read_as_landmark"] == pytest.approx(1.0)
    assert rows["landmark_right"] == pytest.approx(1 / 2)
    assert rows["landmark_read_as_none"] == pytest.approx(1 / 2)
    assert rows["near_edge_right"] == pytest.approx(0.0)
    assert rows["away_from_edge_right"] == pytest.approx(2 / 3)
    config = MeasurementConfig(likelihood_floor=0.0, near_miss_weight=0.5)
    expected = [0.8, 0.5 * 0.2 + 0.5 * 0.7, 0.3, 0.9, 0.2]  # view 2: the near-miss mixture
    got = view_metrics(vectors, labels, edge, near, config)["mean_log_p_expected"]
    assert got == pytest.approx(np.mean(np.log(expected)))


def test_near_miss_log_likelihood_by_hand():
    vectors = np.array([[0.6, 0.1, 0.3], [0.6, 0.1, 0.3]])
    labels, near = np.array([2, 2]), np.array([0, -1])
    floor, w = 0.1, 0.8
    mixed = 0.9 * vectors[0] + floor / 3
    got = near_miss_log_likelihood(vectors, labels, near, w, floor)
    assert got == pytest.approx([math.log(0.2 * mixed[2] + 0.8 * mixed[0]), math.log(mixed[2])])


def _capture(rng, n_steps, deg, read_as_landmark):
    """One robot; every other view an empty axis with landmark 0 `deg` to its left (2 landmarks +
    none); the "CNN" reads such a near miss as the landmark with probability `read_as_landmark`,
    every other view right, each with 0.9 on the class it reads."""
    d = len(NEAR_MISS_DEGREES)
    labels = np.full((n_steps, 1), -1)
    labels[::4] = 1  # some landmark views
    rays = np.full((n_steps, 1, 2 * d), -1)
    rays[labels[:, 0] == 1] = 1
    miss = np.zeros(n_steps, dtype=bool)
    miss[1::2] = True
    for j, angle in enumerate(NEAR_MISS_DEGREES):
        if angle >= deg:
            rays[miss, 0, d + j] = 0  # the +angle ray sees landmark 0
    read = np.where(labels[:, 0] < 0, 2, labels[:, 0])
    read[miss & (rng.random(n_steps) < read_as_landmark)] = 0
    probs = np.full((n_steps, 1, 3), 0.05)
    probs[np.arange(n_steps), 0, read] = 0.9
    return {"probs": probs, "labels": labels, "ray_labels": rays}


def test_fit_near_miss_finds_the_angle_and_the_rate_it_was_built_with():
    rng = np.random.default_rng(3)
    captures = [_capture(rng, 4000, 2.5, 0.8) for _ in range(2)]
    fit = fit_near_miss(captures, None, floor=0.02)
    assert fit["near_miss_deg"] == 2.5  # smaller angles miss some, larger ones add none
    assert fit["near_miss_weight"] == 0.8
    assert fit["mean_log_p"] > fit["mean_log_p_axis"]
    row = next(r for r in fit["table"] if r[0] == 2.5 and r[1] == 0.8)
    assert row[3] == pytest.approx(2 / 3)  # near misses among the empty views
    assert row[4] == pytest.approx(0.8, abs=0.02) and row[4] + row[5] == pytest.approx(1.0)
    # a CNN that never reads a near miss as the landmark: the smallest weight of the grid
    never = fit_near_miss([_capture(rng, 2000, 2.5, 0.0)], None, floor=0.02)
    assert never["near_miss_weight"] == min(r[1] for r in never["table"])
    with pytest.raises(ValueError, match="ray offsets"):
        fit_near_miss(
            [{**captures[0], "ray_labels": captures[0]["ray_labels"][..., :4]}], None, 0.02
        )


def test_calibrate_near_miss_cli_fits_on_tuning_seeds_only(model_path):
    base = ["classifier", "calibrate-near-miss", "--model", str(model_path)]
    runner = CliRunner()
    result = runner.invoke(
        app, [*base, "--seeds", "3", "--formation", "line", "--steps", "4", "--json"]
    )
    assert result.exit_code == 0, result.output
    fit = json.loads(result.output)
    assert fit["n_views"] == 4 * 5 and fit["near_miss_deg"] in NEAR_MISS_DEGREES
    assert len(fit["table"]) == len(NEAR_MISS_DEGREES) * len(NEAR_MISS_WEIGHTS)
    refused = runner.invoke(app, [*base, "--seeds", "990-1001"])
    assert refused.exit_code == 2 and "seeds < 1000" in refused.output
    assert "Traceback" not in refused.output


def test_the_filter_label_rule_names_the_landmark_beside_an_empty_axis():
    # classes: landmarks 0, 1 and none = 2; view 1 is a near miss of landmark 1
    labels, near = np.array([2, 2, 0]), np.array([-1, 1, -1])
    assert near_miss_as_label(labels, near).tolist() == [2, 1, 0]
    vectors = np.array([[0.1, 0.1, 0.8], [0.1, 0.7, 0.2], [0.6, 0.2, 0.2]])
    edge = np.zeros(3, dtype=bool)
    axis = view_metrics(vectors, labels, edge, near)
    by_filter = view_metrics(vectors, near_miss_as_label(labels, near), edge, near)
    assert axis["empty_read_as_landmark"] == pytest.approx(1 / 2)
    assert by_filter["empty_read_as_landmark"] == pytest.approx(0.0)
    assert axis["landmark_right"] == pytest.approx(1.0)
    assert by_filter["landmark_right"] == pytest.approx(1.0)
    # what the filter expects at the true pose does not depend on how the view is labelled
    assert by_filter["mean_log_p_expected"] == pytest.approx(axis["mean_log_p_expected"])
    assert by_filter["mean_log_p_true"] > axis["mean_log_p_true"]


def _fusion_capture(rng, correlated: bool, n_steps=400):
    """Two robots 1 hop (2 m) apart facing the same way, classes 0, 1 and none = 2: each robot's
    vector puts 0.8 on the truth 3 steps in 4, else on another class (a calibrated vector); the
    two robots err at the same steps with the same class (`correlated`) or independently."""
    truth = rng.integers(0, 3, n_steps)
    probs = np.full((n_steps, 2, 3), 0.1)
    for robot in range(2):
        if robot == 0 or not correlated:
            wrong = rng.random(n_steps) < 0.25
            read = np.where(wrong, (truth + rng.integers(1, 3, n_steps)) % 3, truth)
        probs[np.arange(n_steps), robot] = 0.1
        probs[np.arange(n_steps), robot, read] = 0.8
    return {
        "probs": probs,
        "labels": np.repeat(np.where(truth == 2, -1, truth)[:, None], 2, axis=1),
        "hops": np.tile(np.array([[0, 1], [1, 0]]), (n_steps, 1, 1)),
        "yaws": np.zeros((n_steps, 2)),
        "comm_range_m": 4.0,
        "mean_building_size_m": 10.0,
    }


def test_fit_fusion_trusts_a_neighbour_as_far_as_its_errors_are_its_own():
    rng = np.random.default_rng(3)
    fusion = FusionConfig(mode="coop")
    axis = MeasurementConfig(near_miss_deg=0.0)  # the captures have no side rays
    independent = fit_fusion([_fusion_capture(rng, False)], fusion, None, axis)
    correlated = fit_fusion([_fusion_capture(rng, True)], fusion, None, axis)
    assert independent["neighbour_exponent"] > correlated["neighbour_exponent"]
    assert independent["neighbour_exponent"] == max(NEIGHBOUR_EXPONENTS)
    # a copy of one's own vector is worth little: a fraction of an independent one's gain
    gain = {k: f["nll_single"] - f["nll"] for k, f in (("i", independent), ("c", correlated))}
    assert gain["i"] > 4 * gain["c"] >= 0.0
    # the score is minus the mean log p~ of the vector entering the filter, floor mixed in
    floor = MeasurementConfig().likelihood_floor
    mixed = np.array([0.8, 0.1]) * (1.0 - floor) + floor / 3
    assert -np.log(mixed[1]) > correlated["nll_single"] > -np.log(mixed[0])


def test_fit_fusion_refuses_captures_without_the_near_miss_terms_side_rays():
    capture = _fusion_capture(np.random.default_rng(4), False, n_steps=20)
    with pytest.raises(ValueError, match="capture 0 has no labels of the near-miss term"):
        fit_fusion([capture], FusionConfig(mode="coop"), None, MeasurementConfig())
    # with the side rays (none of them sees a landmark here) it scores as the axis alone
    capture["ray_labels"] = np.full((20, 2, 2), -1)
    with_rays = fit_fusion([capture], FusionConfig(mode="coop"), None, MeasurementConfig())
    axis = fit_fusion(
        [capture], FusionConfig(mode="coop"), None, MeasurementConfig(near_miss_deg=0)
    )
    assert with_rays["table"] == axis["table"]


def test_view_report_fuses_as_the_robots_do_with_the_cards_fusion_calibration(monkeypatch):
    from deploy.config import RunConfig
    from deploy.sim import view_report as report_module

    def fake_capture(run, offsets):
        data = _fusion_capture(np.random.default_rng(run.seed), correlated=False, n_steps=50)
        data["ray_labels"] = np.full((50, 2, len(offsets)), -1)
        return data

    monkeypatch.setattr(report_module, "capture", fake_capture)
    base = RunConfig()

    def fused(record):
        report = report_module.view_report(base, ["line"], [1], None, "axis", record)
        return report["line"]["fused"]["mean_log_p_true"]

    trusting = fused({"neighbour_exponent": 1.0, "fused_exponent": 1.0})
    wary = fused({"neighbour_exponent": 0.05, "fused_exponent": 1.0})
    assert trusting > wary  # independent neighbours: trusting them pays
    with pytest.raises(ValueError, match="fusion_calibration"):
        fused(None)  # the default agent.fusion.calibration = "card" needs the card's numbers
