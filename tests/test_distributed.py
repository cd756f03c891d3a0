"""The distributed swarm over real Zenoh sessions on loopback: one OS process per robot + the world.

Each test uses its own swarm id (the token the orphan scan looks for) and free 127.0.0.1 ports, and
checks that every process exited with code 0 and logged its zenoh session closing.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    swarm_cli,
    unique_swarm_id,
    wait_for_text,
    write_test_config,
)
from shared_runs import KILL_ROBOTS, KILL_STEPS, VICTIM
from typer.testing import CliRunner

from deploy.cli.app import app
from deploy.config import load_config, write_config
from deploy.runs.metrics import compute_metrics, metrics_json
from deploy.runs.recorder import read_recording
from deploy.sim.in_process import run_in_process

ROOT = Path(__file__).resolve().parents[1]
LOCALIZATION_KEYS = {
    "mean_error_m",
    "median_error_m",
    "max_final_error_m",
    "convergence_step",
    "robots",
    "identification",
    "converged_count",
}


def run_cli(args: list[str], timeout_s: float = 150.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        swarm_cli(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout_s
    )


@pytest.mark.slow
def test_swarm_run_equals_swarm_sim_bit_for_bit(tmp_path, model_path):
    swarm_id = unique_swarm_id("eq")
    # A generous round timeout: on a loaded 2-core machine a slow neighbour must not be marked
    # silent (the in-process reference never times out; any timeout would show in the counters
    # compared below). Fusion mode "coop" (the default) with every robot "tracking" from step 0,
    # so belief summaries travel on the wire and the range likelihood weighs particles in every
    # step.
    config_file = write_test_config(
        tmp_path / "run.toml",
        model_path,
        seed=3,
        steps=15,
        figures=True,  # the whole run folder, as a user gets it
        **{
            "world.n_robots": 5,
            "agent.filter.n_particles": 300,
            "agent.gossip_round_timeout_s": 5.0,
            "agent.fusion.mode": "coop",
            "agent.recovery.tracking_mass": 0.0,
            "agent.recovery.tracking_std_m": 10000.0,
            "agent.cooperation.max_belief_std_m": 10000.0,
            "agent.cooperation.min_confidence": 0.0,
            "agent.cooperation.tracking_likelihood_exponent": 0.5,
        },
    )
    out = tmp_path / "run"
    started = time.perf_counter()
    result = run_cli(
        ["run", "--config", str(config_file), "--out", str(out), "--swarm-id", swarm_id]
    )
    wall_s = time.perf_counter() - started
    assert result.returncode == 0, result.stdout + result.stderr
    assert_no_orphans(swarm_id)
    assert_sessions_closed(out / "logs", ["world"] + [f"agent_{i}" for i in range(5)])
    # printed for `swarm link`
    assert swarm_id in result.stderr and "tcp/127.0.0.1:" in result.stderr
    for name in (
        "metrics.json",
        "run.mcap",
        "trajectories.png",
        "particles.png",
        "errors.png",
        "config.json",
    ):
        assert (out / name).is_file(), name
    metrics_text = (out / "metrics.json").read_text()
    assert set(json.loads(metrics_text)) >= LOCALIZATION_KEYS

    config = load_config(out / "config.toml")
    assert config == load_config(config_file)
    reference = run_in_process(config, None, progress=False)
    # exact: same seeds, same float64 numbers on the wire, canonical fusion order, lockstep rounds
    assert metrics_text == metrics_json(compute_metrics(reference))
    distributed = read_recording(out / "run.mcap")
    assert distributed.n_steps == reference.n_steps == 15
    for name in (
        "est_poses",
        "est_covariances",
        "true_poses",
        "own_labels",
        "fused_labels",
        "adjacency",
        "alive",
    ):
        np.testing.assert_array_equal(
            getattr(distributed, name), getattr(reference, name), err_msg=name
        )
    assert distributed.fused_owners == reference.fused_owners
    assert distributed.gossip_counters == reference.gossip_counters
    assert sorted(distributed.particle_snapshots) == sorted(reference.particle_snapshots)
    for step, particles in reference.particle_snapshots.items():
        np.testing.assert_array_equal(distributed.particle_snapshots[step], particles)
    print(f"5-agent swarm run, 15 steps: {wall_s:.1f} s wall (process start-up included)")


@pytest.mark.slow
def test_agents_wait_for_a_late_world(kill_and_cut_run):
    """The agents of the shared run (tests/shared_runs.py) start WORLD_DELAY_S before their world:
    the run still goes to its end and everyone stops cleanly (agent VICTIM is SIGKILLed later in
    that run, for the test below; the others exit 0)."""
    run = kill_and_cut_run
    assert run.codes[0] == 0 and run.codes[1 + VICTIM] == -signal.SIGKILL, run.codes
    assert [c for i, c in enumerate(run.codes[1:]) if i != VICTIM] == [0] * (KILL_ROBOTS - 1)
    agents = [f"agent_{i}" for i in range(KILL_ROBOTS) if i != VICTIM]
    assert_sessions_closed(run.plan.log_dir, ["world", *agents])
    assert run.log.n_steps == KILL_STEPS


def test_sigkill_one_agent_the_others_go_on(kill_and_cut_run):
    run, log, victim = kill_and_cut_run, kill_and_cut_run.log, VICTIM
    codes = run.codes
    assert codes[1 + victim] == -signal.SIGKILL
    assert [c for i, c in enumerate(codes) if i != 1 + victim] == [0] * KILL_ROBOTS, codes
    assert_sessions_closed(
        run.plan.log_dir, ["world"] + [f"agent_{i}" for i in range(KILL_ROBOTS) if i != victim]
    )
    assert log.n_steps == KILL_STEPS and (run.plan.out_dir / "metrics.json").is_file()
    has_estimate = ~np.isnan(log.est_poses[..., 0])
    others = [i for i in range(KILL_ROBOTS) if i != victim]
    assert has_estimate[:, others].all()  # nobody else missed a step
    last_seen = int(np.flatnonzero(has_estimate[:, victim])[-1])
    killed_after = run.killed_after_step
    assert killed_after - 1 <= last_seen < KILL_STEPS - 1, (last_seen, killed_after)
    assert not log.alive[last_seen + 2 :, victim].any()  # removed from the world
    for k in range(last_seen + 2, KILL_STEPS):
        for i in others:
            assert victim not in log.fused_owners[k][i], (k, i, log.fused_owners[k][i])
    # it was fused before
    assert any(victim in log.fused_owners[k][i] for k in range(3) for i in others)
    assert f"agent {victim} is gone" in (run.plan.log_dir / "world.log").read_text()


def test_link_command_cuts_from_the_next_step(kill_and_cut_run):
    run, log = kill_and_cut_run, kill_and_cut_run.log
    everyone = tuple(range(KILL_ROBOTS))
    assert run.listed.ok and (0, 1) in run.listed.edges and run.listed.components == (everyone,)
    assert run.reply.ok and run.reply.cut_pairs == ((0, 1),) and run.reply.applies_from_step >= 4
    assert not run.bad.ok and "7" in run.bad.message
    first = run.reply.applies_from_step
    assert first + 2 <= run.killed_after_step  # the victim (robot 2) was alive at step `first`
    assert log.adjacency[first - 1, 0, 1] and not log.adjacency[first:, 0, 1].any()
    # 0 still hears 1 through 2 and 3 (two hops)
    assert log.fused_owners[first][0] == list(everyone)
    assert [e for e in log.link_events if e["action"] == "cut"] == [
        {"step": first, "action": "cut", "pair": [0, 1]}
    ]


@pytest.mark.slow
def test_ctrl_c_in_the_launcher_stops_everything(tmp_path, model_path):
    swarm_id = unique_swarm_id("int")
    config_file = write_test_config(
        tmp_path / "run.toml",
        model_path,
        steps=400,
        **{"world.n_robots": 3, "agent.filter.n_particles": 200},
    )
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        swarm_cli("run", "--config", str(config_file), "--out", str(out), "--swarm-id", swarm_id),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_text(out / "logs" / "world.log", "step 3:", 90.0, [launcher])
        launcher.send_signal(signal.SIGINT)
        _, stderr = launcher.communicate(timeout=30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 130, stderr
    assert "interrupted" in stderr
    assert_no_orphans(swarm_id)
    assert_sessions_closed(out / "logs", ["world", "agent_0", "agent_1", "agent_2"])
    partial = read_recording(out / "run.mcap")  # the steps done so far are kept
    assert 3 <= partial.n_steps < 400


def test_cli_refuses_oracle_and_explains_the_commands(model_path):
    runner = CliRunner()
    result = runner.invoke(app, ["run", "--fusion", "oracle", "--model", str(model_path)])
    assert result.exit_code == 2
    assert "oracle" in result.output and "swarm sim" in result.output
    help_text = runner.invoke(app, ["run", "--help"]).output
    for option in ("--robots", "--steps", "--mode", "--swarm-id", "--scenario"):
        assert option in help_text
    bad_mode = runner.invoke(app, ["run", "--mode", "fast", "--model", str(model_path)])
    assert bad_mode.exit_code == 2 and "lockstep" in bad_mode.output


def test_resolved_config_round_trips_through_toml(tmp_path):
    from deploy.config import RunConfig

    config = RunConfig().replace(
        **{
            "seed": 9,
            "world.n_robots": 4,
            "agent.fusion.mode": "nbc",
            "world.comm_range_m": 0.1 + 0.2,
            "agent.filter.n_particles": 321,
        }
    )
    write_config(config, tmp_path / "c.toml")
    assert load_config(tmp_path / "c.toml") == config


@pytest.mark.slow
def test_swarm_run_through_a_router_equals_swarm_sim(tmp_path, model_path):
    """`swarm run --topology router`: a `swarm router`, the world a peer of it, the agents its zenoh
    clients (one session each); the same numbers as in process."""
    import re

    from deploy.runtime.processes import pids_with_cmdline_containing

    swarm_id = unique_swarm_id("router")
    config_file = write_test_config(
        tmp_path / "c.toml",
        model_path,
        steps=6,
        **{"world.n_robots": 2, "agent.filter.n_particles": 200, "world.comm_range_m": 100.0},
    )
    out = tmp_path / "run"
    args = ["--config", str(config_file), "--out", str(out), "--swarm-id", swarm_id]
    result = run_cli(["run", *args, "--topology", "router"])
    assert result.returncode == 0, result.stdout + result.stderr
    router_at = re.search(r"topology: router at (tcp/127\.0\.0\.1:\d+)", result.stderr)
    assert router_at is not None, result.stderr
    assert_no_orphans(swarm_id)
    assert pids_with_cmdline_containing(router_at.group(1)) == []  # the router stopped too
    assert_sessions_closed(out / "logs", ["router", "world", "agent_0", "agent_1"])
    for i in range(2):  # zenoh clients of the router
        assert "client mode), swarm" in (out / "logs" / f"agent_{i}.log").read_text()
    log = read_recording(out / "run.mcap")
    assert log.fused_owners[-1] == [[0, 1], [0, 1]]  # the agents gossiped through the router
    reference = run_in_process(load_config(out / "config.toml"), None, progress=False)
    assert (out / "metrics.json").read_text() == metrics_json(compute_metrics(reference))
