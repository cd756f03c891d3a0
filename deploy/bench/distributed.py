"""The distributed swarm against real time: ``python -m deploy.bench.distributed``.

Runs `swarm run` (one world + n agent processes over Zenoh on loopback) and prints:

(a) lockstep, 5 agents: steps per second and the real-time factor T / (wall time per step);
(b) per step and agent, the gossip completion time the agent records itself (``gossip_time_us``:
    its first gossip message of the step to done) and its rounds, next to the one-hop Zenoh latency
    of ``deploy.bench.zenoh_latency``; also the time from the world's GraphUpdate k to each agent's
    EstimateMsg k seen by a passive peer here (classifier + gossip + filter + transport);
(c) each agent process's peak resident memory (VmRSS from /proc, sampled during the run);
(d) realtime mode (``--period-s 0.1``, 10 Hz) for n = 5, 10, 15, ... and each particle count of
    ``--realtime-particles``: the fraction of estimates that missed their step (not at the world
    before step k+1); the largest n with at most 1 % late holds 10 Hz (larger n are tried until
    more than a quarter are late).

One run as one JSON object: ``python -m deploy.bench.distributed --agents N --rate-hz R --particles
P --steps K --json [--topology peer|router]`` (R = 0: lockstep) prints late_fraction,
agent_rss_mib_max, agent_cpu_ms_per_step (CPU time of each agent from the world's first step to
its exit, per step; mean and max over agents), agent_cpu_ms_per_step_steady (the same from the
world's step STEADY_FROM_STEP on, i.e. without the global start's 10x particle cloud, which
dominates short runs: lockstep cannot skip those expensive steps, realtime agents skip frames
meanwhile), world_cpu_ms_per_step (from its first step to its exit: the run's metrics and figures
included) and world_cpu_ms_per_step_steady (from step STEADY_FROM_STEP to the last),
gossip_ms_p50 / _p95 and gossip_within_period_fraction (the agents' own gossip_time_us against the
period), frame_to_estimate_ms_p50, steps_per_s,
real_time_factor, agent_torch_mapped (any agent with a torch library in /proc/<pid>/maps), the
topology and its cost (TCP connections per agent, world and router; world and router RSS and CPU),
time_to_first_step_s (from `swarm run`'s start to the world's first GraphUpdate), the world's own
lateness in realtime (world_publish_delay_ms_p50 / _max: its frames after their tick;
world_late_publish_fraction: steps whose frames left later than 10 % of the period) and the load
average; delivery (``decoded_non_neighbour``: gossip payloads the agents decoded from a robot
that was not their neighbour in the message's step, summed over agents, 0 when delivery is
radio-like; ``gossip_unsubscribed``: samples that reached an agent from a robot it no longer
listens to, in flight at a re-declaration, dropped undecoded; ``gossip_not_neighbour``: early
messages kept undecoded whose sender was no neighbour once their step came;
``gossip_samples_per_agent_step``: gossip samples zenoh delivered to an agent per step;
``subscription_changes_per_agent``; ``agent_drops``: the agents' drop counts by reason).

``--config FILE`` (both forms): the runs start from that run config instead of the defaults, e.g. a
deployment's ``[agent.filter.resampling] kld_max_factor`` (docs/deploy.md, real time on two cores);
the steps, the seed (1), the swarm size and the particles are the bench's own, the model is
``--model``, else the config's ``model_path``, else the shipped one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import re
import shutil
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.classifier import default_model_path
from agent.classifier.dataset import class_names_for
from deploy.config import ConfigError, RunConfig, load_config, write_config
from deploy.runtime.processes import (
    cpu_s,
    pids_with_cmdline_containing,
    proc_stat,
    start_process,
    stop_processes,
)
from protocol import EstimateMsg, GraphUpdate, SwarmKeys, decode
from world.default_map import default_city

RSS_SAMPLE_S = 0.5
STEADY_FROM_STEP = 20  # agent_cpu_ms_per_step_steady: CPU from this world step to the last
GIVE_UP_LATE_FRACTION = 0.25  # (d) stops trying larger n once this many estimates are late
HOLDS_LATE_FRACTION = 0.01  # (d) at most this many late estimates still "holds" the period


@dataclass
class SwarmRun:
    n_robots: int
    steps: int
    mode: str
    exit_code: int
    steps_per_s: float  # the world's own count, agents' start-up excluded
    missing_fraction: float  # estimates absent from run.mcap / (n * steps)
    step_latency_s: np.ndarray  # GraphUpdate k -> EstimateMsg k, every (k, i) seen
    gossip_time_s: np.ndarray  # the agents' own gossip_time_us, every (k, i) seen
    gossip_rounds: np.ndarray  # the agents' gossip_rounds, every (k, i) seen
    peak_rss_mib: dict[int, float] = field(default_factory=dict)
    # "agents" / "world": per process
    cpu_s_per_step: dict[str, list[float]] = field(default_factory=dict)
    torch_mapped: bool = False
    # per agent, from STEADY_FROM_STEP
    agent_cpu_s_per_step_steady: list[float] = field(default_factory=list)
    topology: str = "peer"
    time_to_first_step_s: float | None = None  # `swarm run` started -> first GraphUpdate seen
    tcp_connections: dict[str, list[int]] = field(default_factory=dict)  # role -> per process
    peak_rss_mib_of: dict[str, float] = field(default_factory=dict)  # "world" / "router"
    world_publish_delay_s: np.ndarray = field(default_factory=lambda: np.array([]))
    world_late_publish_steps: int = 0
    agent_totals: dict[str, int] = field(default_factory=dict)  # <name>_total summed over agents
    # the world's, from STEADY_FROM_STEP (without its start-up, its end: metrics, figures)
    world_cpu_s_per_step_steady: list[float] = field(default_factory=list)


def _untrained_model(path: Path) -> Path:
    """A seeded untrained CNN: the same architecture, so the same cost, as a trained one."""
    import torch

    # lazy import: loads torch only when needed
    from agent.classifier.model import CnnArchitecture, LandmarkCnn, save_model

    city = default_city()
    names = class_names_for(city)
    torch.manual_seed(0)
    save_model(
        LandmarkCnn(CnnArchitecture(n_classes=len(names))),
        {"map_id": city.map_id, "map_name": city.name, "class_names": names},
        path,
    )
    return path


def _write_config(
    path: Path, base: RunConfig, model: Path, n_robots: int, steps: int, particles: int
) -> None:
    """The run's config: `base` (--config) with the bench's model (`model`), steps, seed 1, swarm
    size and particles."""
    config = base.replace(
        **{
            "model_path": str(model),
            "steps": steps,
            "seed": 1,
            "world.n_robots": n_robots,
            "agent.filter.n_particles": particles,
        }
    )
    write_config(config, path)


def _agent_pids(swarm_id: str) -> list[int]:
    return [pid for pid, cmd in pids_with_cmdline_containing(swarm_id) if " agent --id " in cmd]


def _maps_torch(pid: int) -> bool:
    try:
        return "torch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _tcp_connections(pid: int) -> int | None:
    """Established TCP connections of a process (its socket inodes in /proc/net/tcp{,6})."""
    import os

    try:
        inodes = set()
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        count = 0
        for table in ("tcp", "tcp6"):
            for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
                fields = line.split()
                count += fields[3] == "01" and fields[9] in inodes  # 01: ESTABLISHED
    except OSError:
        return None
    return count


def _rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0  # kB -> MiB
    except OSError:
        return None
    return None


class StepWatcher:
    """A passive peer: arrival times of GraphUpdate k and EstimateMsg (k, i) (callbacks only
    queue)."""

    def __init__(self, endpoint: str, swarm_id: str) -> None:
        import zenoh

        # lazy import: loads zenoh only when needed
        from protocol.zenoh_config import make_zenoh_config

        self.inbox: queue.Queue = queue.Queue()
        self.first_graph_at: float | None = None
        self.last_counters: dict[int, dict] = {}  # robot -> counters of its latest estimate
        self.graph_at: dict[
            int, float
        ] = {}  # step -> arrival (perf_counter), filled by measurements()
        self.keys = SwarmKeys(swarm_id)
        self.session = zenoh.open(make_zenoh_config("peer", connect=[endpoint]))

        def push(tag):
            def callback(sample) -> None:
                now = time.perf_counter()
                if tag == "graph" and self.first_graph_at is None:
                    self.first_graph_at = now
                self.inbox.put((tag, now, sample.payload.to_bytes()))

            return callback

        self.entities = [
            self.session.declare_subscriber(self.keys.graph(), push("graph")),
            self.session.declare_subscriber(self.keys.all_estimates(), push("estimate")),
        ]

    def measurements(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(GraphUpdate k -> EstimateMsg k [s], gossip_time_us / 1e6 [s], gossip_rounds) of every
        estimate seen."""
        graph_at = self.graph_at
        estimates: list[tuple[int, float, float, int]] = []
        while not self.inbox.empty():
            tag, at, payload = self.inbox.get()
            if tag == "graph":
                graph_at[decode(GraphUpdate, payload).step] = at
            else:
                msg = decode(EstimateMsg, payload)
                last = self.last_counters.get(msg.robot_id)
                if last is None or last["step"] < msg.step:
                    self.last_counters[msg.robot_id] = {"step": msg.step, **msg.counters}
                estimates.append(
                    (
                        msg.step,
                        at,
                        msg.counters.get("gossip_time_us", -1) / 1e6,
                        msg.counters.get("gossip_rounds", 0),
                    )
                )
        latency = np.array([at - graph_at[k] for k, at, _, _ in estimates if k in graph_at])
        gossip = np.array([g for _, _, g, _ in estimates if g >= 0])
        rounds = np.array([r for _, _, g, r in estimates if g >= 0])
        return latency, gossip, rounds

    def close(self) -> None:
        for entity in self.entities:
            entity.undeclare()
        self.session.close()


