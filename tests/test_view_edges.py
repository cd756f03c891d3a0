"""deploy.sim.view_edges on hand-built views: where the CNN errs, and the view-cone fit."""

import numpy as np
import pytest

from deploy.sim.view_edges import edge_table

OFFSETS = (-5.0, 0.0, 5.0)
# classes: landmark 0, landmark 1, none (2)
RAYS = np.array([[0, 0, 0], [0, 0, 1], [2, 2, 2], [2, 2, 1]])
PROBS = np.array(
    [
        [0.9, 0.05, 0.05],  # facade centre, read right
        [0.4, 0.5, 0.1],  # facade edge (landmark 1 five degrees right), read wrong
        [0.1, 0.1, 0.8],  # empty street, read right
        [0.1, 0.7, 0.2],  # empty axis, landmark 1 at +5 degrees: read as landmark 1
    ]
)


def test_errors_near_edges_and_empty_views_read_as_a_landmark_in_view():
    table = edge_table(PROBS, RAYS, OFFSETS, edge_deg=5.0)
    assert table["near_edge"] == {"share": 0.5, "accuracy": 0.0, "mean_p_true": 0.3}
    assert table["away_from_edge"] == {"share": 0.5, "accuracy": 1.0, "mean_p_true": 0.85}
    assert table["empty_views"] == 2
    assert table["empty_read_as_landmark"] == 0.5
    assert table["that_landmark_in_view"] == 1.0
    assert table["mean_p_none_read_right"] == 0.8


def test_a_narrower_edge_window_sees_no_edge():
    table = edge_table(PROBS, RAYS, OFFSETS, edge_deg=1.0)
    assert table["near_edge"] == {"share": 0.0}
    assert table["away_from_edge"]["share"] == 1.0
    assert table["that_landmark_in_view"] == 0.0


def test_ray_weights_are_symmetric_and_score_at_least_the_axis():
    table = edge_table(PROBS, RAYS, OFFSETS, edge_deg=5.0)
    left, centre, right = table["ray_weights"]
    assert left == right > 0.0 and left + centre + right == pytest.approx(1.0, abs=2e-3)
    assert table["mean_log_score_rays"] > table["mean_log_score_axis"]
    # a CNN that answers for the axis alone keeps all the weight there
    axis_only = np.eye(3)[RAYS[:, 1]] * 0.98 + 0.01 / 1.5
    exact = edge_table(axis_only / axis_only.sum(axis=1, keepdims=True), RAYS, OFFSETS, 5.0)
    assert exact["ray_weights"][1] > 0.95


@pytest.mark.parametrize(
    "probs, rays, offsets, match",
    [
        (PROBS, RAYS[:, :2], OFFSETS, "ray labels"),
        (PROBS[:0], RAYS[:0], OFFSETS, "ray labels"),
        (PROBS, RAYS, (-5.0, 1.0, 5.0), "symmetric"),
        (PROBS, RAYS, (5.0, 0.0, -5.0), "sorted"),
    ],
)
def test_bad_shapes_and_offsets_are_one_clear_error(probs, rays, offsets, match):
    with pytest.raises(ValueError, match=match):
        edge_table(probs, rays, offsets, 5.0)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seeds", "abc"], "seed item 'abc'"),
        (["--seeds", "1000"], "evaluation seeds"),
        (["--formation", "nope"], "unknown formation 'nope'"),
        (["--steps", "0"], "steps must be >= 1"),
        (["--edge-deg", "-3"], "--edge-deg must be in"),
    ],
)
def test_bad_arguments_are_one_error_line(argv, message, capsys):
    from deploy.sim.view_edges import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err.strip().splitlines()[-1] and "Traceback" not in err
