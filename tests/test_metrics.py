"""deploy.runs.metrics on hand-built RunLogs: known errors -> known numbers."""

import json

import numpy as np
import pytest

from deploy.runs.metrics import compute_metrics, convergence_steps, metrics_json, position_errors_m
from deploy.runs.run_log import RunLog, RunLogBuilder
from deploy.step import MISSING_LABEL, StepRecord, probs_to_label
from world.city_map import NONE_LABEL


def make_log(errors_m: np.ndarray, own=None, fused=None, labels=None, missing=()) -> "RunLog":
    """K x n run: robot i's estimate is offset by errors_m[k, i] metres along +x."""
    k_steps, n = errors_m.shape
    builder = RunLogBuilder(
        {
            "n_robots": n,
            "fusion": "wnbc",
            "seed": 3,
            "time_step_s": 0.5,
            "map": {"buildings": [], "bounds": [0, 0, 10, 10]},
        }
    )
    for k in range(k_steps):
        truth = np.column_stack([np.full(n, float(k)), np.arange(n, dtype=float), np.zeros(n)])
        est = truth.copy()
        est[:, 0] += errors_m[k]
        est[:, 2] += 0.1
        lab = np.zeros(n, dtype=np.int64) if labels is None else np.asarray(labels[k])
        own_k = lab.copy() if own is None else np.asarray(own[k])
        fused_k = lab.copy() if fused is None else np.asarray(fused[k])
        for mk, mi in missing:
            if mk == k:
                est[mi] = np.nan
                own_k[mi] = fused_k[mi] = MISSING_LABEL
        builder.add(
            StepRecord(
                step=k,
                time_s=0.5 * k,
                true_poses=truth,
                true_labels=lab,
                alive=np.ones(n, bool),
                adjacency=np.zeros((n, n), bool),
                components=[[i] for i in range(n)],
                est_poses=est,
                est_covariances=np.tile(np.eye(3), (n, 1, 1)),
                own_labels=own_k,
                fused_labels=fused_k,
                fused_owners=[[i] for i in range(n)],
            )
        )
    return builder.build()


def test_errors_and_summary_numbers():
    k_steps = 10
    errors = np.zeros((k_steps, 2))
    errors[:, 0] = [5, 5, 5, 3, 1.5, 1, 1, 1, 1, 1]  # converges at step 4
    errors[:, 1] = [0.5] * 9 + [4.0]  # ends above 2 m: not converged
    m = compute_metrics(make_log(errors))
    np.testing.assert_allclose(position_errors_m(make_log(errors)), errors)
    assert m["steps"] == 10 and m["fusion"] == "wnbc" and m["seed"] == 3
    r0, r1 = m["robots"]
    assert r0["final_error_m"] == pytest.approx(1.0) and r1["final_error_m"] == pytest.approx(4.0)
    assert r0["converged"] and not r1["converged"]
    assert r0["convergence_step"] == 4 and r1["convergence_step"] is None
    assert r0["mean_error_m"] == pytest.approx(1.0)  # steps 5..9
    assert r1["mean_error_m"] == pytest.approx((0.5 * 4 + 4.0) / 5)
    assert m["mean_error_m"] == pytest.approx((5 * 1.0 + 4 * 0.5 + 4.0) / 10)
    assert m["median_error_m"] == pytest.approx(1.0)  # 0.5 x4, 1.0 x5, 4.0
    assert m["max_final_error_m"] == pytest.approx(4.0)
    assert m["convergence_step"] is None and m["converged_count"] == 1
    assert m["robots"][0]["final_heading_error_rad"] == pytest.approx(0.1)


def test_swarm_convergence_is_latest_robot():
    errors = np.array([[3, 3], [1, 3], [1, 1], [1, 1]], dtype=float)
    m = compute_metrics(make_log(errors))
    assert m["convergence_step"] == 2 and m["convergence_time_s"] == 1.0


def test_missing_estimates_are_left_out():
    errors = np.ones((4, 2))
    m = compute_metrics(make_log(errors, missing=[(3, 1), (2, 1)]))
    assert m["robots"][1]["final_error_m"] == pytest.approx(1.0)
    assert not m["robots"][1]["converged"]  # last 10 % (1 step) has no estimate
    assert convergence_steps(np.array([[np.nan], [3.0], [1.0], [np.nan]])) == [2]
    assert convergence_steps(np.array([[np.nan], [np.nan]])) == [None]


def test_identification_accuracy_landmarks_and_none():
    labels = np.array([[0, 1], [NONE_LABEL, 2]])
    own = np.array([[0, 0], [NONE_LABEL, 2]])  # 2/3 on landmarks, 3/4 with none
    fused = np.array([[0, 1], [3, 2]])  # 3/3 on landmarks, 3/4 with none
    m = compute_metrics(make_log(np.ones((2, 2)), own=own, fused=fused, labels=labels))
    ident = m["identification"]
    assert ident["single_accuracy"] == pytest.approx(2 / 3)
    assert ident["fused_accuracy"] == 1.0
    assert ident["single_accuracy_with_none"] == 0.75 and ident["fused_accuracy_with_none"] == 0.75
    assert ident["landmark_robot_steps"] == 3


def test_probs_to_label_maps_none_class():
    assert probs_to_label(np.array([0.1, 0.2, 0.7]), n_landmarks=2) == NONE_LABEL
    assert probs_to_label(np.array([0.1, 0.7, 0.2]), n_landmarks=3) == 1
    assert probs_to_label(None, n_landmarks=3) == MISSING_LABEL


def test_metrics_json_is_deterministic_and_exact():
    errors = np.random.default_rng(1).uniform(0, 3, size=(20, 3))
    log = make_log(errors)
    text = metrics_json(compute_metrics(log))
    assert text == metrics_json(compute_metrics(make_log(errors)))
    data = json.loads(text)
    assert list(data) == sorted(data)
    assert data["robots"][2]["final_error_m"] == float(position_errors_m(log)[-1, 2])
    for key in (
        "fusion",
        "seed",
        "steps",
        "robots",
        "mean_error_m",
        "median_error_m",
        "max_final_error_m",
        "convergence_step",
        "identification",
    ):
        assert key in data


def test_empty_log_is_a_clear_error():
    with pytest.raises(ValueError, match="no recorded step"):
        compute_metrics(RunLogBuilder({"n_robots": 1, "fusion": "nbc", "seed": 0}).build())


def test_lost_robots_and_consistency():
    """Covariance = identity: the 99 % ellipse is a circle of radius sqrt(9.21) = 3.03 m."""
    errors = np.zeros((6, 3))
    errors[:, 0] = [
        9,
        1.0,
        2.5,
        3.5,
        1.0,
        1.0,
    ]  # converged (first < 2 m) at step 1: 4 of 5 steps inside
    errors[:, 1] = [8, 7, 6, 6, 6, 6]  # never within 2 m: not in consistency; lost (> 5 m)
    errors[:, 2] = [0.5, 0.5, 0.5, 0.5, 0.5, 5.5]  # 5 of 6 inside; final 5.5 m: lost
    m = compute_metrics(make_log(errors))
    assert m["lost_robots"] == 2 and m["lost_error_threshold_m"] == 5.0
    assert m["consistency_robot_steps"] == 5 + 6
    assert m["consistency"] == pytest.approx((4 + 5) / 11)
    assert m["status_fractions"]["tracking"] == 1.0  # no status recorded: "tracking"
