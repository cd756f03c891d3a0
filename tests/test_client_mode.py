"""An agent in zenoh client mode (the routed topology, `swarm run --topology router`) whose router
is not there: it says so in one line, keeps trying for --world-timeout-s, then exits 1 with one
line, never a traceback from zenoh (issue 21, item 5)."""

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
