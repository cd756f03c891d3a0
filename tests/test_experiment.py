"""`swarm experiment`: seeds x fusion modes -> results.csv and results.md."""

import csv

import pytest
from fakes import FakeClassifier
from typer.testing import CliRunner

import deploy.sim.in_process as sim
from deploy.cli.app import app
from deploy.config import ConfigError, RunConfig, load_config, parse_seeds
from deploy.sim.experiment import results_markdown, summarize, t_interval_95
from world.config import FORMATION_PRESETS


def test_experiment_matrix_writes_csv_and_md(tmp_path, monkeypatch):
    monkeypatch.setattr(sim, "load_classifier", lambda config, city: FakeClassifier())
    out = tmp_path / "exp"
    result = CliRunner().invoke(
        app,
        [
            "experiment",
            "--seeds",
            "1000-1001",
            "--fusion",
            "single,oracle",
            "--steps",
            "4",
            "--robots",
            "2",
            "--particles",
            "100",
            "--formation",
            "line,split",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["formation"], r["fusion"], r["seed"]) for r in rows] == [
        (f, m, s) for s in ("1000", "1001") for f in ("line", "split") for m in ("single", "oracle")
    ]
    assert all(float(r["mean_error_m"]) >= 0 for r in rows)
    md = (out / "results.md").read_text()
    assert "| line | single | 2 |" in md and "| split | oracle | 2 |" in md and "(1000-1001)" in md
    assert (out / "split" / "oracle_seed1001" / "metrics.json").is_file()


def _row(seed, error, converged, lost=0, consistency=0.9, times="10.0;inf"):
    return {
        "formation": "line",
        "fusion": "nbc",
        "seed": seed,
        "n_robots": 5,
        "steps": 10,
        "mean_error_m": error,
        "median_error_m": error / 2,
        "max_final_error_m": error * 2,
        "converged_count": converged,
        "lost_robots": lost,
        "convergence_times_s": times,
        "consistency": consistency,
        "single_accuracy": 0.5,
        "fused_accuracy": 0.75,
    }


def test_summary_numbers():
    rows = [
        _row(0, 1.0, 5),
        _row(1, 3.0, 2, lost=1, consistency=0.6),
        _row(2, 2.0, 4, times="5.0;20.0"),
    ]
    s = summarize(rows, "line", "nbc")
    mean, half = s["mean_error_m"]
    assert mean == 2.0 and abs(half - 4.303 * 1.0 / 3**0.5) < 1e-9  # t(0.975, 2) * sd / sqrt(n)
    assert s["median_error_m"] == 1.0 and s["max_final_error_m"] == 6.0
    assert s["converged"] == 11 and s["robots"] == 15 and s["lost_robots"] == 1
    assert s["convergence_time_s"] == 15.0  # median of 5, 10, 10, 20, inf, inf
    assert abs(s["consistency"] - 0.8) < 1e-12
    assert (
        "| line | nbc | 3 | 2.00 +- 2.48 | 1.00 | 6.00 | 1/15 | 11/15 | 15.0 "
        "| 0.500 | 0.750 | 0.800 |" in results_markdown(rows, ["nbc"])
    )


def test_t_interval():
    assert t_interval_95([]) is None and t_interval_95([2.0]) == (2.0, 0.0)
    mean, half = t_interval_95([1.0, 3.0])
    assert mean == 2.0 and abs(half - 12.706 * 2**0.5 / 2**0.5) < 1e-9


def test_seed_lists():
    assert parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert parse_seeds("3,5, 8") == [3, 5, 8]
    assert parse_seeds("0-2,10") == [0, 1, 2, 10]
    assert parse_seeds("7") == [7]
    for bad in ("", "a", "5-3", "-1", "1,1", "1-2,2", "0-20000"):
        with pytest.raises(ValueError):
            parse_seeds(bad)


def test_formation_presets_are_valid_configs(tmp_path):
    base = RunConfig()
    assert base.with_formation("line").world.formation == base.world.formation
    spread = base.with_formation("spread")
    assert spread.world.formation.spacing_m > base.world.formation.spacing_m
    assert base.with_formation("split").world.formation.split_lag_m > 0
    assert set(FORMATION_PRESETS) == {"line", "spread", "split"}
    with pytest.raises(ConfigError, match="unknown formation"):
        base.with_formation("circle")
    toml = tmp_path / "c.toml"
    toml.write_text('[world.formation]\npreset = "spread"\nspacing_m = 3.0\n')
    loaded = load_config(toml).world.formation
    assert loaded.preset == "spread" and loaded.spacing_m == 3.0
    assert (
        loaded.heading_sweep_phase_step_rad == spread.world.formation.heading_sweep_phase_step_rad
    )
    toml.write_text('[world.formation]\npreset = "zigzag"\n')
    with pytest.raises(ConfigError, match="preset must be one of"):
        load_config(toml)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--fusion", "single,bogus"], "agent.fusion.mode: expected one of"),
        (["--formation", "zigzag"], "--formation must list distinct formations"),
        (["--seeds", "x"], "--seeds:"),
        (["--seeds", "9-3"], "--seeds:"),
        (["--steps", "0"], "steps must be >= 1"),
        (["--jobs", "0"], "--jobs must be >= 1"),
    ],
)
def test_experiment_bad_arguments(tmp_path, args, message):
    result = CliRunner().invoke(app, ["experiment", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.output


def test_experiment_on_several_maps_reports_per_map(tmp_path, monkeypatch):
    from deploy.bench.synthetic_city import wide_city
    from world.map_file import save_map

    monkeypatch.setattr(
        sim,
        "load_classifier",
        lambda config, city: FakeClassifier(city.n_landmarks + 1, floor=0.05),
    )
    for name, extent in (("small", 300.0), ("large", 600.0)):
        save_map(wide_city(extent), tmp_path / f"{name}.json")
    out = tmp_path / "exp"
    maps = f"{tmp_path / 'small.json'},{tmp_path / 'large.json'}"
    common = ["experiment", "--seeds", "3", "--fusion", "single", "--steps", "3", "--robots"]
    common += ["2", "--particles", "40", "--out", str(out)]
    result = CliRunner().invoke(app, [*common, "--map", maps, "--initial-pose", "formation"])
    assert result.exit_code == 0, result.output
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["map"] for r in rows] == ["small", "large"]
    md = (out / "results.md").read_text()
    assert "| small | line | single | 1 |" in md and "| large | line | single | 1 |" in md
    metrics = (out / "large" / "line" / "single_seed3" / "metrics.json").read_text()
    assert "initial pose (" in metrics
    for extra, message in (
        (["--map", f"{tmp_path / 'small.json'}", "--model", "a.pt,b.pt"], "2 model(s) for 1"),
        (["--map", str(tmp_path / "nope.json")], "map file not found"),
        (["--model", "a.pt"], "model file not found"),
        (["--model", "a.pt,b.pt"], "2 model(s) for the one map"),
        (["--map", maps, "--initial-pose", "1e6,0,0"], "is off the map"),
    ):
        result = CliRunner().invoke(app, [*common, *extra])
        assert result.exit_code == 2 and message in result.output, (extra, result.output)
