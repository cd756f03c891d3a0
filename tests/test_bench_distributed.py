"""Benchmarks' own arithmetic: bench.distributed's steady CPU window on hand-made CPU traces
(no swarm is started), its run config from --config, bench.global_start on one step."""

import subprocess
import sys
from pathlib import Path

from deploy.bench.distributed import (
    STEADY_FROM_STEP,
    _default_model,
    _steady_cpu_s_per_step,
    _write_config,
)
from deploy.config import load_config


def _graphs(steps, period_s=1.0):
    return {k: k * period_s for k in steps}


def test_steady_cpu_is_per_step_between_two_graph_arrivals():
    # two processes sampled every 0.5 s: 10 ms and 30 ms of CPU per 1 s step
    traces = {
        1: [(t / 2, 0.010 * t / 2) for t in range(0, 121)],
        2: [(t / 2, 0.030 * t / 2) for t in range(0, 121)],
    }
    steady = _steady_cpu_s_per_step(traces, _graphs(range(60)))
    assert [round(x, 9) for x in steady] == [0.010, 0.030]


def test_a_missed_graph_and_an_early_exit_narrow_the_window():
    # a process that exits at t = 45.2 s and no GraphUpdate of step 20 seen: the window is
    # steps 21..45, CPU 20 ms per step in it (the process spent 1 s more before step 20)
    trace = [(t / 2, 1.0 + 0.020 * t / 2) for t in range(0, 91)] + [(45.2, 1.0 + 0.020 * 45.2)]
    graphs = _graphs(k for k in range(60) if k != STEADY_FROM_STEP)
    assert [round(x, 9) for x in _steady_cpu_s_per_step({7: trace}, graphs)] == [0.020]


def test_too_short_a_run_has_no_steady_window():
    trace = [(t / 2, 0.01 * t) for t in range(0, 61)]
    assert _steady_cpu_s_per_step({1: trace}, _graphs(range(STEADY_FROM_STEP + 5))) == []
    assert _steady_cpu_s_per_step({}, _graphs(range(60))) == []


def test_global_start_bench_times_every_robot_step_of_the_start(capsys):
    import json

    import pytest

    from deploy.bench import global_start

    with pytest.raises(SystemExit):
        global_start.main(["--malloc", "lots"])
    assert "--malloc must be agent, untuned or a byte count" in capsys.readouterr().err
    assert global_start.main(["--steps", "1", "--malloc", "untuned", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    # 5 robots, one step, all of them on the global start's 20,000 particles
    assert (result["robot_steps"], result["global_start_robot_steps"]) == (5, 5)
    assert result["global_start_particles"] == 20000 and result["finish_step_ms_after"] is None
    assert result["finish_step_cpu_ms_global_start"] > 0


def test_the_run_config_is_the_given_one_with_the_bench_settings(tmp_path):
    given = tmp_path / "realtime.toml"
    given.write_text(
        "steps = 7\nseed = 9\n[agent.filter]\nn_particles = 100\n"
        "[agent.filter.resampling]\nkld_max_factor = 5.0\n[world]\ntime_step_s = 0.25\n"
    )
    written = tmp_path / "run.toml"
    _write_config(written, load_config(given), Path("/m/model.pt"), 12, 60, 2000)
    run = load_config(written)
    assert run.agent.filter.resampling.kld_max_factor == 5.0 and run.world.time_step_s == 0.25
    assert (run.steps, run.seed, run.world.n_robots, run.agent.filter.n_particles) == (
        60,
        1,
        12,
        2000,
    )
    assert run.model_path == "/m/model.pt"
    # the model: --model, else the config's model_path, else the shipped one
    assert _default_model(tmp_path, run) == Path("/m/model.pt")
    assert _default_model(tmp_path, load_config(given)).name.endswith(".pt")


def test_a_bad_config_is_one_line_before_any_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[agent.filter.resampling]\nkld_max_factor = 0.5\n")
    for config in (bad, tmp_path / "missing.toml"):
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "deploy.bench.distributed",
                "--agents",
                "2",
                "--config",
                str(config),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 2 and "Traceback" not in done.stderr
        last = done.stderr.strip().splitlines()[-1]
        assert "--config" in last and config.name in last, done.stderr
