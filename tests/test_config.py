"""RunConfig and its TOML files: tuples and nesting read by cattrs, written by tomli-w, errors
naming the key."""

from __future__ import annotations

import dataclasses
import re

import pytest
from typer.testing import CliRunner

from deploy.cli.app import app
from deploy.config import ConfigError, RunConfig, config_to_toml, load_config, write_config


def test_a_tuple_field_reads_from_a_toml_array(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[world.camera]\nhaze_rgb = [200, 210, 220]\n")
    config = load_config(path)
    assert config.world.camera.haze_rgb == (200, 210, 220)
    assert config == RunConfig().replace(**{"world.camera.haze_rgb": (200, 210, 220)})


def test_written_config_reads_back_equal_floats_tuples_presets_and_none(tmp_path):
    config = (
        RunConfig()
        .with_formation("split")
        .replace(
            **{
                "seed": 9,
                "steps": 37,
                "world.n_robots": 4,
                "world.comm_range_m": 0.1 + 0.2,
                "world.camera.haze_rgb": [1, 2, 3],
                "world.formation.spacing_m": 2.0,  # the line default, not split's
                "agent.fusion.mode": "nbc",
                "agent.filter.n_particles": 321,
                "map_path": "some/map.json",
            }
        )
    )
    write_config(config, tmp_path / "c.toml")
    loaded = load_config(tmp_path / "c.toml")
    assert loaded == config
    assert loaded.world.comm_range_m == 0.30000000000000004 and loaded.world.camera.haze_rgb == (
        1,
        2,
        3,
    )
    assert loaded.model_path is None and "model_path" not in config_to_toml(config)
    assert load_config(None) == RunConfig()


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (
            "[world.camera]\nhaze_rgb = [200, 210]\n",
            "world.camera.haze_rgb: expected 3 integers, got [200, 210]",
        ),
        (
            "[world.camera]\nhaze_rgb = [200, 210, 2.5]\n",
            "world.camera.haze_rgb: expected 3 integers",
        ),
        ("[world.camera]\nhaze = 1\n", "unknown key 'world.camera.haze' (known: width_px,"),
        ("[world]\nn_robots = 1.5\n", "world.n_robots: expected an integer, got float 1.5"),
        ("[world]\nn_robots = true\n", "world.n_robots: expected an integer, got bool True"),
        (
            '[world.noise]\nodometry_v_std_mps = "x"\n',
            "world.noise.odometry_v_std_mps: expected a number",
        ),
        (
            "[world.noise]\nodometry_v_std_mps = nan\n",
            "world.noise.odometry_v_std_mps: expected a finite number",
        ),
        ("world = 3\n", "world: expected a table, got int 3"),
        ("steps = 0\n", "steps must be >= 1, got 0"),
        (
            '[world.formation]\npreset = "zigzag"\n',
            "world.formation: preset must be one of line, spread, split",
        ),
    ],
)
def test_bad_values_name_their_dotted_key(tmp_path, body, message):
    path = tmp_path / "c.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert str(caught.value).startswith(f"{path}: ") and message in str(caught.value)
    assert "\n" not in str(caught.value)


def test_dotted_replace_checks_like_the_file():
    with pytest.raises(ConfigError, match=r"^world.camera.haze_rgb: expected 3 integers"):
        RunConfig().replace(**{"world.camera.haze_rgb": [1, 2]})
    with pytest.raises(ConfigError, match=re.escape("unknown key 'world.nope'")):
        RunConfig().replace(**{"world.nope": 1})
    with pytest.raises(ConfigError, match="seed must be >= 0"):
        dataclasses.replace(RunConfig(), seed=-1)


def test_cli_reports_a_bad_config_in_one_line(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[world.camera]\nhaze_rgb = [200, 210]\n")
    result = CliRunner().invoke(
        app, ["sim", "--config", str(path), "--quiet", "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines == [
        f"error: {path}: world.camera.haze_rgb: expected 3 integers, got [200, 210]"
    ], lines
