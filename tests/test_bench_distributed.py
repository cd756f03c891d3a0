"""Benchmarks' own arithmetic: bench.distributed's steady CPU window on hand-made CPU traces
(no swarm is started), bench.global_start on one step."""

from deploy.bench.distributed import STEADY_FROM_STEP, _steady_cpu_s_per_step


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
