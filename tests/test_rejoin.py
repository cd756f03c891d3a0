"""Rejoin: an agent killed with SIGKILL and restarted with the same id is readmitted and counted
again.

Also the world's membership bookkeeping (deploy.runtime.membership) and SwarmWorld.readmit_agent on
hand-built sequences.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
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

from deploy.runtime.membership import Membership
from deploy.runtime.processes import start_process, stop_processes

LOG = logging.getLogger("test")
PRELOADED = Path(__file__).with_name("preloaded_agent.py")


class _World:
    def __init__(self, n: int) -> None:
        self.agents = list(range(n))

    def remove_agent(self, i: int) -> None:
        self.agents.remove(i)

    def readmit_agent(self, i: int) -> None:
        self.agents = sorted([*self.agents, i])


def test_membership_removes_then_readmits_at_the_next_step():
    world, members = _World(3), Membership()
    members.token_lost(1, 9)
    assert members.end_of_step(world, 9, LOG) == ([1], [])
    assert world.agents == [0, 2]
    assert members.token_back(1, 12) is True
    assert members.token_back(0, 12) is False  # a token that never went away is no return
    assert members.end_of_step(world, 12, LOG) == ([], [1])
    assert world.agents == [0, 1, 2]
    assert members.to_dict() == {
        "robots": {
            "1": [
                {
                    "left_after_step": 9,
                    "token_back_at_step": 12,
                    "readmitted_at_step": 13,
                    "gap_steps": 3,
                }
            ]
        },
        "left": 1,
        "rejoined": 1,
    }


def test_membership_a_return_that_dies_again_is_not_readmitted():
    world, members = _World(2), Membership()
    members.token_lost(0, 3)
    members.end_of_step(world, 3, LOG)
    members.token_back(0, 5)
    members.token_lost(0, 5)
    assert members.end_of_step(world, 5, LOG) == ([], [])
    assert world.agents == [1]
    members.token_back(0, 6)
    assert members.end_of_step(world, 6, LOG) == ([], [0])


def test_swarm_world_readmit_agent_restores_observations_and_links():
    from world.config import WorldConfig
    from world.default_map import default_city
    from world.env import SwarmWorld

    world = SwarmWorld(default_city(), WorldConfig(n_robots=3))
    world.reset(1)
    world.remove_agent(1)
    assert sorted(world.step()) == [0, 2]
    with pytest.raises(ValueError, match="in the world already"):
        world.readmit_agent(0)
    world.readmit_agent(1)
    observations = world.step()
    assert sorted(observations) == [0, 1, 2]
    assert world.ground_truth().alive.tolist() == [True, True, True]


def _estimates_per_step(world_log: str) -> dict[int, tuple[int, int]]:
    return {
        int(k): (int(a), int(b))
        for k, a, b in re.findall(r"step (\d+): (\d+)/(\d+) estimates", world_log)
    }


@pytest.mark.slow
def test_sigkilled_agent_restarted_is_readmitted_within_two_steps(tmp_path, model_path):
    from deploy.runs.recorder import read_recording
    from deploy.runtime.launcher import agent_command

    swarm_id = unique_swarm_id("rejoin")
    steps, kill_at = 150, 5  # margin: a loaded machine may poll the log late
    # the world first, waiting for its agents; they start once the restart is preloaded, so the
    # steps left after the kill never depend on how long the preload took
    plan, procs = start_swarm(
        tmp_path,
        model_path,
        swarm_id,
        steps=steps,
        n_robots=3,
        lease_s=1.0,
        world_first=True,
        with_agents=False,
    )
    go_file = tmp_path / "go"
    # the same `swarm agent` command line, its imports done in advance (a restart then takes ~1 s)
    restart = agent_command(plan, 1, 1.0)
    assert restart[1:3] == ["-m", "deploy"]
    restarted = start_process(
        [restart[0], str(PRELOADED), str(go_file), "--", *restart[3:]],
        plan.log_dir / "agent_1b.log",
    )
    world, agents = procs[0], []
    try:
        wait_for_text(plan.log_dir / "agent_1b.log", "PRELOADED", 120, [restarted])
        agents = start_agents(plan, 3, 1.0)
        procs = [world, *agents, restarted]
        world_log = plan.log_dir / "world.log"
        wait_for_text(world_log, f"step {kill_at}: 3/3 estimates", 120, procs[:1])
        os.kill(procs[2].pid, signal.SIGKILL)  # agent 1
        procs[2].wait(timeout=10)
        wait_for_text(world_log, "agent 1 is gone", 20, procs[:1])
        go_file.touch()
        assert procs[0].wait(timeout=150) == 0, world_log.read_text()[-3000:]
        for agent in procs[1:]:  # they stop on the world's stop message, a moment after it
            agent.wait(timeout=30)
    finally:
        codes = stop_processes([world, *agents, restarted])
    assert codes[2] == -signal.SIGKILL and codes[1] == codes[3] == codes[4] == 0, codes
    assert_no_orphans(swarm_id)
    assert_sessions_closed(plan.log_dir, ["world", "agent_0", "agent_2", "agent_1b"])
    membership = json.loads((plan.out_dir / "membership.json").read_text())
    (gap,) = membership["robots"]["1"]
    assert gap["left_after_step"] >= kill_at
    assert gap["readmitted_at_step"] - gap["token_back_at_step"] == 1  # the next step
    assert gap["readmitted_at_step"] < steps - 5, (
        "the restarted agent came back too late to test anything"
    )
    counts = _estimates_per_step(world_log.read_text())
    back = gap["readmitted_at_step"]
    # the step it was away in: no estimate from it (it may have come back within that very step)
    assert counts[back - 1][0] == 2 and all(counts[k] == (3, 3) for k in range(back, steps)), counts
    recording = read_recording(plan.out_dir / "run.mcap")
    assert (
        recording.alive[back:, 1].all()
        and not recording.alive[gap["left_after_step"] + 1 : back, 1].any()
    )
    assert np.isfinite(recording.est_poses[back:, 1]).all()
    log_b = (plan.log_dir / "agent_1b.log").read_text()
    # it listened to nobody before its first frame (step `back`): nothing of an earlier step or
    # of the far future reaches it; under load a neighbour's last message of step k may still come
    # in after our frame k + 1 (another link than the world's): one step late at most, never older
    assert "far_future_gossip" not in log_b, log_b[-2000:]
    late = [
        (int(s), int(c))
        for s, c in re.findall(
            r"stale_gossip, \d+ so far\): gossip of step (\d+) from \d+ at step (\d+)", log_b
        )
    ]
    assert all(s >= back and c - s == 1 for s, c in late), late
    assert "buffered gossip of step" not in log_b, log_b[-2000:]