def run_swarm(
    work: Path,
    model: Path,
    n_robots: int,
    steps: int,
    mode: str,
    particles: int,
    period_s: float | None = None,
    timeout_s: float = 600.0,
    topology: str = "peer",
    base: RunConfig | None = None,
) -> SwarmRun:
    """One `swarm run` in ``work``; watched from here (step latency, agents' RSS)."""
    # lazy import: loads mcap only when needed
    from deploy.runs.recorder import read_recording

    swarm_id = f"bench-{mode}-{n_robots}-{uuid.uuid4().hex[:8]}"
    name = f"{mode}_{n_robots}_{particles}"
    out = work / f"run_{name}"
    config = work / f"{name}.toml"
    _write_config(config, base or RunConfig(), model, n_robots, steps, particles)
    log = work / f"launcher_{name}.log"
    period = [] if period_s is None else ["--period-s", repr(period_s)]
    launched = time.perf_counter()
    proc = start_process(
        [
            sys.executable,
            "-m",
            "deploy",
            "run",
            "--config",
            str(config),
            "--mode",
            mode,
            "--swarm-id",
            swarm_id,
            "--out",
            str(out),
            "--topology",
            topology,
            *period,
        ],
        log,
    )
    watcher = None
    peak: dict[int, float] = {}
    cpu_start: dict[int, float] = {}  # CPU time when the world's first step was seen
    cpu_last: dict[int, float] = {}
    cpu_trace: dict[int, list[tuple[float, float]]] = {}  # pid -> (perf_counter, CPU s) samples
    torch_mapped = False
    world_pids: list[int] = []
    router_pids: list[int] = []
    connections: dict[str, dict[int, int]] = {"agents": {}, "world": {}, "router": {}}
    peak_of: dict[str, float] = {}
    try:
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            if watcher is None:
                text = log.read_text(errors="replace")
                found = re.search(r"router at (tcp/\S+)", text) or re.search(
                    r"world endpoint (tcp/\S+)", text
                )
                if found and "topology:" in text:
                    watcher = StepWatcher(found.group(1), swarm_id)
            stepping = watcher is not None and watcher.first_graph_at is not None
            world_pids = world_pids or [
                pid
                for pid, cmd in pids_with_cmdline_containing(swarm_id)
                if " world " in f" {cmd} " and " agent --id " not in cmd
            ]
            router_pids = router_pids or _router_pids(proc.pid)
            for pid in _agent_pids(swarm_id) + world_pids + router_pids:
                rss, cpu = _rss_mib(pid), cpu_s(pid)
                role = "world" if pid in world_pids else "router" if pid in router_pids else None
                if rss is not None and role is None:
                    peak[pid] = max(peak.get(pid, 0.0), rss)
                    torch_mapped = torch_mapped or _maps_torch(pid)
                elif rss is not None:
                    peak_of[role] = max(peak_of.get(role, 0.0), rss)
                if stepping:
                    tcp = _tcp_connections(pid)
                    if tcp is not None:
                        group = connections[role or "agents"]
                        group[pid] = max(group.get(pid, 0), tcp)
                if cpu is not None:
                    cpu_trace.setdefault(pid, []).append((time.perf_counter(), cpu))
                    if not stepping or pid not in cpu_start:
                        cpu_start[pid] = cpu
                    cpu_last[pid] = cpu
            time.sleep(RSS_SAMPLE_S)
        code = proc.poll()
        code = -1 if code is None else code
    finally:
        stop_processes([proc])
        empty = (np.array([]), np.array([]), np.array([]))
        latencies, gossip_s, rounds_seen = watcher.measurements() if watcher is not None else empty
        if watcher is not None:
            watcher.close()
    world_log = (
        (out / "logs" / "world.log").read_text(errors="replace") if (out / "logs").is_dir() else ""
    )
    rate = re.search(r"\(([0-9.]+) steps/s\)", world_log)
    if code != 0 or rate is None:
        raise RuntimeError(
            f"`swarm run` with {n_robots} robots failed (code {code}); see {out / 'logs'}"
        )
    recording = read_recording(out / "run.mcap")
    missing = float(np.isnan(recording.est_poses[:, :, 0]).mean())
    per_step = {
        "agents": [(cpu_last[p] - cpu_start[p]) / steps for p in peak if p in cpu_last],
        "world": [(cpu_last[p] - cpu_start[p]) / steps for p in world_pids if p in cpu_last],
        "router": [(cpu_last[p] - cpu_start[p]) / steps for p in router_pids if p in cpu_last],
    }
    world_counters = recording.gossip_counters
    delays = np.array(
        [c["world_publish_delay_us"] / 1e6 for c in world_counters if "world_publish_delay_us" in c]
    )
    first_graph = watcher.first_graph_at if watcher is not None else None
    steady = _steady_cpu_s_per_step(
        {p: cpu_trace[p] for p in peak if p in cpu_trace},
        watcher.graph_at if watcher is not None else {},
    )
    return SwarmRun(
        n_robots,
        steps,
        mode,
        code,
        float(rate.group(1)),
        missing,
        latencies,
        gossip_s,
        rounds_seen,
        {i: v for i, v in enumerate(sorted(peak.values()))},
        per_step,
        torch_mapped,
        steady,
        topology,
        None if first_graph is None else first_graph - launched,
        {role: sorted(group.values()) for role, group in connections.items()},
        peak_of,
        delays,
        int(world_counters[-1].get("world_late_publish_steps", 0)) if world_counters else 0,
        _totals(watcher.last_counters if watcher is not None else {}),
        _steady_cpu_s_per_step(
            {p: cpu_trace[p] for p in world_pids if p in cpu_trace},
            watcher.graph_at if watcher is not None else {},
        ),
    )


