"""Swarm runs that several tests read (one run, many checks): session fixtures of conftest.py."""

from __future__ import annotations

import signal
from dataclasses import dataclass
from pathlib import Path

from helpers_processes import assert_no_orphans, start_swarm, unique_swarm_id, wait_for_text

from deploy.runs.recorder import read_recording
from deploy.runtime.processes import stop_processes

# One 4-robot swarm serves three tests of test_distributed.py (one process start-up instead of
# three; one file, so that the suite's `--dist loadfile` runs it once): the agents start first and
# the world WORLD_DELAY_S later (the agents wait for a late world); at step 3 the fixture lists the
# links and cuts 0-1 over the link command (a bad cut too) (the cut applies from the next step), and
# two steps after the cut applies (at step 8 at the earliest) it SIGKILLs agent 2 (the others go
# on). Comm range 100 m: every robot hears every other, so the cut shows in the graph and 0 still
# hears 1 through 2 and 3 (two hops).
KILL_ROBOTS, KILL_STEPS, VICTIM = 4, 30, 2
WORLD_DELAY_S = 4.0


@dataclass
class KillAndCutRun:
    """What the shared run did and what it left: the replies of the link commands, the exit
    codes, the plan (log and run folders) and the recording."""

    plan: object
    listed: object
    reply: object
    bad: object
    killed_after_step: int
    codes: list[int]
    log: object


def run_kill_and_cut(tmp_dir: Path, model_path: Path) -> KillAndCutRun:
    """The shared run described above (conftest.py's session fixture ``kill_and_cut_run``)."""
    from deploy.runtime.link_client import send_link_command
    from protocol import LinkCommand

    swarm_id = unique_swarm_id("killcut")
    plan, procs = start_swarm(
        tmp_dir,
        model_path,
        swarm_id,
        steps=KILL_STEPS,
        n_robots=KILL_ROBOTS,
        world_delay_s=WORLD_DELAY_S,
        **{"world.comm_range_m": 100.0},
    )
    try:
        wait_for_text(plan.log_dir / "world.log", "step 3:", 90.0, procs)
        listed = send_link_command(
            plan.world_endpoint, swarm_id, LinkCommand(swarm_id=swarm_id, action="list")
        )
        reply = send_link_command(
            plan.world_endpoint,
            swarm_id,
            LinkCommand(swarm_id=swarm_id, action="cut", pairs=((1, 0),)),
        )
        bad = send_link_command(
            plan.world_endpoint,
            swarm_id,
            LinkCommand(swarm_id=swarm_id, action="cut", pairs=((0, 7),)),
        )
        # the victim is still there when the cut applies (the two-hop check below needs it)
        killed_after_step = max(8, reply.applies_from_step + 2)
        wait_for_text(plan.log_dir / "world.log", f"step {killed_after_step}:", 90.0, procs)
        procs[1 + VICTIM].send_signal(signal.SIGKILL)
        assert procs[0].wait(timeout=90) == 0
    finally:
        codes = stop_processes(procs)
    assert_no_orphans(swarm_id)
    log = read_recording(plan.out_dir / "run.mcap")
    return KillAndCutRun(plan, listed, reply, bad, killed_after_step, codes, log)
