"""What an agent costs to start: exec'd (``python -m deploy agent``) against forked by the fork
server (deploy/runtime/agent_forks.py, how `swarm run` starts its agents).

``python -m deploy.bench.agent_start [--agents 5] [--repeats 3] [--json]``: per repeat, n agents of
each kind are started at an endpoint where no world runs (in turns: exec'd, then forked); each one's
CPU time (user + system, /proc/PID/stat) is read when its log says "waiting for frames" (everything
before its first frame: imports, config, classifier, start cloud, Zenoh session), with its RSS and
PSS (/proc/PID/smaps_rollup); for the forked kind also the fork server's own CPU (paid once per
`swarm run`). One line per repeat and kind (one JSON object with --json), then the medians.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from deploy.runtime.agent_forks import AgentForkServer
from deploy.runtime.launcher import agent_command_line
from deploy.runtime.processes import cpu_s, start_process, stop_processes
from protocol.zenoh_config import free_tcp_port

READY_TEXT = "waiting for frames"
KINDS = ("exec", "fork")


def _memory_mib(pid: int) -> dict[str, float]:
    out = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("Rss", "Pss"):
            out[key.lower()] = int(value.split()[0]) / 1024
    return out


def _agent_args(robot_id: int, swarm_id: str) -> list[str]:
    return [
        "--id",
        str(robot_id),
        "--connect",
        f"tcp/127.0.0.1:{free_tcp_port()}",
        "--listen",
        f"tcp/127.0.0.1:{free_tcp_port()}",
        "--swarm-id",
        swarm_id,
    ]


def one_start(kind: str, n: int, work: Path, timeout_s: float = 120.0) -> dict:
    """n agents of ``kind`` started, measured when all wait for frames, stopped."""
    work.mkdir(parents=True)
    server = AgentForkServer(work / "agent_forks.log", swarm_id="bench") if kind == "fork" else None
    procs, logs = [], [work / f"agent_{i}.log" for i in range(n)]
    measured: dict[int, tuple[float, dict]] = {}
    try:
        for i in range(n):
            args = _agent_args(i, f"bench-start-{kind}")
            command = agent_command_line(args)
            if server is None:
                procs.append(start_process(command, logs[i]))
            else:
                procs.append(server.start(args, " ".join(command), logs[i]))
        deadline = time.monotonic() + timeout_s
        while len(measured) < n:
            for i, (proc, log) in enumerate(zip(procs, logs)):
                if i in measured:
                    continue
                if proc.poll() is not None:
                    raise RuntimeError(f"agent {i} ({kind}) exited; see {log}")
                if log.is_file() and READY_TEXT in log.read_text(errors="replace"):
                    measured[i] = (cpu_s(proc.pid), _memory_mib(proc.pid))
            if time.monotonic() > deadline:
                raise RuntimeError(f"{kind}: not every agent was ready within {timeout_s:.0f} s")
            time.sleep(0.02)
        server_cpu_s = cpu_s(server.pid) if server is not None else 0.0
    finally:
        stop_processes(procs)
        if server is not None:
            server.close()
    cpu = [measured[i][0] for i in range(n)]
    rss = [memory["rss"] for _, memory in measured.values()]
    pss = [memory["pss"] for _, memory in measured.values()]
    return {
        "kind": kind,
        "agents": n,
        "agent_cpu_s": [round(c, 3) for c in cpu],
        "agent_cpu_s_median": round(float(np.median(cpu)), 3),
        "fork_server_cpu_s": round(server_cpu_s, 3),
        "agent_rss_mib_median": round(float(np.median(rss)), 1),
        "agent_pss_mib_median": round(float(np.median(pss)), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=5, help="agents per start (default 5)")
    parser.add_argument("--repeats", type=int, default=3, help="starts of each kind (default 3)")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    args = parser.parse_args()
    if args.agents < 1 or args.repeats < 1:
        parser.error("--agents and --repeats must be >= 1")
    results: dict[str, list[dict]] = {kind: [] for kind in KINDS}
    with tempfile.TemporaryDirectory(prefix="swarm-bench-start-") as folder:
        for repeat in range(args.repeats):
            for kind in KINDS:
                result = one_start(kind, args.agents, Path(folder) / f"{kind}_{repeat}")
                results[kind].append(result)
                print(json.dumps(result) if args.json else result, flush=True)
    for kind in KINDS:
        runs = results[kind]
        total = [r["agent_cpu_s_median"] * args.agents + r["fork_server_cpu_s"] for r in runs]
        print(
            f"{kind}: per agent {np.median([r['agent_cpu_s_median'] for r in runs]):.2f} s CPU, "
            f"{args.agents} agents {np.median(total):.2f} s with the fork server, "
            f"RSS {np.median([r['agent_rss_mib_median'] for r in runs]):.1f} MiB, "
            f"PSS {np.median([r['agent_pss_mib_median'] for r in runs]):.1f} MiB "
            f"(medians of {args.repeats})"
        )


if __name__ == "__main__":
    main()