def _totals(last_counters: dict[int, dict]) -> dict[str, int]:
    """Each ``<name>_total`` counter summed over the agents' latest estimates."""
    totals: dict[str, int] = {}
    for counters in last_counters.values():
        for name, value in counters.items():
            if name.endswith("_total"):
                totals[name[: -len("_total")]] = totals.get(name[: -len("_total")], 0) + int(value)
    return totals


def _router_pids(launcher_pid: int) -> list[int]:
    """The `swarm router` that a `swarm run --topology router` started (a child of the launcher;
    its command line names no swarm id)."""
    found = []
    for pid, _ in pids_with_cmdline_containing(" router --listen "):
        fields = proc_stat(pid)
        if fields is not None and int(fields[1]) == launcher_pid:  # ppid
            found.append(pid)
    return found


def _steady_cpu_s_per_step(
    traces: dict[int, list[tuple[float, float]]], graph_at: dict[int, float]
) -> list[float]:
    """Per process: CPU [s] per step between the arrivals of two GraphUpdates, the first from
    STEADY_FROM_STEP on and the last that every trace outlives (CPU linearly interpolated between
    the RSS_SAMPLE_S samples); [] if that is under 10 steps. (The watcher may miss a GraphUpdate,
    e.g. one the world published late; a process may exit within a sample of the last step.)"""
    spans = [np.array(trace).T for trace in traces.values() if len(trace) >= 2]
    if not spans:
        return []
    begin = max(times[0] for times, _ in spans)
    end = min(times[-1] for times, _ in spans)
    inside = sorted(k for k, at in graph_at.items() if k >= STEADY_FROM_STEP and begin <= at <= end)
    if len(inside) < 2 or inside[-1] - inside[0] < 10:
        return []
    first, last = inside[0], inside[-1]
    t0, t1 = graph_at[first], graph_at[last]
    return [
        float(np.interp(t1, times, cpu) - np.interp(t0, times, cpu)) / (last - first)
        for times, cpu in spans
    ]


