"""Agent processes under bad conditions: garbage on their keys, a late or missing world, signals."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    start_swarm,
    swarm_cli,
    unique_swarm_id,
    wait_for_text,
    write_test_config,
)

from deploy.runs.recorder import read_recording
from deploy.runtime.processes import start_process, stop_processes

HERE = Path(__file__).resolve().parent


@pytest.mark.slow
def test_agent_fed_garbage_keeps_running_and_counts_drops(tmp_path, model_path):
    swarm_id = unique_swarm_id("junk")
    # realtime, 0.2 s period: the run lasts ~8 s whatever the machine, long enough for the garbage
    # (at 0.1 s three agents and the world on a loaded 2-core CI machine miss a quarter of their
    # periods without any garbage)
    plan, procs = start_swarm(
        tmp_path, model_path, swarm_id, steps=40, n_robots=3, mode="realtime", period_s=0.2
    )
    try:
        wait_for_text(plan.log_dir / "world.log", "step 2:", 90.0, procs)
        publisher = subprocess.run(
            [
                sys.executable,
                str(HERE / "garbage_publisher.py"),
                plan.world_endpoint,
                swarm_id,
                "1",
                "1.5",
                "7",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=HERE.parent,
        )
        assert publisher.returncode == 0, publisher.stdout + publisher.stderr
        assert procs[0].wait(timeout=90) == 0
    finally:
        codes = stop_processes(procs)
    assert codes == [0, 0, 0, 0], codes
    assert_no_orphans(swarm_id)
    assert_sessions_closed(plan.log_dir, ["world", "agent_0", "agent_1", "agent_2"])

    lines = dict(line.split(" ", 1) for line in publisher.stdout.splitlines())
    sent = int(lines["SENT"])
    counters = json.loads(lines["COUNTERS"])  # robot 1's first estimate after the garbage
    dropped = {name: value for name, value in counters.items() if name.startswith("drop_")}
    assert sent > 100
    assert dropped.get("drop_malformed_total", 0) > 0  # random bytes, on the frame and gossip keys
    assert dropped.get("drop_wrong_swarm_total", 0) > 0  # a valid frame of another swarm
    # gossip/99 in a 3-robot swarm: nobody listens to it, so it never reaches robot 1
    assert dropped.get("drop_id_out_of_range_total", 0) == 0
    assert dropped.get("drop_stale_frame_total", 0) > 0  # a well-formed frame of step 1, long past
    assert sum(dropped.values()) >= sent // 4  # roughly: everything it got is accounted for
    log_text = (plan.log_dir / "agent_1.log").read_text()
    assert "dropped message (malformed" in log_text
    # rate-limited, not one line per message
    assert log_text.count("dropped message (malformed") < 20
    log = read_recording(plan.out_dir / "run.mcap")
    assert log.n_steps == 40
    # realtime: an estimate may miss its period now and then
    assert np.isnan(log.est_poses).mean() < 0.1


def _seconds_between(log_text: str, first: str, then: str) -> float:
    """Seconds from the first log line containing ``first`` to the first one containing ``then``
    (the lines' own time stamps)."""
    from datetime import datetime

    def stamp(text: str) -> datetime:
        line = next(line for line in log_text.splitlines() if text in line)
        return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")

    return (stamp(then) - stamp(first)).total_seconds()


SIGNALS = (signal.SIGTERM, signal.SIGINT)


@dataclass
class LoneProcesses:
    """The shared window of the processes that reach no swarm: a dead endpoint, a world of another
    swarm id, a world whose agents never come (their exit codes, logs, ids and endpoints) and,
    while those wait for their timeouts, one agent per signal in SIGNALS (its exit code, log and
    swarm id)."""

    codes: list[int]
    text: dict[str, str]
    world_id: str
    other_id: str
    world_at: str
    dead_at: str
    signalled: dict[int, tuple[int, str, str]]


def _stop_agents_with_signals(tmp_path: Path, config_file: Path) -> dict:
    """One agent per signal in SIGNALS, all reaching nobody (port 9), started together; each is
    sent its signal once it waits for frames. Returns {signal: (exit code, log, swarm id)}."""
    ids = {sig: unique_swarm_id("sig") for sig in SIGNALS}
    logs = {sig: tmp_path / f"agent_sig{int(sig)}.log" for sig in SIGNALS}
    agents = {
        sig: start_process(
            swarm_cli(
                "agent",
                "--id",
                "0",
                "--swarm-id",
                ids[sig],
                "--config",
                str(config_file),
                "--connect",
                "tcp/127.0.0.1:9",
            ),
            logs[sig],
        )
        for sig in SIGNALS
    }
    try:
        codes = {}
        for sig, agent in agents.items():
            wait_for_text(logs[sig], "waiting for frames", 60.0, [agent])
            agent.send_signal(sig)
            codes[sig] = agent.wait(timeout=30)
    finally:
        stop_processes(list(agents.values()))
    return {sig: (codes[sig], logs[sig].read_text(), ids[sig]) for sig in SIGNALS}


@pytest.fixture(scope="module")
def lone_processes(tmp_path_factory, model_path) -> LoneProcesses:
    """One window of wall clock for both tests below: the signalled agents run while the three
    lone processes wait for their timeouts (started after the last one's first diagnosis,
    so they do not slow any)."""
    from protocol.zenoh_config import free_tcp_port

    tmp_path = tmp_path_factory.mktemp("lone")
    config_file = write_test_config(tmp_path / "c.toml", model_path, **{"world.n_robots": 2})
    world_id, other_id = unique_swarm_id("alone"), unique_swarm_id("other")
    world_at = f"tcp/127.0.0.1:{free_tcp_port()}"
    dead_at = f"tcp/127.0.0.1:{free_tcp_port()}"  # nothing listens there
    common = ["--config", str(config_file)]
    commands = {
        "dead": swarm_cli("agent", "--id", "1", "--swarm-id", world_id, "--connect", dead_at),
        "world": swarm_cli("world", "--listen", world_at, "--swarm-id", world_id),
        "wrong": swarm_cli("agent", "--id", "0", "--swarm-id", other_id, "--connect", world_at),
    }
    extra = {
        "dead": ["--world-timeout-s", "13"],
        # the world waits longer than the agents: the agent of another swarm id starts only once
        # the world listens (~9 s on a loaded 2-core machine) and must still find it 5 s later
        "world": ["--start-timeout-s", "20", "--out", str(tmp_path / "run")],
        "wrong": ["--world-timeout-s", "13"],
    }
    logs = {name: tmp_path / f"{name}.log" for name in commands}
    procs = []
    try:
        for name, command in commands.items():
            procs.append(start_process([*command, *common, *extra[name]], logs[name]))
            if name == "world":  # the agent of another swarm id comes when the world is there
                wait_for_text(logs[name], "zenoh session open", 60.0, procs[-1:])
        # the signalled agents start once the last lone process has said what it reaches (or
        # ended): their start-up then overlaps only its wait for the timeout
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and procs[-1].poll() is None:
            if " WARNING " in logs["wrong"].read_text(errors="replace"):
                break
            time.sleep(0.1)
        signalled = _stop_agents_with_signals(tmp_path, config_file)
        codes = [proc.wait(timeout=90) for proc in procs]
    finally:
        stop_processes(procs)
    text = {name: path.read_text() for name, path in logs.items()}
    return LoneProcesses(codes, text, world_id, other_id, world_at, dead_at, signalled)


@pytest.mark.slow
def test_a_node_that_reaches_nobody_or_the_wrong_swarm_says_so_within_10_s(lone_processes):
    """A dead endpoint, a world of another swarm id, a world whose agents never come: each process
    says what it waits for, where, and what it reaches, in one line within 10 s, keeps trying, and
    gives up where documented (--world-timeout-s, --start-timeout-s) with the same diagnosis."""
    run = lone_processes
    text, world_id, other_id = run.text, run.world_id, run.other_id
    world_at, dead_at = run.world_at, run.dead_at
    assert run.codes == [1, 1, 1], (run.codes, text)
    opened = "zenoh session open"
    expected = {
        "dead": f"no world of swarm '{world_id}' after 5 s: no zenoh node answers at {dead_at}",
        "wrong": f"none holds the world token of swarm '{other_id}' (another --swarm-id?",
        "world": f"0 of 2 agents of swarm '{world_id}' up, missing robot ids [0, 1]",
    }
    for name, line in expected.items():
        assert line in text[name], (name, text[name])
        assert _seconds_between(text[name], opened, line) <= 10.0, text[name]
    assert "1 zenoh peer(s) and 0 router(s) reached (--connect " + world_at in text["wrong"]
    # the error line says it too
    gave_up = f"no world process seen on swarm '{world_id}' within 13 s: no zenoh node answers at "
    assert gave_up + dead_at in text["dead"], text["dead"]
    assert "only 0 of 2 agents came up within 20 s" in text["world"]
    for name in expected:
        assert "zenoh session closed" in text[name] and "Traceback" not in text[name]
    assert_no_orphans(world_id)
    assert_no_orphans(other_id)


@pytest.mark.parametrize("sig", SIGNALS)
def test_agent_stops_cleanly_on_a_signal(lone_processes, sig):
    code, log_text, swarm_id = lone_processes.signalled[sig]
    assert code == 0, log_text
    assert "zenoh session closed" in log_text
    assert_no_orphans(swarm_id)


@pytest.mark.slow
def test_agents_stop_when_the_world_dies(tmp_path, model_path):
    swarm_id = unique_swarm_id("orphan")
    plan, procs = start_swarm(tmp_path, model_path, swarm_id, steps=2000, n_robots=2)
    try:
        wait_for_text(plan.log_dir / "world.log", "step 3:", 90.0, procs)
        procs[0].send_signal(signal.SIGKILL)
        agent_codes = [p.wait(timeout=30) for p in procs[1:]]
    finally:
        stop_processes(procs)
    assert agent_codes == [0, 0]
    assert_no_orphans(swarm_id)
    assert_sessions_closed(plan.log_dir, ["agent_0", "agent_1"])
    assert "world's liveliness token went away" in (plan.log_dir / "agent_0.log").read_text()
