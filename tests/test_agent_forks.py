"""The agent fork server (deploy/runtime/agent_forks.py): forked agents look and stop like exec'd
ones; its wire and its failures are clear.

One fork server is shared by the tests that fork (its imports are most of its cost)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers_processes import assert_no_orphans, unique_swarm_id

from deploy.runtime.agent_forks import (
    EXIT_UNKNOWN,
    READY_LINE,
    AgentForkServer,
    ForkServerError,
)
from deploy.runtime.launcher import agent_command_line
from deploy.runtime.processes import stop_processes
from protocol.zenoh_config import free_tcp_port

STARTED = []  # every waiting agent the tests fork: stopped at the end whatever a test left


@pytest.fixture(scope="module")
def forks(tmp_path_factory):
    log = tmp_path_factory.mktemp("forks") / "agent_forks.log"
    server = AgentForkServer(log, swarm_id="tests")
    yield server
    stop_processes(STARTED)
    server.close()


def _waiting_agent(forks, tmp_path: Path, swarm_id: str):
    """An agent pointed at an endpoint where nobody listens: it waits for frames until stopped."""
    argv = ["--id", "0", "--connect", f"tcp/127.0.0.1:{free_tcp_port()}"]
    argv += ["--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--swarm-id", swarm_id]
    title = " ".join(agent_command_line(argv))
    proc = forks.start(argv, title, tmp_path / "agent_0.log")
    STARTED.append(proc)
    return proc, title


def _wait_for(predicate, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_a_forked_agent_has_its_own_session_title_and_log_and_stops_cleanly(forks, tmp_path):
    swarm_id = unique_swarm_id("forks")
    proc, title = _waiting_agent(forks, tmp_path, swarm_id)
    log = tmp_path / "agent_0.log"
    _wait_for(lambda: "waiting for frames" in (log.read_text() if log.is_file() else ""))
    cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    assert cmdline == title  # what `ps`, the benches and the orphan scans see
    assert os.getpgid(proc.pid) == proc.pid  # its own process group: a group signal reaches it
    assert os.getsid(proc.pid) == proc.pid
    assert proc.poll() is None
    assert stop_processes([proc]) == [0]  # SIGINT: the agent's clean stop, exit code 0
    assert "zenoh session closed" in log.read_text()
    assert_no_orphans(swarm_id)


def test_exit_codes_are_popens_bad_arguments_2_a_kill_negative(forks, tmp_path):
    bad = forks.start(["--id", "nope"], "agent with a bad id", tmp_path / "bad.log")
    assert bad.wait(timeout=30) == 2
    assert (tmp_path / "bad.log").read_text().startswith("error: argument --id")
    proc, _ = _waiting_agent(forks, tmp_path, unique_swarm_id("forks"))
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=0.05)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL
    assert proc.returncode == -signal.SIGKILL


def test_bad_request_lines_get_an_error_reply_and_the_server_goes_on(tmp_path):
    server = subprocess.Popen(
        [sys.executable, "-m", "deploy.runtime.agent_forks", "--swarm-id", "x"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert server.stdout.readline().decode().strip() == READY_LINE
    bad = [b"not json", b'{"argv": "not a list", "title": "t", "log": "l"}', b"[1, 2]", b"{}"]
    server.stdin.write(b"\n".join(bad) + b"\n")
    server.stdin.close()
    replies = [json.loads(line) for line in server.stdout]
    assert len(replies) == len(bad)
    assert all(set(reply) == {"error"} for reply in replies)
    assert server.wait(timeout=30) == 0  # end of input, no children: it exits


def test_a_dead_server_is_a_clear_error_and_its_agents_still_stop(tmp_path):
    server = AgentForkServer(tmp_path / "agent_forks.log", swarm_id="x")
    swarm_id = unique_swarm_id("forks")
    proc, _ = _waiting_agent(server, tmp_path, swarm_id)
    try:
        log = tmp_path / "agent_0.log"
        _wait_for(lambda: "waiting for frames" in (log.read_text() if log.is_file() else ""))
        os.kill(server.pid, signal.SIGKILL)
        with pytest.raises(ForkServerError, match="agent fork server"):
            server.start(["--id", "1"], "t", tmp_path / "agent_1.log")
        _wait_for(lambda: server.lost)
        assert proc.poll() is None  # the orphaned agent runs on
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(timeout=0.2)
        assert stop_processes([proc]) == [EXIT_UNKNOWN]  # stopped; nobody left to tell its code
        assert "zenoh session closed" in log.read_text()
        assert_no_orphans(swarm_id)
        server.close()
        assert server.lost  # closing afterwards does not hide that it died
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_server_that_cannot_start_says_so(tmp_path, monkeypatch):
    with pytest.raises(ForkServerError, match=r"did not start \(no ready line within 0 s\)"):
        AgentForkServer(tmp_path / "slow.log", swarm_id="x", timeout_s=0.0)
    monkeypatch.setattr(sys, "executable", "/bin/false")  # exits 1 before any line
    with pytest.raises(ForkServerError, match=r"did not start \(it exited with code 1\)"):
        AgentForkServer(tmp_path / "agent_forks.log", swarm_id="x")


def test_the_server_command_line_is_checked():
    done = subprocess.run(
        [sys.executable, "-m", "deploy.runtime.agent_forks"], capture_output=True, text=True
    )
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "usage: python -m deploy.runtime.agent_forks --swarm-id ID"
    ]


def test_a_process_not_yet_in_its_own_group_is_still_stopped():
    # what a forked agent is for the instant between its fork and its setsid: its pid names no
    # process group, so the group signal finds nobody and the pid itself is signalled
    sleeper = subprocess.Popen(["sleep", "60"])  # in our process group, not its own
    with pytest.raises(ProcessLookupError):
        os.killpg(sleeper.pid, 0)
    started = time.monotonic()
    # SIGINT, or SIGTERM where the test process ignores SIGINT (an xdist worker: sleep inherits it)
    assert stop_processes([sleeper], grace_s=1.0) in ([-signal.SIGINT], [-signal.SIGTERM])
    assert time.monotonic() - started < 30.0  # not sleep's own 60 s
