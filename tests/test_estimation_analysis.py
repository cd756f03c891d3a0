"""The shared-offset split and the track-frame bias of deploy.runs.estimation_analysis on
hand-built error vectors and paths."""

import math

import numpy as np
import pytest

from deploy.runs.estimation_analysis import shared_offset_split, track_bias


def test_a_swarm_offset_as_a_whole_has_no_own_part():
    delta = np.tile([3.0, -4.0], (10, 5, 1))  # every robot 5 m off the same way
    split = shared_offset_split(delta)
    assert split == {"total_rms_m": 5.0, "shared_rms_m": 5.0, "own_rms_m": 0.0}


def test_symmetric_errors_have_no_shared_part():
    delta = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]]] * 3)
    split = shared_offset_split(delta)
    assert split["shared_rms_m"] == 0.0
    assert split["own_rms_m"] == pytest.approx(math.sqrt(2.5), abs=1e-4)
    assert split["total_rms_m"] == pytest.approx(math.sqrt(2.5), abs=1e-4)


def test_the_parts_add_up_in_squares_and_steps_missing_an_estimate_are_skipped():
    rng = np.random.default_rng(4)
    delta = rng.normal(size=(50, 5, 2)) + np.array([1.0, 0.5])
    with_gap = np.concatenate([delta, np.full((3, 5, 2), np.nan)])
    with_gap[-1, 0] = 0.0  # a step with only some robots' estimates is skipped as well
    split = shared_offset_split(with_gap)
    assert split == shared_offset_split(delta)
    assert split["total_rms_m"] ** 2 == pytest.approx(
        split["shared_rms_m"] ** 2 + split["own_rms_m"] ** 2, abs=1e-3
    )


@pytest.mark.parametrize("shape", [(4, 2), (3, 2, 3)])
def test_wrong_shapes_are_one_clear_error(shape):
    with pytest.raises(ValueError, match=r"\(K, n, 2\)"):
        shared_offset_split(np.zeros(shape))


def test_no_complete_step_is_one_clear_error():
    with pytest.raises(ValueError, match="no step"):
        shared_offset_split(np.full((2, 3, 2), np.nan))


def test_a_missing_or_foreign_recording_is_one_error_line(tmp_path, capsys):
    from deploy.runs.estimation_analysis import main

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"junk")
    for path, message in [(tmp_path / "none", "recording not found"), (junk, "not a swarm")]:
        with pytest.raises(SystemExit) as exit_info:
            main([str(path)])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err.strip().splitlines()[-1]


def _circle(k: int, radius_m: float, ccw: bool) -> np.ndarray:
    """(k, 1, 2) positions of one robot driving a circle around the origin."""
    angle = np.linspace(0.0, 2.0 * np.pi, k) * (1.0 if ccw else -1.0)
    return (radius_m * np.column_stack([np.cos(angle), np.sin(angle)]))[:, None, :]


@pytest.mark.parametrize("ccw", [True, False])
def test_an_estimate_inside_a_turn_is_left_of_a_ccw_robot_and_right_of_a_cw_one(ccw):
    truth = _circle(400, 20.0, ccw)
    estimate = truth * (19.0 / 20.0)  # 1 m toward the centre, everywhere
    bias = track_bias(truth, estimate)
    assert bias["along_m"] == pytest.approx(0.0, abs=1e-3)
    assert bias["cross_m"] == pytest.approx(1.0 if ccw else -1.0, abs=1e-3)


def test_an_estimate_ahead_on_a_straight_is_along_and_only_from_step_counts():
    k = 20
    truth = np.zeros((k, 2, 2))
    truth[:, :, 0] = np.arange(k)[:, None] * 0.25  # both robots drive east, 0.25 m per step
    truth[:, 1, 1] = 3.0
    estimate = truth + np.array([0.5, 0.0])  # 0.5 m ahead
    estimate[:10] += np.array([0.0, -2.0])  # 2 m to the right in the first half only
    assert track_bias(truth, estimate, from_step=10) == {"along_m": 0.5, "cross_m": 0.0}
    assert track_bias(truth, estimate) == {"along_m": 0.5, "cross_m": -1.0}


def test_robots_that_stand_or_have_no_estimate_are_skipped():
    truth = np.zeros((5, 2, 2))
    truth[:, 0, 1] = np.arange(5.0)  # robot 0 drives north, robot 1 stands
    estimate = truth + 1.0
    estimate[:, 1] = np.nan
    assert track_bias(truth, estimate) == {"along_m": 1.0, "cross_m": -1.0}
    assert track_bias(truth[:, 1:], truth[:, 1:]) == {"along_m": None, "cross_m": None}
    with pytest.raises(ValueError, match=r"\(K, n, 2\)"):
        track_bias(truth, estimate[:, :1])
