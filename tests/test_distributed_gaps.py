"""Scheduled link commands, realtime catch-up, the module entry point and LinkOverrides' accessors.

Swarm tests start real OS processes over Zenoh on loopback (unique swarm id, free ports) and check
that every process exits with code 0 and nothing is left running.
"""

from __future__ import annotations

import ast
import re
import runpy
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    start_agents,
    start_swarm,
    unique_swarm_id,
    wait_for_text,
)
from typer.testing import CliRunner

from deploy.cli.app import app
from deploy.config import load_config, load_scenario
from deploy.runs.recorder import read_recording
from deploy.runtime.link_client import LinkClientError, send_link_command
from deploy.runtime.link_commands import events_of_command, link_command
from deploy.runtime.processes import stop_processes
from deploy.sim.in_process import run_in_process
from protocol import LinkCommand
from world.comm_graph import LinkOverrides

runner = CliRunner()


# ---- LinkOverrides accessors --------------------------------------------------------------------
def test_link_overrides_accessors_report_cuts_and_groups_with_the_rest():
    links = LinkOverrides(5)
    assert links.cut_pairs() == () and links.partition_groups() == ()
    links.cut(4, 1)
    links.cut(0, 2)
    links.partition([[3]])  # one group: the rest is the other
    assert links.cut_pairs() == ((0, 2), (1, 4))
    assert links.partition_groups() == ((0, 1, 2, 4), (3,))
    links.restore(3, 0)
    assert links.restored_pairs() == ((0, 3),)
    links.heal()
    assert (
        links.cut_pairs() == () and links.partition_groups() == () and links.restored_pairs() == ()
    )


def test_commands_and_scenario_events_are_the_same_events():
    events = load_scenario(
        Path(__file__).parents[1] / "deploy/scenarios/partition_heal.toml", 5, 400
    )
    again = [
        e
        for event in events
        for e in events_of_command(link_command(event, "demo", event.step), event.step)
    ]
    assert again == events


# ---- the module entry point ---------------------------------------------------------------------
def test_python_m_deploy_cli_runs_the_app(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["deploy.cli.app", "--help"])
    monkeypatch.delitem(sys.modules, "deploy.cli.app", raising=False)
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_module("deploy.cli.app", run_name="__main__")
    assert exit_info.value.code == 0 and "Usage" in capsys.readouterr().out


def test_period_needs_realtime_mode(model_path):
    result = runner.invoke(app, ["run", "--period-s", "0.2", "--model", str(model_path)])
    assert result.exit_code == 2 and "--mode realtime" in result.output
    result = runner.invoke(
        app, ["run", "--mode", "realtime", "--period-s", "-1", "--model", str(model_path)]
    )
    assert result.exit_code == 2 and "--period-s" in result.output


def test_topology_auto_picks_the_router_above_the_threshold_and_bad_choices_are_one_line(
    tmp_path, model_path
):
    from deploy.config import RunConfig
    from deploy.runtime.launcher import (
        ROUTER_ABOVE_ROBOTS,
        agent_command,
        choose_topology,
        plan_launch,
        world_command,
    )

    assert choose_topology("auto", ROUTER_ABOVE_ROBOTS) == "peer"
    assert choose_topology("auto", ROUTER_ABOVE_ROBOTS + 1) == "router"
    assert choose_topology("peer", 50) == "peer" and choose_topology("router", 2) == "router"
    config = RunConfig().replace(**{"world.n_robots": 3})
    plan = plan_launch(config, tmp_path, "t", topology="router")
    assert plan.router_endpoint not in (None, plan.world_endpoint)
    agent = agent_command(plan, 2, None)
    assert agent[agent.index("--connect") + 1] == plan.router_endpoint and "--client" in agent
    assert "--listen" not in agent
    world = world_command(plan, "lockstep", None, None)
    assert world[world.index("--connect") + 1] == plan.router_endpoint
    with pytest.raises(ValueError, match="peer"):
        plan_launch(config, tmp_path, "t", faults=True, topology="router")
    for args, message in (
        (["--topology", "star"], "--topology must be one of auto, peer, router"),
        (["--topology", "router", "--faults", str(tmp_path / "f.toml")], "--faults puts"),
    ):
        result = runner.invoke(app, ["run", "--model", str(model_path), *args])
        assert result.exit_code == 2 and message in result.output, result.output


# ---- swarms -------------------------------------------------------------------------------------
# the world first (its link queryable answers while it waits for the agents); a 5 s lease and a
# 5 s round timeout
GAPS_RUN = {
    "lease_s": 5.0,
    "world_first": True,
    "agent.filter.n_particles": 100,
    "agent.gossip_round_timeout_s": 5.0,
}


