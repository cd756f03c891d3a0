"""Two "machines" made of Linux network namespaces: `swarm world` in one, two `swarm agent`s in the
other.

The test creates both namespaces and a veth pair between them with addresses in 10.254.x.0/30 that
exist only inside these namespaces (no traffic leaves them), runs a short 2-robot swarm across the
pair, and always deletes the namespaces. Needs root and iproute2's `ip`; skipped otherwise.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    make_untrained_model,
    swarm_cli,
    unique_swarm_id,
    write_test_config,
)

from deploy.runs.recorder import read_recording
from deploy.runtime.processes import start_process, stop_processes

ROOT = Path(__file__).resolve().parents[1]
STEPS = 6
PORT = 7447  # the namespaces are new: nothing else listens there

pytestmark = [
    pytest.mark.skipif(
        shutil.which("ip") is None,
        reason="iproute2's `ip` is missing (apt-get install -y iproute2)",
    ),
    pytest.mark.skipif(os.geteuid() != 0, reason="creating network namespaces needs root"),
]


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if result.returncode != 0:
        raise RuntimeError(f"`ip {' '.join(args)}` failed: {result.stderr.strip()}")


class TwoMachines:
    """Namespaces A and B joined by a veth pair: A = 10.254.x.1, B = 10.254.x.2 (a /30)."""

    def __init__(self) -> None:
        tag = secrets.token_hex(3)
        subnet = int(tag[:2], 16)  # x in 10.254.x.0/30
        self.names = (f"swt-{tag}-a", f"swt-{tag}-b")
        self.addresses = (f"10.254.{subnet}.1", f"10.254.{subnet}.2")
        self.created: list[str] = []
        for name in self.names:
            _ip("netns", "add", name)
            self.created.append(name)
        veth = (f"swt{tag}a", f"swt{tag}b")
        _ip(
            "link",
            "add",
            veth[0],
            "netns",
            self.names[0],
            "type",
            "veth",
            "peer",
            "name",
            veth[1],
            "netns",
            self.names[1],
        )
        for name, dev, address in zip(self.names, veth, self.addresses):
            _ip("-n", name, "addr", "add", f"{address}/30", "dev", dev)
            _ip("-n", name, "link", "set", dev, "up")
            _ip("-n", name, "link", "set", "lo", "up")

    def command(self, machine: int, args: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.names[machine], *args]

    def delete(self) -> None:
        for name in self.created:  # deleting a namespace also deletes its veth end
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


@pytest.fixture
def machines():
    try:
        pair = TwoMachines()
    except RuntimeError as error:
        pytest.skip(f"cannot build network namespaces here: {error}")
    try:
        yield pair
    finally:
        pair.delete()
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(name in left for name in pair.names), left


@pytest.mark.timeout(60)
def test_world_on_machine_a_agents_on_machine_b(tmp_path, machines):
    model = make_untrained_model(tmp_path / "untrained.pt")
    config = write_test_config(
        tmp_path / "run.toml",
        model,
        steps=STEPS,
        **{"world.n_robots": 2, "agent.filter.n_particles": 100},
    )
    swarm_id = unique_swarm_id("netns")
    world_endpoint = f"tcp/{machines.addresses[0]}:{PORT}"
    out = tmp_path / "run"
    logs = tmp_path / "logs"
    procs = []
    try:
        world = start_process(
            machines.command(
                0,
                swarm_cli(
                    "world",
                    "--listen",
                    world_endpoint,
                    "--swarm-id",
                    swarm_id,
                    "--config",
                    str(config),
                    "--out",
                    str(out),
                    "--start-timeout-s",
                    "40",
                    "--lease-s",
                    "2",
                ),
            ),
            logs / "world.log",
        )
        procs.append(world)
        for i in range(2):
            # the other agent reaches us here
            agent_endpoint = f"tcp/{machines.addresses[1]}:{PORT + 1 + i}"
            procs.append(
                start_process(
                    machines.command(
                        1,
                        swarm_cli(
                            "agent",
                            "--id",
                            str(i),
                            "--connect",
                            world_endpoint,
                            "--listen",
                            agent_endpoint,
                            "--swarm-id",
                            swarm_id,
                            "--config",
                            str(config),
                            "--lease-s",
                            "2",
                            "--world-timeout-s",
                            "40",
                        ),
                    ),
                    logs / f"agent_{i}.log",
                )
            )
        started = time.monotonic()
        while world.poll() is None and time.monotonic() - started < 50:
            time.sleep(0.2)
        assert world.poll() == 0, (logs / "world.log").read_text(errors="replace")[-3000:]
        for i, agent in enumerate(procs[1:]):
            assert agent.wait(timeout=10) == 0, (logs / f"agent_{i}.log").read_text(
                errors="replace"
            )[-3000:]
    finally:
        stop_processes(procs)
    assert_no_orphans(swarm_id)
    assert_sessions_closed(logs, ["world", "agent_0", "agent_1"])

    log = read_recording(out / "run.mcap")
    assert log.n_steps == STEPS
    assert not np.isnan(log.est_poses).any(), "a robot's estimate did not cross the veth pair"
    for k in range(STEPS):  # gossip crossed between the agents wherever the range graph linked them
        for component in log.components[k]:
            for i in component:
                assert sorted(log.fused_owners[k][i]) == component
