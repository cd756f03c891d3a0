"""A node that cannot open its zenoh session says so in one line, never with a traceback from
zenoh (issue 21, item 5): an agent in client mode (the routed topology, `swarm run --topology
router`) whose router is not there keeps trying for --world-timeout-s, then exits 1; a world whose
--listen port is taken exits 2."""

from __future__ import annotations

import subprocess
import time

from helpers_processes import swarm_cli, unique_swarm_id

from deploy.runtime.launcher import free_tcp_ports


def test_a_client_agent_without_its_router_says_so_and_gives_up_in_one_line(tmp_path):
    (port,) = free_tcp_ports(1, "127.0.0.1")  # nothing listens there
    endpoint = f"tcp/127.0.0.1:{port}"
    started = time.monotonic()
    result = subprocess.run(
        swarm_cli(
            "agent",
            "--id",
            "0",
            "--connect",
            endpoint,
            "--client",
            "--swarm-id",
            unique_swarm_id("client"),
            "--world-timeout-s",
            "3",
        ),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    took_s = time.monotonic() - started
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    assert "Traceback" not in log, log
    lines = [line for line in log.splitlines() if f"no zenoh router answers at {endpoint}" in line]
    assert len(lines) == 2, log  # the first failure (trying again), the last (gave up)
    assert "trying again for" in lines[0] and "gave up after 3 s" in lines[1], log
    assert took_s < 60, took_s  # 3 s of retries after the start-up


def test_a_world_whose_listen_port_is_taken_says_so_in_one_line(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        result = subprocess.run(
            swarm_cli("world", "--listen", endpoint, "--swarm-id", unique_swarm_id("busy")),
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
    log = result.stdout + result.stderr
    assert result.returncode == 2, log
    assert "Traceback" not in log and ".rs:" not in log, log
    (line,) = [line for line in log.splitlines() if "cannot open the zenoh session" in line]
    assert endpoint in line and "Address already in use" in line, log
