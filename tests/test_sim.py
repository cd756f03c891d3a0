"""In-process reference swarm and the `swarm sim` / `swarm report` commands."""

import json

import numpy as np
import pytest
from fakes import FakeClassifier
from typer.testing import CliRunner

import deploy.sim.in_process as sim
from deploy.cli.app import app
from deploy.config import ConfigError, RunConfig, load_scenario
from deploy.runs.recorder import read_recording
from deploy.sim.in_process import run_in_process
from world.link_events import LinkEvent

REQUIRED_KEYS = {
    "fusion",
    "seed",
    "steps",
    "robots",
    "mean_error_m",
    "median_error_m",
    "max_final_error_m",
    "convergence_step",
    "identification",
}


@pytest.fixture
def fake_classifier(monkeypatch):
    monkeypatch.setattr(sim, "load_classifier", lambda config, city: FakeClassifier())


def small_config(**changes) -> RunConfig:
    base = {"steps": 12, "world.n_robots": 3, "agent.filter.n_particles": 200}
    base.update(changes)
    return RunConfig().replace(**base)


def test_link_events_apply_from_their_step(tmp_path):
    events = [LinkEvent(4, "partition", groups=((0,), (1, 2))), LinkEvent(8, "heal")]
    log = run_in_process(
        small_config(), None, progress=False, events=events, classifier=FakeClassifier()
    )
    assert log.components[3] == [[0, 1, 2]]
    assert log.components[4] == [[0], [1, 2]] and log.components[7] == [[0], [1, 2]]
    assert log.components[8] == [[0, 1, 2]]
    assert not log.adjacency[5, 0].any()
    assert [e["step"] for e in log.link_events] == [4, 8]
    assert log.fused_owners[5][1] == [1, 2] and log.fused_owners[5][0] == [0]


def test_same_seed_same_run_and_snapshots():
    a = run_in_process(small_config(), None, progress=False, classifier=FakeClassifier())
    b = run_in_process(small_config(), None, progress=False, classifier=FakeClassifier())
    np.testing.assert_array_equal(a.est_poses, b.est_poses)
    np.testing.assert_array_equal(a.true_poses, b.true_poses)
    assert sorted(a.particle_snapshots) == [0, 3, 6, 8, 11]  # 0/25/50/75/100 % of 12 steps
    # KLD-sampling (FilterConfig.resampling.kld_max_factor): the cloud starts at 10 x n_particles
    # and shrinks to n_particles
    assert all(p.shape[1] == 3 and len(p) >= 200 for p in a.particle_snapshots.values())
    c = run_in_process(small_config(seed=1), None, progress=False, classifier=FakeClassifier())
    assert not np.array_equal(a.est_poses, c.est_poses)


def test_oracle_mode_fuses_the_true_label():
    log = run_in_process(
        small_config(**{"agent.fusion.mode": "oracle"}),
        None,
        progress=False,
        classifier=FakeClassifier(),
    )
    landmark = log.true_labels >= 0
    assert landmark.any()
    np.testing.assert_array_equal(log.fused_labels[landmark], log.true_labels[landmark])


def test_scenario_files(tmp_path):
    good = tmp_path / "s.toml"
    good.write_text(
        '[[event]]\nstep = 5\naction = "cut"\npair = [0, 1]\n'
        '[[event]]\nstep = 3\naction = "partition"\ngroups = [[0], [1, 2]]\n'
        '[[event]]\nstep = 9\naction = "heal"\n'
    )
    events = load_scenario(good, n_robots=3, steps=10)
    assert [(e.step, e.action) for e in events] == [(3, "partition"), (5, "cut"), (9, "heal")]
    for body, message in [
        ('[[event]]\nstep = 0\naction = "heal"\n', "step must be"),
        ('[[event]]\nstep = 2\naction = "explode"\n', "action must be"),
        ('[[event]]\nstep = 2\naction = "cut"\npair = [0, 7]\n', "pair"),
        ('[[event]]\nstep = 2\naction = "partition"\ngroups = [[0, 1], [1]]\n', "two partition"),
        ('[[event]]\nstep = 2\naction = "heal"\npair = [0, 1]\n', "takes no pair"),
        ("step = 3\n", "unknown key"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(body)
        with pytest.raises(ConfigError, match=message):
            load_scenario(bad, n_robots=3, steps=10)
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "missing.toml", 3, 10)


def _sim(tmp_path, name, *extra):
    out = tmp_path / name
    result = CliRunner().invoke(
        app,
        [
            "sim",
            "--robots",
            "3",
            "--steps",
            "15",
            "--particles",
            "300",
            "--seed",
            "2",
            "--out",
            str(out),
            "--quiet",
            *extra,
        ],
    )
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_cli_sim_writes_run_folder_and_report_matches(tmp_path, fake_classifier):
    scenario = tmp_path / "cut.toml"
    scenario.write_text('[[event]]\nstep = 6\naction = "cut"\npair = [0, 1]\n')
    out = _sim(tmp_path, "a", "--scenario", str(scenario), "--fusion", "nbc")
    for name in (
        "metrics.json",
        "trajectories.png",
        "particles.png",
        "errors.png",
        "run.mcap",
        "config.json",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) >= REQUIRED_KEYS and metrics["fusion"] == "nbc" and metrics["steps"] == 15
    assert {"id", "final_error_m", "mean_error_m", "converged"} <= set(metrics["robots"][0])
    assert read_recording(out / "run.mcap").link_events == [
        {"step": 6, "action": "cut", "pair": [0, 1]}
    ]
    # the same run again, without figures (RunConfig.figures): the same metrics, no PNG
    no_figures = tmp_path / "no_figures.toml"
    no_figures.write_text("figures = false\n")
    again = _sim(
        tmp_path, "b", "--scenario", str(scenario), "--fusion", "nbc", "--config", str(no_figures)
    )
    assert (again / "metrics.json").read_text() == (out / "metrics.json").read_text()
    assert not list(again.glob("*.png")) and (again / "run.mcap").is_file()
    result = CliRunner().invoke(app, ["report", str(out), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r" / "metrics.json").read_text() == (out / "metrics.json").read_text()
    assert (tmp_path / "r" / "particles.png").is_file()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--fusion", "magic"], "agent.fusion.mode: expected one of"),
        (["--steps", "0"], "steps must be >= 1"),
        (["--robots", "0"], "n_robots must be >= 1"),
        (["--map", "/nonexistent/map.json"], "map file not found"),
        (["--model", "/nonexistent/m.pt"], "model file not found"),
        (["--scenario", "/nonexistent/s.toml"], "scenario file not found"),
    ],
)
def test_cli_sim_bad_arguments(tmp_path, args, message):
    result = CliRunner().invoke(app, ["sim", "--out", str(tmp_path / "x"), "--quiet", *args])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.output


def test_cli_report_missing_recording(tmp_path):
    result = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "recording not found" in result.output


def test_real_sim_with_shipped_model(tmp_path):
    from agent.classifier import default_model_path

    if not default_model_path().is_file():
        pytest.skip(f"shipped classifier {default_model_path()} not trained yet")
    out = _sim(tmp_path, "real", "--fusion", "wnbc")
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) >= REQUIRED_KEYS and len(metrics["robots"]) == 3
    assert metrics["identification"]["single_accuracy"] is not None


def test_shipped_scenarios_parse():
    from pathlib import Path

    files = sorted((Path(sim.__file__).parents[1] / "scenarios").glob("*.toml"))
    assert files
    for path in files:
        assert load_scenario(path, n_robots=5, steps=400)
