"""The shared-offset split of deploy.runs.estimation_analysis on hand-built error vectors."""

import math

import numpy as np
import pytest

from deploy.runs.estimation_analysis import shared_offset_split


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