def _ms(values_s: np.ndarray) -> str:
    if values_s.size == 0:
        return "n/a"
    return (
        f"median {np.median(values_s) * 1e3:.1f} ms, p95 {np.percentile(values_s, 95) * 1e3:.1f} "
        f"ms, "
        f"max {values_s.max() * 1e3:.1f} ms"
    )


def _default_model(work: Path, base: RunConfig) -> Path:
    """The run config's model when it names one, else the shipped one, else an untrained CNN."""
    if base.model_path is not None:
        return Path(base.model_path)
    model = Path(default_model_path())
    if not model.is_file():
        model = _untrained_model(work / "untrained.pt")
        print(
            "(no trained model shipped: an untrained CNN of the same architecture is used)",
            file=sys.stderr,
        )
    return model


def one_run(
    agents: int,
    rate_hz: float,
    particles: int,
    steps: int,
    model: Path | None,
    keep: bool,
    topology: str = "peer",
    base: RunConfig | None = None,
) -> dict:
    """One `swarm run` (from the config `base`, default RunConfig()), summarised as the JSON
    object of the module docstring."""
    import os

    base = base or RunConfig()
    work = Path(tempfile.mkdtemp(prefix="swarm-bench-"))
    try:
        model = model or _default_model(work, base)
        mode = "lockstep" if rate_hz == 0 else "realtime"
        run = run_swarm(
            work,
            model,
            agents,
            steps,
            mode,
            particles,
            period_s=None if rate_hz == 0 else 1.0 / rate_hz,
            topology=topology,
            base=base,
        )
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    agent_cpu = run.cpu_s_per_step.get("agents", [])
    world_cpu = run.cpu_s_per_step.get("world", [])
    router_cpu = run.cpu_s_per_step.get("router", [])
    period_s = base.world.time_step_s if rate_hz == 0 else 1.0 / rate_hz

    def p50(v):
        return float(np.median(v) * 1e3) if np.size(v) else None

    def ms(v, q):
        return float(np.percentile(v, q) * 1e3) if np.size(v) else None

    def mean(v):
        return float(np.mean(v)) if len(v) else None

    return {
        "agents": agents,
        "rate_hz": rate_hz,
        "mode": mode,
        "particles": particles,
        "steps": steps,
        "late_fraction": run.missing_fraction,
        "steps_per_s": run.steps_per_s,
        "real_time_factor": base.world.time_step_s * run.steps_per_s,
        "agent_rss_mib_max": max(run.peak_rss_mib.values(), default=None),
        "agent_torch_mapped": run.torch_mapped,
        "agent_cpu_ms_per_step": float(np.mean(agent_cpu) * 1e3) if agent_cpu else None,
        "agent_cpu_ms_per_step_max": float(np.max(agent_cpu) * 1e3) if agent_cpu else None,
        "agent_cpu_ms_per_step_steady": (
            float(np.mean(run.agent_cpu_s_per_step_steady) * 1e3)
            if run.agent_cpu_s_per_step_steady
            else None
        ),
        "world_cpu_ms_per_step": float(np.mean(world_cpu) * 1e3) if world_cpu else None,
        "world_cpu_ms_per_step_steady": (
            float(np.mean(run.world_cpu_s_per_step_steady) * 1e3)
            if run.world_cpu_s_per_step_steady
            else None
        ),
        "gossip_ms_p50": p50(run.gossip_time_s),
        "gossip_ms_p95": ms(run.gossip_time_s, 95),
        "gossip_within_period_fraction": (
            float(np.mean(run.gossip_time_s <= period_s)) if run.gossip_time_s.size else None
        ),
        "frame_to_estimate_ms_p50": p50(run.step_latency_s),
        # messages a robot sent per step, over every estimate seen (late ones too)
        "mean_gossip_rounds": float(np.mean(run.gossip_rounds)) if run.gossip_rounds.size else None,
        "topology": run.topology,
        "time_to_first_step_s": run.time_to_first_step_s,
        "agent_tcp_connections_mean": mean(run.tcp_connections.get("agents", [])),
        "agent_tcp_connections_max": max(run.tcp_connections.get("agents", []), default=None),
        "world_tcp_connections": max(run.tcp_connections.get("world", []), default=None),
        "router_tcp_connections": max(run.tcp_connections.get("router", []), default=None),
        "world_rss_mib": run.peak_rss_mib_of.get("world"),
        "router_rss_mib": run.peak_rss_mib_of.get("router"),
        "router_cpu_ms_per_step": float(np.mean(router_cpu) * 1e3) if router_cpu else None,
        "world_publish_delay_ms_p50": p50(run.world_publish_delay_s),
        "world_publish_delay_ms_max": (
            float(run.world_publish_delay_s.max() * 1e3) if run.world_publish_delay_s.size else None
        ),
        "world_late_publish_fraction": (
            run.world_late_publish_steps / run.world_publish_delay_s.size
            if run.world_publish_delay_s.size
            else None
        ),
        "decoded_non_neighbour": run.agent_totals.get("decoded_non_neighbour", 0),
        "gossip_unsubscribed": run.agent_totals.get("gossip_unsubscribed", 0),
        "gossip_not_neighbour": run.agent_totals.get("gossip_not_neighbour", 0),
        "gossip_samples_per_agent_step": run.agent_totals.get("gossip_samples", 0)
        / max(1, agents * steps),
        "subscription_changes_per_agent": run.agent_totals.get("subscriptions_changed", 0)
        / max(1, agents),
        "agent_drops": {
            k[len("drop_") :]: v for k, v in run.agent_totals.items() if k.startswith("drop_")
        },
        "load_average_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
    }


