"""What an agent costs between steps: ``python -m deploy.bench.idle --agents N``.

Starts a world for N + 1 robots and agents 0 .. N-1 (peer mesh, or ``--topology router``: a
router and agents as its zenoh clients), so the world waits for the missing robot and nobody
steps: every session, link, liveliness token and keep-alive is there, no frame and no gossip.
Once the world has seen the N agents, it samples each process's CPU time (/proc) over
``--seconds`` and prints one JSON object: agent CPU per 500 ms period (the 2 Hz budget of issue
21 is about 15 ms per agent per period, everything included), its threads and RSS, the world's
and router's CPU, and the load average (the machine is shared: compare runs of one session).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path

from deploy.bench.distributed import _cpu_s, _rss_mib
from deploy.config import RunConfig, write_config
from deploy.runtime.launcher import agent_command, plan_launch, start_router, world_command
from deploy.runtime.processes import start_process, stop_processes

PERIOD_S = 0.5


def _threads(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return None


def measure(n_agents: int, topology: str, seconds: float, timeout_s: float = 600.0) -> dict:
    out = Path(tempfile.mkdtemp(prefix="swarm-idle-"))
    config = RunConfig().replace(steps=10, **{"world.n_robots": n_agents + 1})
    plan = plan_launch(config, out, f"idle-{uuid.uuid4().hex[:8]}", topology=topology)
    plan.log_dir.mkdir(parents=True, exist_ok=True)
    write_config(config, plan.config_path)
    procs = []
    try:
        if plan.router_endpoint is not None:
            procs.append(start_router(plan))  # listening before anyone connects
        world_cmd = world_command(plan, "lockstep", None, None)
        world = start_process(
            [*world_cmd, "--start-timeout-s", str(int(timeout_s + seconds + 60))],
            plan.log_dir / "world.log",
        )
        procs.append(world)
        agents = [
            start_process(agent_command(plan, i, None), plan.log_dir / f"agent_{i}.log")
            for i in range(n_agents)
        ]
        procs += agents
        world_log = plan.log_dir / "world.log"
        deadline = time.monotonic() + timeout_s
        while f"({n_agents}/{n_agents + 1})" not in world_log.read_text(errors="replace"):
            if time.monotonic() > deadline or world.poll() is not None:
                raise RuntimeError(f"the world did not see {n_agents} agents; see {plan.log_dir}")
            time.sleep(0.5)
        time.sleep(3.0)  # the last declarations settle
        pids = {"agents": [p.pid for p in agents], "world": [world.pid]}
        if plan.router_endpoint is not None:
            pids["router"] = [procs[0].pid]
        start = {pid: _cpu_s(pid) for group in pids.values() for pid in group}
        t0 = time.monotonic()
        time.sleep(seconds)
        wall = time.monotonic() - t0
        end = {pid: _cpu_s(pid) for pid in start}
        threads = [_threads(pid) for pid in pids["agents"]]
        rss = [_rss_mib(pid) for pid in pids["agents"]]
    finally:
        stop_processes(procs)

    def per_period_ms(group: str) -> list[float]:
        return [
            (end[pid] - start[pid]) / wall * PERIOD_S * 1e3
            for pid in pids.get(group, [])
            if start[pid] is not None and end[pid] is not None
        ]

    agents_ms = per_period_ms("agents")
    return {
        "agents": n_agents,
        "topology": topology,
        "seconds": round(wall, 1),
        "agent_idle_cpu_ms_per_period_mean": sum(agents_ms) / len(agents_ms),
        "agent_idle_cpu_ms_per_period_max": max(agents_ms),
        "agent_threads": max(t for t in threads if t is not None),
        "agent_rss_mib_max": max(r for r in rss if r is not None),
        "world_idle_cpu_ms_per_period": sum(per_period_ms("world")),
        "router_idle_cpu_ms_per_period": sum(per_period_ms("router")) if "router" in pids else None,
        "period_s": PERIOD_S,
        "load_average_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--topology", choices=("peer", "router"), default="peer")
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args(argv)
    if args.agents < 1 or args.seconds <= 0:
        parser.error("--agents >= 1 and --seconds > 0")
    print(json.dumps(measure(args.agents, args.topology, args.seconds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
