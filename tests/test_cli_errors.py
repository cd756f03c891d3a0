"""A newcomer's wrong inputs: each gives one `error:` line and a non-zero exit, never a traceback.

Also: the help texts show their units and defaults (plain text, so "[m]" is not eaten as markup).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from deploy.cli.app import app

runner = CliRunner()
PNG_BYTES = b"\x89PNG\r\n\x1a\n" + bytes(64)


def one_error_line(args: list[str], code: int = 2) -> str:
    """Run ``swarm ARGS``; assert exit ``code``, no exception, and exactly one ``error:`` line;
    return it."""
    result = runner.invoke(app, args)
    assert result.exit_code == code, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(
        result.exception
    )
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


@pytest.fixture
def files(tmp_path) -> dict[str, Path]:
    png = tmp_path / "map.png"
    png.write_bytes(PNG_BYTES)
    not_toml = tmp_path / "bad.toml"
    not_toml.write_text("this is = not = toml [[\n")
    folder = tmp_path / "folder"
    folder.mkdir()
    return {"png": png, "not_toml": not_toml, "folder": folder, "out": tmp_path / "out"}


# ---- parse errors: one line instead of usage + hint + message (deploy.cli.usage_errors) ----------
@pytest.mark.parametrize(
    "args, needle",
    [
        (["sim", "--particles", "abc"], "'--particles'"),
        (["run", "--particles", "abc"], "'--particles'"),
        (["experiment", "--robots", "abc"], "'--robots'"),
        (["camera", "--pose", "1", "2", "--out", "x.png"], "'--pose'"),  # "--out" taken as the YAW
        (["classifier", "train", "--out", "m.pt"], "Missing option '--data'"),
        (["bogus"], "No such command 'bogus'"),
    ],
)
def test_parse_errors_are_one_line_with_a_help_pointer(args, needle):
    line = one_error_line(args)
    assert needle in line and "--help`)" in line, line


def test_a_group_without_arguments_still_prints_its_help():
    result = runner.invoke(app, ["map"])
    assert "Usage: swarm map" in result.output and "show" in result.output


# ---- files of the wrong kind ---------------------------------------------------------------------
def test_a_directory_where_a_config_file_is_expected(files):
    line = one_error_line(["sim", "--config", str(files["folder"]), "--quiet"])
    assert "config file expected, got a directory" in line


@pytest.mark.parametrize(
    "command", [["map", "show", "--out", "m.png"], ["camera", "--sheet", "--out", "c.png"]]
)
def test_a_directory_where_a_map_file_is_expected(files, command):
    assert "map file expected, got a directory" in one_error_line(
        [*command, "--map", str(files["folder"])]
    )


def test_map_import_of_a_directory(files):
    line = one_error_line(
        ["map", "import", str(files["folder"]), "--out", str(files["out"] / "m.json")]
    )
    assert "GeoJSON file expected, got a directory" in line


def test_run_checks_map_and_model_before_starting_any_process(files):
    out = files["out"]
    assert "unknown map file extension '.png'" in one_error_line(
        ["run", "--map", str(files["png"]), "--out", str(out)]
    )
    assert "model card" in one_error_line(["run", "--model", str(files["png"]), "--out", str(out)])
    assert not out.exists()  # nothing launched, no run folder


def test_classifier_train_on_a_file_that_is_not_a_dataset(files):
    assert "not a landmark dataset" in one_error_line(
        ["classifier", "train", "--data", str(files["png"]), "--out", str(files["out"] / "m.pt")]
    )
    assert "train.npz does not exist" in one_error_line(
        ["classifier", "train", "--data", str(files["folder"]), "--out", str(files["out"] / "m.pt")]
    )


def test_classifier_dataset_bad_out_and_bad_map(files):
    line = one_error_line(["classifier", "dataset", "--out", str(files["png"]), "--per-class", "1"])
    assert "--out must be a directory" in line
    line = one_error_line(
        ["classifier", "dataset", "--map", str(files["png"]), "--out", str(files["out"])]
    )
    assert "unknown map file extension '.png'" in line


def test_classifier_eval_error_is_one_line(files):
    line = one_error_line(
        ["classifier", "eval", "--model", str(files["png"]), "--data", str(files["folder"])]
    )
    assert "model card" in line


# ---- the inputs of the brief that already failed cleanly: keep them so ---------------------------
@pytest.mark.parametrize(
    "args, needle",
    [
        (["sim", "--robots", "0", "--quiet"], "n_robots must be >= 1"),
        (["sim", "--steps", "-3", "--quiet"], "steps must be >= 1"),
        (["sim", "--config", "NOT_TOML", "--quiet"], "not valid TOML"),
        (["sim", "--map", "PNG", "--quiet"], "unknown map file extension '.png'"),
        (["map", "show", "--map", "PNG", "--out", "m.png"], "unknown map file extension '.png'"),
        (
            ["link", "partition", "0,1", "1,2", "--swarm-id", "x", "--connect", "tcp/127.0.0.1:9"],
            "two partition groups",
        ),
        (["report", "/nonexistent"], "recording not found"),
        (["report", "PNG"], "not a swarm recording"),
    ],
)
def test_known_bad_inputs_stay_one_line(files, args, needle):
    args = [
        str(files["png"]) if a == "PNG" else str(files["not_toml"]) if a == "NOT_TOML" else a
        for a in args
    ]
    if args[0] == "sim":
        args += ["--out", str(files["out"])]
    assert needle in one_error_line(args)


# ---- help texts ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "command, needles",
    [
        (["map", "show"], ["Radio range r [m]", "Formation spacing [m]"]),
        (["camera"], ["X Y YAW [m, m, rad]"]),
        (["link", "cut"], ["reply [s]"]),
        (["run"], ["Swarm id [a-z0-9_-]", "([[event]] tables)", "step period [s]"]),
        (
            ["sim"],
            ["else 5)", "else 400)", "else 2000)", "else coop)", "else line)", "metrics.json"],
        ),
        (["classifier", "train"], ["Most training epochs", "without a better validation loss"]),
    ],
)
def test_help_shows_units_and_defaults(command, needles):
    result = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "250"})
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    for needle in needles:
        assert needle in text, (needle, result.output)


def test_camera_pose_outside_the_map_is_one_clear_error(tmp_path):
    result = runner.invoke(
        app, ["camera", "--pose", "1e9", "2", "0", "--out", str(tmp_path / "v.png")]
    )
    assert result.exit_code == 2
    assert "outside the map" in result.output and "Traceback" not in result.output


def test_classifier_calibrate_views_refuses_evaluation_seeds_and_bad_input(files, model_path):
    base = ["classifier", "calibrate-views", "--model", str(model_path)]
    assert "seeds < 1000" in one_error_line([*base, "--seeds", "990-1001"])
    assert "--formation must list" in one_error_line([*base, "--formation", "line,circle"])
    assert "--seeds" in one_error_line([*base, "--seeds", "5-2"])
    line = one_error_line(["classifier", "calibrate-views", "--model", str(files["png"])])
    assert "model card" in line
