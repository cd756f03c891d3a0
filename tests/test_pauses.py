"""Pauses (SIGSTOP / SIGCONT) in one short realtime swarm shared by every check here.

Timeline (3 robots, period PERIOD_S, lease LEASE_S): agent 2 is paused for 15 s (beyond the
lease: removed, readmitted, and it re-localizes from scratch); meanwhile agent 1 is paused for 2 s
and later for 6 s (within the lease: it stays in, and skips the frames it was too late for, their
motion applied); then the world itself is paused for 6 s (its clock starts again; nobody is
removed). The run must complete, every process exit 0, nothing be left running, and no log hold
a traceback.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import time

import numpy as np
import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    start_swarm,
    unique_swarm_id,
    wait_for_text,
)

from agent.classifier import default_model_path
from deploy.runs.recorder import read_recording
from deploy.runtime.processes import stop_processes

pytestmark = pytest.mark.slow  # every check reads one 30 s realtime run

PERIOD_S = 0.25
LEASE_S = 8.0  # 2 s and 6 s pauses are within it, 15 s beyond it
STEPS = 72  # 13.5 s of steps before the world's 6 s pause, 4 s after it
PAUSE_AT_STEP = 6
SKIPPED = re.compile(r"behind the world: (\d+) frame\(s\) of steps (\d+)\.\.(\d+) skipped")


def current_step(world_log) -> int:
    steps = re.findall(r"step (\d+): \d+/\d+ estimates", world_log.read_text())
    return int(steps[-1]) if steps else -1


@pytest.fixture(scope="module")
def paused_run(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("pauses")
    swarm_id = unique_swarm_id("pause")
    plan, procs = start_swarm(
        tmp_path,
        default_model_path(),  # the shipped model: no torch import for an untrained one
        swarm_id,
        steps=STEPS,
        n_robots=3,
        lease_s=LEASE_S,
        mode="realtime",
        period_s=PERIOD_S,
        **{"agent.gossip_round_timeout_s": 0.5},
    )
    world, agent_1, agent_2 = procs[0], procs[2], procs[3]
    world_log = plan.log_dir / "world.log"
    at = {}  # what -> the world's step when it happened

    def pause(proc, what):
        os.kill(proc.pid, signal.SIGSTOP)
        at[what] = current_step(world_log)

    def resume(proc, what):
        os.kill(proc.pid, signal.SIGCONT)
        at[what] = current_step(world_log)

    try:
        wait_for_text(world_log, f"step {PAUSE_AT_STEP}:", 120, procs)
        started = time.monotonic()
        schedule = [
            (0.0, pause, agent_2, "agent 2 paused"),
            (0.0, pause, agent_1, "agent 1 paused"),
            (2.0, resume, agent_1, "agent 1 resumed"),
            (3.5, pause, agent_1, "agent 1 paused again"),
            (9.5, resume, agent_1, "agent 1 resumed again"),
            (12.0, pause, world, "world paused"),  # agent 2 is out since ~LEASE_S
            (15.0, resume, agent_2, "agent 2 resumed"),  # it reconnects when the world is back
            (18.0, resume, world, "world resumed"),
        ]
        for when_s, action, proc, what in schedule:
            time.sleep(max(0.0, started + when_s - time.monotonic()))
            action(proc, what)
        world.wait(timeout=120)
    finally:
        for proc in procs:  # never leave a stopped process behind
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
        codes = stop_processes(procs)
    logs = {p.stem: p.read_text(errors="replace") for p in plan.log_dir.glob("*.log")}
    return {
        "plan": plan,
        "swarm_id": swarm_id,
        "codes": codes,
        "at": at,
        "logs": logs,
        "recording": read_recording(plan.out_dir / "run.mcap"),
        "membership": json.loads((plan.out_dir / "membership.json").read_text()),
        "metrics": json.loads((plan.out_dir / "metrics.json").read_text()),
    }


def test_the_run_completes_and_stops_cleanly(paused_run):
    assert paused_run["codes"] == [0, 0, 0, 0], paused_run["logs"]["world"][-3000:]
    assert_no_orphans(paused_run["swarm_id"])
    assert_sessions_closed(paused_run["plan"].log_dir, ["world", "agent_0", "agent_1", "agent_2"])
    for name, text in paused_run["logs"].items():
        assert "Traceback" not in text, f"{name}.log:\n{text[-3000:]}"
    metrics = paused_run["metrics"]
    assert metrics["steps"] == STEPS and metrics["partial"] is False


def test_pauses_within_the_lease_skip_frames_and_keep_the_robot(paused_run):
    at, log = paused_run["at"], paused_run["logs"]["agent_1"]
    skips = [(int(n), int(a), int(b)) for n, a, b in SKIPPED.findall(log)]
    for paused, resumed in (
        ("agent 1 paused", "agent 1 resumed"),
        ("agent 1 paused again", "agent 1 resumed again"),
    ):
        gone = at[resumed] - at[paused]  # steps the world made meanwhile
        # the frames of the pause, skipped on resuming: their motion applied in order. Zenoh may
        # hand the resumed process its queued frames in more than one batch; between two batches
        # the newest frame in hand is looked at as usual (one frame)
        batches = sorted(
            (s for s in skips if at[paused] <= s[1] <= at[resumed] + 2), key=lambda s: s[1]
        )
        assert batches, (skips, at)
        first, last = batches[0][1], batches[-1][2]
        # (a frame or two already in hand when it stopped is looked at as usual)
        assert first <= at[paused] + 4 and last >= at[resumed] - 2, (skips, at)
        assert all(n == b - a + 1 for n, a, b in batches), (skips, at)
        assert all(later[1] - earlier[2] == 2 for earlier, later in itertools.pairwise(batches))
        covered = sum(n for n, _, _ in batches) + len(batches) - 1
        assert covered >= gone - 4, (skips, at)  # every frame arrived
    assert "1" not in paused_run["membership"]["robots"]  # never removed
    recording = paused_run["recording"]
    assert recording.alive[:, 1].all()
    # on time again within 1 s (it first works through the frames queued while it was stopped)
    back = slice(at["agent 1 resumed again"] + 4, at["world paused"])
    assert np.isfinite(recording.est_poses[back, 1]).mean() > 0.8, recording.est_poses[:, 1, 0]


def test_a_pause_beyond_the_lease_removes_and_readmits_the_robot(paused_run):
    at, membership = paused_run["at"], paused_run["membership"]
    (gap,) = membership["robots"]["2"]
    assert at["agent 2 paused"] < gap["left_after_step"] < at["agent 2 resumed"], (gap, at)
    assert gap["readmitted_at_step"] == gap["token_back_at_step"] + 1
    assert gap["readmitted_at_step"] <= at["world paused"] + 10  # back ~1 s after the world
    world_log = paused_run["logs"]["world"]
    assert "agent 2 is gone (liveliness token lost)" in world_log
    assert "robot 2 readmitted" in world_log
    recording = paused_run["recording"]
    away = slice(gap["left_after_step"] + 1, gap["readmitted_at_step"])
    assert (
        not recording.alive[away, 2].any() and recording.alive[gap["readmitted_at_step"] :, 2].all()
    )
    back = gap["readmitted_at_step"] + 4
    assert np.isfinite(recording.est_poses[back:, 2]).mean() > 0.8
    # what the world sent it before removing it is lost: its motion is unknown, so it starts
    # again from a global cloud (as a restarted robot does)
    agent_log = paused_run["logs"]["agent_2"]
    assert "never arrived" in agent_log and "re-localizing from scratch" in agent_log
    first = gap["readmitted_at_step"] + int(
        np.argmax(recording.status[gap["readmitted_at_step"] :, 2] >= 0)
    )
    assert recording.status[first, 2] == 0  # STATUSES[0] == "global"


def test_the_others_are_not_held_up_by_a_paused_neighbour(paused_run):
    """Robot 0 keeps its estimates on time while robots 1 and 2 are paused (a round does not wait
    for a neighbour that went silent until it speaks again)."""
    at, recording = paused_run["at"], paused_run["recording"]
    during = slice(at["agent 2 paused"] + 4, at["world paused"])
    assert np.isfinite(recording.est_poses[during, 0, 0]).mean() > 0.8
    assert "gossip_not_waited" not in paused_run["logs"]["agent_0"]  # a counter, not a log line


def test_a_paused_world_restarts_its_clock_and_loses_nobody(paused_run):
    at, world_log = paused_run["at"], paused_run["logs"]["world"]
    found = re.findall(r"step (\d+): the world is ([\d.]+) s behind its clock", world_log)
    assert len(found) == 1, found
    step, late_s = int(found[0][0]), float(found[0][1])
    # the step in progress when it stopped ends on resuming; the next one finds the clock late
    assert at["world paused"] < step <= at["world paused"] + 3 and 5.0 < late_s < 8.0, found
    recording = paused_run["recording"]
    counters = recording.gossip_counters[step]
    assert counters["world_clock_resets"] == 1
    # no rush through the missed steps: the steps after the pause have their estimates
    after = slice(step + 2, min(step + 12, STEPS))
    assert np.isfinite(recording.est_poses[after, :, 0]).mean() > 0.8
    # within the lease: the agents kept the world's token, nobody was removed for it (agent 2
    # lost it once, in its own pause beyond the lease)
    for name in ("agent_0", "agent_1"):
        assert "the world's liveliness token went away" not in paused_run["logs"][name]
    assert set(paused_run["membership"]["robots"]) == {"2"}
