"""The documented real-map path on a small real OpenStreetMap extract (ODbL, tests/fixtures/osm):
GeoJSON -> `swarm map import --landmarks` -> `swarm classifier dataset --map` -> `swarm classifier
train --map` -> `swarm run --map --model` and the in-process `swarm sim` run with the same files
(bit-identical metrics)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from helpers_processes import assert_no_orphans, swarm_cli, unique_swarm_id
from typer.testing import CliRunner

from agent.classifier.dataset import LandmarkDataset
from deploy.cli.app import app
from deploy.config import load_config
from deploy.runs.metrics import compute_metrics, metrics_json
from deploy.sim.in_process import run_in_process
from world.map_file import load_map

ROOT = Path(__file__).resolve().parents[1]
EXTRACT = ROOT / "tests" / "fixtures" / "osm" / "helsinki_small.geojson"
runner = CliRunner()


def invoke(args: list[str]) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.mark.slow
def test_geojson_to_localizing_swarm_end_to_end(tmp_path):
    city_file, data, model = tmp_path / "helsinki.json", tmp_path / "data", tmp_path / "model.pt"
    output = invoke(["map", "import", str(EXTRACT), "--out", str(city_file), "--landmarks", "3"])
    assert "buildings kept" in output and "dropped: duplicate" in output
    city = load_map(city_file)
    assert city.n_landmarks == 3 and len(city.buildings) == 21
    assert city.metadata["import"]["n_features"] == 22

    # the robots' own views along the map's route (a few short runs), as issue 19's default
    invoke(
        [
            "classifier",
            "dataset",
            "--map",
            str(city_file),
            "--out",
            str(data),
            "--seeds",
            "100-102",
            "--test-seeds",
            "900",
            "--steps",
            "20",
            "--n-train",
            "240",
            "--n-test",
            "40",
            "--facade-per-class",
            "6",
        ]
    )
    meta = LandmarkDataset.load(data / "train.npz").metadata
    assert meta["class_names"] == [*city.landmark_names, "none"] and meta["map_id"] == city.map_id
    invoke(
        [
            "classifier",
            "train",
            "--data",
            str(data),
            "--map",
            str(city_file),
            "--out",
            str(model),
            "--epochs",
            "1",
            "--fusion-seeds",
            "0",
        ]
    )
    card = json.loads(model.with_suffix(".json").read_text())
    assert card["map_id"] == city.map_id and len(card["class_names"]) == 4
    assert card["train_config"]["max_shift_px"] == 0  # a route dataset: unshifted by default

    common = [
        "--map",
        str(city_file),
        "--model",
        str(model),
        "--robots",
        "2",
        "--steps",
        "6",
        "--particles",
        "200",
        "--seed",
        "0",
    ]
    swarm_id = unique_swarm_id("osm")
    done = subprocess.run(
        swarm_cli("run", *common, "--out", str(tmp_path / "run"), "--swarm-id", swarm_id),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert_no_orphans(swarm_id)
    # `swarm sim` with the same files is run_in_process on the same config (without the figures).
    config = load_config(tmp_path / "run" / "config.toml")
    assert Path(config.map_path) == city_file and Path(config.model_path) == model
    reference = run_in_process(config, None, progress=False)
    run_metrics = (tmp_path / "run" / "metrics.json").read_text()
    assert run_metrics == metrics_json(compute_metrics(reference))
    assert len(json.loads(run_metrics)["robots"]) == 2 and reference.n_steps == 6