def main() -> None:
    # lazy import: loads zenoh only when needed
    from deploy.bench.zenoh_latency import measure_one_hop_s

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, help="one run with this many agents (with --json)")
    parser.add_argument(
        "--rate-hz", type=float, default=10.0, help="one run: step rate, 0 = lockstep"
    )
    parser.add_argument("--json", action="store_true", help="one run: print one JSON object")
    parser.add_argument(
        "--steps", type=int, default=100, help="steps of the lockstep run (a)-(c) / of one run"
    )
    parser.add_argument(
        "--realtime-steps", type=int, default=100, help="steps of each 10 Hz run (d)"
    )
    parser.add_argument("--particles", type=int, default=RunConfig().agent.filter.n_particles)
    parser.add_argument(
        "--robots", type=int, nargs="+", default=[5, 10, 15, 20], help="n tried in (d)"
    )
    parser.add_argument(
        "--realtime-particles",
        type=int,
        nargs="+",
        default=[2000, 500],
        help="particle counts tried in (d)",
    )
    parser.add_argument(
        "--model", type=Path, help="classifier model (default: the shipped one, else untrained)"
    )
    parser.add_argument("--keep", action="store_true", help="keep the run folders")
    parser.add_argument(
        "--config",
        type=Path,
        help="a run config (TOML, as `swarm run --config`) the runs start from, e.g. "
        "[agent.filter.resampling] kld_max_factor; --steps, --particles and the swarm size replace "
        "its own, --model its model_path",
    )
    parser.add_argument(
        "--topology",
        choices=("peer", "router", "auto"),
        default="peer",
        help="one run: `swarm run --topology` (default peer, the mesh)",
    )
    args = parser.parse_args()
    try:
        base = load_config(args.config)
    except ConfigError as error:
        parser.error(f"--config: {error}")
    if args.agents is not None:
        if args.agents < 1 or args.rate_hz < 0 or args.steps < 1 or args.particles < 1:
            parser.error("--agents, --steps, --particles must be >= 1 and --rate-hz >= 0")
        result = one_run(
            args.agents,
            args.rate_hz,
            args.particles,
            args.steps,
            args.model,
            args.keep,
            args.topology,
            base,
        )
        print(
            json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items())
        )
        return
    work = Path(tempfile.mkdtemp(prefix="swarm-bench-"))
    try:
        model = args.model or _default_model(work, base)
        time_step_s = base.world.time_step_s
        one_hop_s = measure_one_hop_s(count=1000)
        print(
            f"one-hop zenoh latency (RTT/2): median {np.median(one_hop_s) * 1e6:.0f} us, "
            f"p95 {np.percentile(one_hop_s, 95) * 1e6:.0f} us"
        )

        lock = run_swarm(work, model, 5, args.steps, "lockstep", args.particles, base=base)
        print(
            f"(a) lockstep, 5 agents, {args.particles} particles: {lock.steps_per_s:.1f} steps/s = "
            f"{1e3 / lock.steps_per_s:.0f} ms per step; real-time factor T/step = "
            f"{time_step_s * lock.steps_per_s:.1f}x (T = {time_step_s} s)"
        )
        hop_s = float(np.median(one_hop_s))
        print(
            f"(b) gossip completion per step and agent (gossip_time_us): "
            f"{_ms(lock.gossip_time_s)}; "
            f"{np.mean(lock.gossip_rounds):.1f} rounds on average -> "
            f"{np.median(lock.gossip_time_s) / hop_s:.0f} one-hop latencies ({hop_s * 1e3:.3f} ms "
            f"each), "
            f"{np.median(lock.gossip_time_s / np.maximum(lock.gossip_rounds, 1)) * 1e3:.2f} ms "
            f"per round "
            f"(rounds x hop = {np.mean(lock.gossip_rounds) * hop_s * 1e3:.2f} ms of pure transport)"
        )
        print(
            f"    GraphUpdate k -> EstimateMsg k (classifier + gossip + filter + transport): "
            f"{_ms(lock.step_latency_s)} ({lock.step_latency_s.size} estimates)"
        )
        rss = ", ".join(f"{v:.0f}" for v in lock.peak_rss_mib.values())
        print(f"(c) peak RSS per agent process [MiB]: {rss or 'n/a'}")

        for particles in args.realtime_particles:
            held = None
            for n in args.robots:
                run = run_swarm(
                    work,
                    model,
                    n,
                    args.realtime_steps,
                    "realtime",
                    particles,
                    period_s=0.1,
                    base=base,
                )
                ok = run.missing_fraction <= HOLDS_LATE_FRACTION
                print(
                    f"(d) realtime 10 Hz, {particles} particles, n = {n:2d}: late estimates "
                    f"{run.missing_fraction:.1%}; frame -> estimate {_ms(run.step_latency_s)}; "
                    f"gossip "
                    f"{_ms(run.gossip_time_s)}; peak RSS max "
                    f"{max(run.peak_rss_mib.values(), default=float('nan')):.0f} MiB"
                    + ("" if ok else "  <- misses 10 Hz"),
                    flush=True,
                )
                if ok:
                    held = n
                elif run.missing_fraction > GIVE_UP_LATE_FRACTION:
                    break
            print(
                f"(d) {particles} particles: largest n tried that holds 10 Hz here: "
                f"{held if held is not None else 'none'}",
                flush=True,
            )
    finally:
        if args.keep:
            print(f"run folders kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
