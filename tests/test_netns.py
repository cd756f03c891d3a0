"""Several "machines" made of Linux network namespaces: `swarm world` in one and two `swarm agent`s
in another; and the routed topology, a `swarm router` in a third that alone links the other two.

The tests create the namespaces and veth pairs between them with addresses in 10.254.x.0/30 that
exist only inside these namespaces (no traffic leaves them), run a short 2-robot swarm across them,
and always delete the namespaces. Needs root and iproute2's `ip`; skipped otherwise.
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


class Machines:
    """Network namespaces joined in a star: machine 0 is the hub, with one veth pair to each other
    machine; pair j (machine j) is the /30 10.254.x_j.0, hub side .1, machine side .2. Machines
    other than the hub reach each other only through the hub's process (nothing routes IP)."""

    def __init__(self, n: int) -> None:
        tag = secrets.token_hex(3)
        self.names = tuple(f"swt-{tag}-{m}" for m in range(n))
        self.hub_addresses: dict[int, str] = {}  # machine j -> the hub's address towards j
        self.addresses: dict[int, str] = {}  # machine j -> its own address
        self.created: list[str] = []
        for name in self.names:
            _ip("netns", "add", name)
            self.created.append(name)
            _ip("-n", name, "link", "set", "lo", "up")
        for j in range(1, n):
            subnet = (int(tag[:2], 16) + j) % 256  # x_j in 10.254.x_j.0/30
            self.hub_addresses[j], self.addresses[j] = f"10.254.{subnet}.1", f"10.254.{subnet}.2"
            veth = (f"swt{tag}h{j}", f"swt{tag}m{j}")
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
                self.names[j],
            )
            for name, dev, address in (
                (self.names[0], veth[0], self.hub_addresses[j]),
                (self.names[j], veth[1], self.addresses[j]),
            ):
                _ip("-n", name, "addr", "add", f"{address}/30", "dev", dev)
                _ip("-n", name, "link", "set", dev, "up")

    def command(self, machine: int, args: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.names[machine], *args]

    def delete(self) -> None:
        for name in self.created:  # deleting a namespace also deletes its veth ends
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


def _build(n: int):
    try:
        built = Machines(n)
    except RuntimeError as error:
        pytest.skip(f"cannot build network namespaces here: {error}")
    try:
        yield built
    finally:
        built.delete()
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not any(name in left for name in built.names), left


@pytest.fixture
def machines():
    """Two machines: the world on 0 (the hub), the agents on 1."""
    yield from _build(2)


@pytest.fixture
def three_machines():
    """Three machines: a `swarm router` on 0 (the hub), the world on 1, the agents on 2."""
    yield from _build(3)


def _run_across(
    tmp_path, model, machines, world_machine, world_where, agent_machine, agent_where, router=None
):
    """A short 2-robot swarm: `swarm world` on ``world_machine`` with the endpoint arguments
    ``world_where``, agent i on ``agent_machine`` with ``agent_where(i)``, and (``router``: machine,
    arguments) a `swarm router` started first. Returns the recording, after checking that every
    process exited 0 and nothing was left behind."""
    config = write_test_config(
        tmp_path / "run.toml",
        model,
        steps=STEPS,
        **{"world.n_robots": 2, "agent.filter.n_particles": 100},
    )
    swarm_id = unique_swarm_id("netns")
    out = tmp_path / "run"
    logs = tmp_path / "logs"
    procs, routers = [], []
    common = ["--swarm-id", swarm_id, "--config", str(config), "--lease-s", "2"]
    try:
        if router is not None:
            machine, where = router
            routers.append(
                start_process(
                    machines.command(machine, swarm_cli("router", *where)), logs / "router.log"
                )
            )
        world = start_process(
            machines.command(
                world_machine,
                swarm_cli(
                    "world", *world_where, *common, "--out", str(out), "--start-timeout-s", "40"
                ),
            ),
            logs / "world.log",
        )
        procs.append(world)
        for i in range(2):
            procs.append(
                start_process(
                    machines.command(
                        agent_machine,
                        swarm_cli(
                            "agent",
                            "--id",
                            str(i),
                            *agent_where(i),
                            *common,
                            "--world-timeout-s",
                            "40",
                        ),
                    ),
                    logs / f"agent_{i}.log",
                )
            )
        started = time.monotonic()
        while world.poll() is None and time.monotonic() - started < 100:
            time.sleep(0.2)
        assert world.poll() == 0, (logs / "world.log").read_text(errors="replace")[-3000:]
        for i, agent in enumerate(procs[1:]):
            assert agent.wait(timeout=10) == 0, (logs / f"agent_{i}.log").read_text(
                errors="replace"
            )[-3000:]
    finally:
        stop_processes(procs)
        stop_processes(routers)  # last: the others talk through it
    assert_no_orphans(swarm_id)
    assert_sessions_closed(logs, ["world", "agent_0", "agent_1"])
    log = read_recording(out / "run.mcap")
    assert log.n_steps == STEPS
    assert not np.isnan(log.est_poses).any(), "a robot's estimate did not reach the world"
    for k in range(STEPS):  # gossip crossed between the agents wherever the range graph linked them
        for component in log.components[k]:
            for i in component:
                assert sorted(log.fused_owners[k][i]) == component
    return log


@pytest.mark.timeout(180)
def test_world_on_machine_a_agents_on_machine_b(tmp_path, model_path, machines):
    world_endpoint = f"tcp/{machines.hub_addresses[1]}:{PORT}"
    _run_across(
        tmp_path,
        model_path,
        machines,
        0,
        ["--listen", world_endpoint],
        1,
        # the other agent reaches agent i here
        lambda i: [
            "--connect",
            world_endpoint,
            "--listen",
            f"tcp/{machines.addresses[1]}:{PORT + 1 + i}",
        ],
    )


@pytest.mark.timeout(180)
def test_world_router_and_agents_on_three_machines(tmp_path, model_path, three_machines):
    """Issue 21, item 7: the routed topology of larger swarms across hosts. The router's machine is
    the only one with a link to both others, so every frame, gossip message and estimate between
    the world (machine 1) and the agents (machine 2, zenoh clients) went through the router."""
    m = three_machines
    towards_world, towards_agents = (f"tcp/{m.hub_addresses[j]}:{PORT}" for j in (1, 2))
    _run_across(
        tmp_path,
        model_path,
        m,
        1,
        ["--listen", f"tcp/{m.addresses[1]}:{PORT}", "--connect", towards_world],
        2,
        lambda i: ["--connect", towards_agents, "--client"],
        router=(0, ["--listen", towards_world, "--listen", towards_agents]),
    )
