"""`swarm experiment`: seeds x fusion modes -> results.csv and results.md."""
import csv

import numpy as np
import pytest
from typer.testing import CliRunner

import deploy.sim as sim
from deploy.cli import app
from deploy.config import ConfigError, RunConfig
from deploy.experiment import SCENARIOS, results_markdown, scenario_config, summarize


class FakeClassifier:
    n_classes = 18

    def predict(self, image):
        p = np.full(self.n_classes, 0.02)
        p[int(image.mean()) % self.n_classes] = 1.0
        return p / p.sum()


def test_experiment_matrix_writes_csv_and_md(tmp_path, monkeypatch):
    monkeypatch.setattr(sim, "load_classifier", lambda config, city: FakeClassifier())
    out = tmp_path / "exp"
    result = CliRunner().invoke(app, ["experiment", "--seeds", "2", "--fusion", "single,oracle", "--steps", "4",
                                      "--robots", "2", "--particles", "100", "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [(r["fusion"], r["seed"]) for r in rows] == [("single", "0"), ("single", "1"), ("oracle", "0"), ("oracle", "1")]
    assert all(float(r["mean_error_m"]) >= 0 for r in rows)
    md = (out / "results.md").read_text()
    assert "| single | 2 |" in md and "| oracle | 2 |" in md
    assert (out / "oracle_seed1" / "metrics.json").is_file() and (out / "oracle_seed1" / "run.mcap").is_file()


def test_summary_numbers():
    rows = [{"fusion": "nbc", "seed": s, "scenario": "line", "n_robots": 5, "steps": 10, "mean_error_m": e,
             "median_error_m": e / 2, "max_final_error_m": e * 2, "converged_count": c,
             "single_accuracy": 0.5, "fused_accuracy": 0.75} for s, e, c in [(0, 1.0, 5), (1, 3.0, 2), (2, 2.0, 4)]]
    s = summarize(rows, "nbc")
    assert s["mean_error_m"] == 2.0 and s["median_error_m"] == 1.0 and s["max_final_error_m"] == 6.0
    assert s["converged"] == 11 and s["robots"] == 15
    assert "| nbc | 3 | 2.00 | 1.00 | 6.00 | 11/15 | 0.500 | 0.750 |" in results_markdown(rows, ["nbc"])


def test_scenarios_are_valid_configs():
    base = RunConfig()
    assert scenario_config(base, "line") == base
    spread = scenario_config(base, "spread")
    assert spread.world.formation.spacing_m > base.world.formation.spacing_m
    assert set(SCENARIOS) == {"line", "spread"}
    with pytest.raises(ConfigError, match="unknown scenario"):
        scenario_config(base, "circle")


@pytest.mark.parametrize("args, message", [
    (["--fusion", "single,bogus"], "agent.fusion.mode must be one of"),
    (["--scenario", "zigzag"], "--scenario must be one of"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--steps", "0"], "steps must be >= 1"),
    (["--jobs", "0"], "--jobs must be >= 1"),
])
def test_experiment_bad_arguments(tmp_path, args, message):
    result = CliRunner().invoke(app, ["experiment", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.output