def _ask(plan, swarm_id, command, procs, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return send_link_command(plan.world_endpoint, swarm_id, command, timeout_s=2.0)
        except LinkClientError:
            assert procs[0].poll() is None and time.monotonic() < deadline, (
                "the world never answered"
            )
            time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_played_scenario_applies_at_its_steps_like_the_in_process_scenario(tmp_path, model_path):
    swarm_id = unique_swarm_id("play")
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(
        '[[event]]\nstep = 3\naction = "partition"\ngroups = [[0]]\n'  # one group
        '[[event]]\nstep = 5\naction = "cut"\npair = [1, 2]\n'
        '[[event]]\nstep = 8\naction = "heal"\n'
    )
    plan, procs = start_swarm(
        tmp_path,
        model_path,
        swarm_id,
        steps=30,
        n_robots=3,
        with_agents=False,
        **GAPS_RUN,
        # each robot hears every robot of its component directly: a 1-hop horizon
        # (agent/gossip.py) changes no entry, so this run also checks the horizon's messages (one
        # per robot and step, done with its entry) over the wire against the in-process gossip
        **{"world.comm_range_m": 100.0, "agent.gossip_max_hops": 1},
    )
    config = load_config(tmp_path / "swarm.toml")
    try:
        _ask(plan, swarm_id, LinkCommand(swarm_id, "list"), procs)
        played = runner.invoke(
            app,
            [
                "link",
                "play",
                str(scenario),
                "--swarm-id",
                swarm_id,
                "--connect",
                plan.world_endpoint,
            ],
        )
        assert played.exit_code == 0, played.output
        assert "step 3: partition -> applies from step 3" in played.output
        procs += start_agents(plan, 3, GAPS_RUN["lease_s"])
        wait_for_text(plan.log_dir / "world.log", "step 6:", 60.0, procs)
        past = _ask(plan, swarm_id, LinkCommand(swarm_id, "cut", pairs=((0, 1),), at_step=2), procs)
        assert not past.ok and "in the past" in past.message and "step 2" in past.message
        assert procs[0].wait(timeout=60) == 0
    finally:
        codes = stop_processes(procs)
    assert codes == [0, 0, 0, 0], codes
    assert_no_orphans(swarm_id)
    assert_sessions_closed(plan.log_dir, ["world", "agent_0", "agent_1", "agent_2"])
    distributed = read_recording(plan.out_dir / "run.mcap")
    reference = run_in_process(config, None, progress=False, events=load_scenario(scenario, 3, 30))
    assert distributed.components == reference.components
    assert distributed.components[3] == [[0], [1, 2]] and distributed.components[5] == [
        [0],
        [1],
        [2],
    ]
    assert distributed.components[8] == [[0, 1, 2]]
    assert distributed.link_events == reference.link_events
    assert distributed.fused_owners == reference.fused_owners
    assert distributed.gossip_counters == reference.gossip_counters
    assert {c["gossip_rounds"] for c in distributed.gossip_counters} == {1}  # the horizon's one
    np.testing.assert_array_equal(distributed.est_poses, reference.est_poses)


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_realtime_run_keeps_up_and_a_stalled_agent_skips_stale_frames(tmp_path, model_path):
    swarm_id = unique_swarm_id("rt")
    steps, period_s = 40, 0.5
    plan, procs = start_swarm(
        tmp_path,
        model_path,
        swarm_id,
        steps=steps,
        n_robots=5,
        mode="realtime",
        period_s=period_s,
        **GAPS_RUN,
    )
    victim = 3
    try:
        wait_for_text(plan.log_dir / "world.log", "step 15:", 60.0, procs)
        procs[1 + victim].send_signal(signal.SIGSTOP)  # the robot's computer stalls for ~5 periods
        time.sleep(5 * period_s)
        procs[1 + victim].send_signal(signal.SIGCONT)
        assert procs[0].wait(timeout=60) == 0
    finally:
        procs[1 + victim].send_signal(signal.SIGCONT)
        codes = stop_processes(procs)
    assert codes == [0] * 6, codes
    assert_no_orphans(swarm_id)
    log = read_recording(plan.out_dir / "run.mcap")
    assert log.n_steps == steps
    has_estimate = ~np.isnan(log.est_poses[..., 0])
    # one line per step, a digit per robot (1: its estimate came on time)
    matrix = "\n".join(
        f"{k:3d} " + "".join(map(str, row)) for k, row in enumerate(has_estimate * 1)
    )
    # before the stall: (almost) on time. Step 0 is left out: each agent declares its subscribers
    # for its first neighbours when the first frame comes, and waits for theirs
    assert has_estimate[1:12].mean() >= 0.9, matrix
    assert has_estimate[steps - 10 :].all(), matrix  # after it: everyone caught up
    # the stall costs its own ~5 periods (its neighbours wait), no more
    assert has_estimate.mean() > 0.75
    assert log.gossip_counters[-1]["world_agent_frames_skipped"] >= 2, log.gossip_counters[-1]
    per_agent = re.search(
        r"frames skipped per agent (\{.*\})", (plan.log_dir / "world.log").read_text()
    )
    assert per_agent and ast.literal_eval(per_agent.group(1))[victim] >= 2, per_agent
