"""`swarm run`: start one world process and n agent processes on loopback, watch, stop, report.

Each process opens its own Zenoh session (multicast scouting off, explicit loopback endpoints
picked here). Two topologies (``TOPOLOGIES``): ``peer``, a full mesh of peers (n (n + 1) / 2
sessions: the lowest latency for small swarms), and ``router``, a `swarm router` process that the
world (a peer) and the agents (zenoh clients, one session each) connect to; ``auto`` picks the
router above ``ROUTER_ABOVE_ROBOTS`` robots (measured: docs/deploy.md, "Topology").
The resolved run configuration is written once to ``<out>/config.toml`` and every process loads
that file, so they all run the same (config, seed). The world prints one
``PROGRESS <step> <steps>`` line per step on stdout; everything else goes to ``<out>/logs/*.log``.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from deploy.config import RunConfig, write_config
from deploy.runs.write_error import WRITE_ERROR_EXIT_CODE
from deploy.runtime.agent_forks import EXIT_UNKNOWN, AgentForkServer, ForkedProcess
from deploy.runtime.fault_proxy import READY_LINE
from deploy.runtime.processes import start_process, stop_processes
from deploy.runtime.world_process import PROGRESS_PREFIX, STOPPED_PREFIX, WAITING_PREFIX
from protocol.zenoh_config import free_tcp_port

TOPOLOGIES = ("auto", "peer", "router")
ROUTER_ABOVE_ROBOTS = 10  # auto: a peer mesh up to this many robots, a router above
ROUTER_READY_LINE = "listening on"  # `swarm router`'s log line once it listens


@dataclass(frozen=True)
class LaunchPlan:
    swarm_id: str
    world_endpoint: str
    agent_endpoints: tuple[str, ...]
    out_dir: Path
    config_path: Path
    log_dir: Path
    # --secure DIR: every process uses its identity in DIR, tls/ endpoints
    secure_dir: Path | None = None
    # --faults: every link goes through the fault proxy; front[x] is where the others connect to
    # reach x
    front_world: str | None = None
    front_agents: tuple[str, ...] = ()
    zenoh_config_path: Path | None = None
    # topology "router": the router's endpoint; agents are zenoh clients of it (no listen port)
    router_endpoint: str | None = None


def new_swarm_id() -> str:
    return f"swarm-{uuid.uuid4().hex[:8]}"


def choose_topology(topology: str, n_robots: int) -> str:
    """``peer`` or ``router`` for ``topology`` (one of TOPOLOGIES) and a swarm of ``n_robots``."""
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {', '.join(TOPOLOGIES)}, got {topology!r}")
    if topology != "auto":
        return topology
    return "router" if n_robots > ROUTER_ABOVE_ROBOTS else "peer"


def plan_launch(
    config: RunConfig,
    out_dir: Path,
    swarm_id: str,
    host: str = "127.0.0.1",
    secure_dir: Path | None = None,
    faults: bool = False,
    topology: str = "peer",
) -> LaunchPlan:
    """Free loopback ports for the world and every agent; the config file path; the log folder.

    ``faults``: also one front port per process for the fault proxy, and a zenoh config file that
    switches gossip scouting off (so nobody learns a back port and connects around the proxy).
    ``topology`` "router": one more port, the router's (agents, zenoh clients, listen on none)."""
    if topology not in ("peer", "router"):
        raise ValueError(f"plan_launch: topology must be 'peer' or 'router', got {topology!r}")
    if faults and topology == "router":
        raise ValueError("the fault proxy sits in a peer mesh: use topology 'peer' with faults")
    n = config.world.n_robots
    routed = topology == "router"
    ports = free_tcp_ports((2 if faults else 1) * (1 + n) + routed, host)
    protocol = "tcp" if secure_dir is None else "tls"
    endpoints = [f"{protocol}/{host}:{p}" for p in ports]
    router_endpoint = endpoints.pop() if routed else None
    fronts = endpoints[1 + n :]
    return LaunchPlan(
        swarm_id=swarm_id,
        world_endpoint=endpoints[0],
        agent_endpoints=tuple(endpoints[1 : 1 + n]),
        out_dir=out_dir,
        config_path=out_dir / "config.toml",
        log_dir=out_dir / "logs",
        secure_dir=secure_dir,
        front_world=fronts[0] if faults else None,
        front_agents=tuple(fronts[1:]),
        zenoh_config_path=out_dir / "zenoh_faults.json5" if faults else None,
        router_endpoint=router_endpoint,
    )


def free_tcp_ports(count: int, host: str) -> list[int]:
    """``count`` distinct free ports (asked one by one; distinct because each is checked against
    the others)."""
    ports: list[int] = []
    while len(ports) < count:
        port = free_tcp_port(host)
        if port not in ports:
            ports.append(port)
    return ports


def world_command(
    plan: LaunchPlan,
    mode: str,
    scenario: Path | None,
    lease_s: float | None,
    period_s: float | None = None,
    live_port: int | None = None,
    images: bool = True,
) -> list[str]:
    args = [
        sys.executable,
        "-m",
        "deploy",
        "world",
        "--listen",
        plan.world_endpoint,
        "--swarm-id",
        plan.swarm_id,
        "--config",
        str(plan.config_path),
        "--mode",
        mode,
        "--out",
        str(plan.out_dir),
        "--progress",
    ]
    if scenario is not None:
        args += ["--scenario", str(scenario)]
    if lease_s is not None:
        args += ["--lease-s", repr(lease_s)]
    if period_s is not None:
        args += ["--period-s", repr(period_s)]
    if live_port is not None:
        args += ["--live", str(live_port)]
    if not images:
        args += ["--no-images"]
    if plan.router_endpoint is not None:
        args += ["--connect", plan.router_endpoint]
    return args + _secure_args(plan)


def router_command(plan: LaunchPlan) -> list[str]:
    """`swarm router` on the plan's router endpoint (topology "router")."""
    assert plan.router_endpoint is not None
    args = [sys.executable, "-m", "deploy", "router", "--listen", plan.router_endpoint]
    return args + ([] if plan.secure_dir is None else ["--secure", str(plan.secure_dir)])


def _secure_args(plan: LaunchPlan) -> list[str]:
    args = [] if plan.secure_dir is None else ["--secure", str(plan.secure_dir)]
    if plan.zenoh_config_path is not None:
        args += ["--zenoh-config", str(plan.zenoh_config_path)]
    return args


def world_connect_endpoint(plan: LaunchPlan) -> str:
    """Where agents and `swarm link` reach the world: through the fault proxy when there is one."""
    return plan.front_world or plan.world_endpoint


def fault_proxy_command(plan: LaunchPlan, script: Path) -> list[str]:
    """The fault proxy with one route per process: its front port -> the process's own port."""
    routes = [
        f"{_host_port(front)}={_host_port(back)}"
        for front, back in zip(
            (plan.front_world, *plan.front_agents), (plan.world_endpoint, *plan.agent_endpoints)
        )
    ]
    return [sys.executable, "-m", "deploy.runtime.fault_proxy", "--script", str(script)] + [
        a for route in routes for a in ("--route", route)
    ]


def _host_port(endpoint: str) -> str:
    return endpoint.split("/", 1)[1]


def write_fault_zenoh_config(plan: LaunchPlan) -> None:
    """Gossip scouting off (peers connect only where told: through the proxy); quick
    reconnection."""
    assert plan.zenoh_config_path is not None
    plan.zenoh_config_path.write_text(
        "// written by `swarm run --faults`: every link through the fault proxy\n"
        "{ scouting: { gossip: { enabled: false } },\n"
        "  connect: { retry: { period_init_ms: 100, period_max_ms: 500, period_increase_factor: "
        "1.5 } } }\n",
        encoding="utf-8",
    )


def agent_command(plan: LaunchPlan, robot_id: int, lease_s: float | None) -> list[str]:
    """The command line of robot ``robot_id``'s agent process."""
    return agent_command_line(agent_args(plan, robot_id, lease_s))


def agent_command_line(args: list[str]) -> list[str]:
    """``python -m deploy agent ARGS`` with this interpreter: how an agent process is started (and
    what a forked one shows as its title)."""
    return [sys.executable, "-m", "deploy", "agent", *args]


def agent_args(plan: LaunchPlan, robot_id: int, lease_s: float | None) -> list[str]:
    """`swarm agent`'s arguments for robot ``robot_id``."""
    if plan.router_endpoint is not None:  # a zenoh client of the router
        where = ["--connect", plan.router_endpoint, "--client"]
    else:
        where = [
            "--connect",
            world_connect_endpoint(plan),
            "--listen",
            plan.agent_endpoints[robot_id],
        ]
    args = [
        "--id",
        str(robot_id),
        *where,
        "--swarm-id",
        plan.swarm_id,
        "--config",
        str(plan.config_path),
    ]
    for front in plan.front_agents[:robot_id]:  # no gossip scouting behind the proxy: a full mesh
        args += ["--connect", front]
    if lease_s is not None:
        args += ["--lease-s", repr(lease_s)]
    return args + _secure_args(plan)


def start_agent(
    forks: AgentForkServer, plan: LaunchPlan, robot_id: int, lease_s: float | None
) -> ForkedProcess:
    """Robot ``robot_id``'s agent, forked by ``forks`` (log: logs/agent_<i>.log); the same
    process as ``agent_command``'s, whose command line it shows."""
    args = agent_args(plan, robot_id, lease_s)
    title = " ".join(agent_command_line(args))
    return forks.start(args, title, plan.log_dir / f"agent_{robot_id}.log")


def launch(
    config: RunConfig,
    out_dir: Path,
    *,
    mode: str = "lockstep",
    swarm_id: str | None = None,
    scenario: Path | None = None,
    lease_s: float | None = None,
    period_s: float | None = None,
    console: Console | None = None,
    secure_dir: Path | None = None,
    faults: Path | None = None,
    live_port: int | None = None,
    images: bool = True,
    topology: str = "auto",
) -> int:
    """Run the swarm as OS processes until the world finishes; returns the world's exit code.

    Ctrl-C (SIGINT) or SIGTERM stops every child: SIGINT, then SIGTERM, then SIGKILL.
    ``topology``: one of TOPOLOGIES (``auto``: ``choose_topology``; with ``faults``: ``peer``).
    """
    console = console or Console(stderr=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    n = config.world.n_robots
    chosen = "peer" if faults is not None and topology == "auto" else choose_topology(topology, n)
    plan = plan_launch(
        config,
        out_dir,
        swarm_id or new_swarm_id(),
        secure_dir=secure_dir,
        faults=faults is not None,
        topology=chosen,
    )
    write_config(config, plan.config_path)
    if faults is not None:
        write_fault_zenoh_config(plan)
    console.print(
        f"swarm id [bold]{plan.swarm_id}[/]  world endpoint [bold]{plan.world_endpoint}[/]"
    )
    console.print("  link control from another terminal:")
    secure = "" if secure_dir is None else f" SWARM_SECURE={secure_dir}"
    console.print(
        f"    export SWARM_CONNECT={world_connect_endpoint(plan)} SWARM_ID={plan.swarm_id}{secure}",
        soft_wrap=True,
    )
    console.print(
        "    swarm link list   (or: swarm link cut 0 1, partition ..., heal)", soft_wrap=True
    )
    console.print(f"  logs: {plan.log_dir}")
    why = f" (auto: {n} robots; a router above {ROUTER_ABOVE_ROBOTS})" if topology == "auto" else ""
    if plan.router_endpoint is not None:
        console.print(f"  topology: router at {plan.router_endpoint}{why}", soft_wrap=True)
    else:
        console.print(f"  topology: peer mesh{why}", soft_wrap=True)
    if live_port is not None:
        console.print(
            f"  live view: Foxglove -> Open connection -> ws://127.0.0.1:{live_port}",
            soft_wrap=True,
        )

    stop_requested = threading.Event()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, _frame):
        stop_requested.set()

    procs: list[subprocess.Popen | ForkedProcess] = []
    forks: AgentForkServer | None = None
    proxy: list[subprocess.Popen] = []  # the fault proxy or the router: stopped last
    stopped: list[str] = []  # the world's one line when a write error stopped the run
    try:
        for sig in previous:
            signal.signal(sig, on_signal)
        if faults is not None:
            proxy.append(start_fault_proxy(plan, faults))
        if plan.router_endpoint is not None:
            proxy.append(start_router(plan))
        world = start_process(
            world_command(plan, mode, scenario, lease_s, period_s, live_port, images),
            plan.log_dir / "world.log",
            stdout_pipe=True,
        )
        procs.append(world)
        # its imports run while the world's do
        forks = AgentForkServer(plan.log_dir / "agent_forks.log", swarm_id=plan.swarm_id)
        for i in range(config.world.n_robots):
            procs.append(start_agent(forks, plan, i, lease_s))
        world_code = _watch(
            world, procs, config.steps, stop_requested, console, plan.log_dir, stopped
        )
    finally:
        try:
            codes = stop_processes(procs)
        finally:  # also when a dead fork server leaves an agent's exit unknown (ForkServerError)
            if forks is not None:
                forks.close()
            stop_processes(proxy)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if stop_requested.is_set():
        console.print("[yellow]interrupted: every process stopped[/]")
        return 130
    names = ["world"] + [f"agent_{i}" for i in range(len(codes) - 1)]
    bad = {name: code for name, code in zip(names, codes) if code not in (0, EXIT_UNKNOWN)}
    if forks is not None and forks.lost:
        console.print(
            "[yellow]the agent fork server ended during the run: the agents' exit codes are "
            f"unknown; see {forks.log_path}[/]",
            soft_wrap=True,
        )
    if world_code == WRITE_ERROR_EXIT_CODE and stopped:
        for line in stopped:  # the file, the step, what was kept: the world's own words
            console.print(f"[red]error: {escape(line)}[/]", soft_wrap=True)
        bad.pop("world", None)
        console.print(f"partial run folder: [bold]{out_dir}[/]", soft_wrap=True)
    if bad:
        # a dead robot is part of what the swarm survives: the run still counts if the world
        # finished
        colour = "red" if world_code != 0 else "yellow"
        console.print(
            f"[{colour}]processes with a non-zero exit code: {bad}; see {plan.log_dir}[/]"
        )
    if world_code == 0:
        console.print(f"run folder: [bold]{out_dir}[/]")
    return world_code


def start_fault_proxy(plan: LaunchPlan, script: Path, timeout_s: float = 30.0) -> subprocess.Popen:
    """Start the fault proxy (log: logs/fault_proxy.log) and wait until it listens."""
    return _start_and_wait(
        "the fault proxy",
        fault_proxy_command(plan, script),
        plan.log_dir / "fault_proxy.log",
        READY_LINE,
        timeout_s,
    )


def start_router(plan: LaunchPlan, timeout_s: float = 60.0) -> subprocess.Popen:
    """Start `swarm router` (log: logs/router.log) and wait until it listens."""
    return _start_and_wait(
        "the router",
        router_command(plan),
        plan.log_dir / "router.log",
        ROUTER_READY_LINE,
        timeout_s,
    )


def _start_and_wait(
    what: str, args: list[str], log_path: Path, ready_line: str, timeout_s: float
) -> subprocess.Popen:
    """Start a helper process and wait until its log shows ``ready_line`` (RuntimeError if it
    exits or takes longer than ``timeout_s``)."""
    proc = start_process(args, log_path)
    deadline = time.monotonic() + timeout_s
    while ready_line not in (log_path.read_text(errors="replace") if log_path.is_file() else ""):
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_processes([proc])
            raise RuntimeError(f"{what} did not start; see {log_path}")
        time.sleep(0.05)
    return proc


def _watch(
    world: subprocess.Popen,
    procs: list[subprocess.Popen],
    steps: int,
    stop_requested: threading.Event,
    console: Console,
    log_dir: Path,
    stopped: list[str],
) -> int:
    """Follow the world's progress lines until it exits (or a stop is requested); returns its
    code. The world's STOPPED lines go to ``stopped``."""
    done = [0]
    notes: list[str] = []  # the world's WAITING lines, printed here (the reader is a thread)
    reader = threading.Thread(
        target=_read_progress, args=(world, done, stopped, notes), daemon=True
    )
    reader.start()
    columns = (
        TextColumn("[bold]swarm run"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("steps"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task("run", total=steps)
        reported: set[int] = set()
        while world.poll() is None:
            if stop_requested.is_set():
                break
            for i, p in enumerate(procs[1:]):
                if p.poll() is not None and p.returncode != 0 and i not in reported:
                    reported.add(i)
                    console.print(f"[yellow]agent {i} exited with code {p.returncode}[/]")
                    if done[0] == 0:  # before the first step: the world would wait in vain
                        console.print(f"[red]agent {i} failed to start; stopping the swarm[/]")
                        console.print(f"  {_last_error_line(Path(log_dir) / f'agent_{i}.log')}")
                        return 1
            while notes:
                console.print(f"[yellow]world: {notes.pop(0)}[/]", soft_wrap=True)
            progress.update(task, completed=done[0])
            time.sleep(0.1)
        progress.update(task, completed=done[0])
    if stop_requested.is_set():
        return 130
    reader.join(timeout=2.0)
    return world.wait()


def _last_error_line(log_path: Path) -> str:
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return f"(no log at {log_path})"
    errors = [line for line in lines if " ERROR " in line or "Error" in line]
    return (errors or lines or ["(empty log)"])[-1]


def _read_progress(
    world: subprocess.Popen, done: list[int], stopped: list[str], notes: list[str]
) -> None:
    """PROGRESS lines -> ``done[0]``; STOPPED lines (a write error) -> ``stopped``; WAITING
    lines -> ``notes``."""
    assert world.stdout is not None
    for raw in world.stdout:
        line = raw.decode(errors="replace").strip()
        parts = line.split()
        if len(parts) == 3 and parts[0] == PROGRESS_PREFIX and parts[1].isdigit():
            done[0] = int(parts[1])
        elif parts and parts[0] == STOPPED_PREFIX:
            stopped.append(line[len(STOPPED_PREFIX) :].strip())
        elif line.startswith(f"{WAITING_PREFIX} "):
            notes.append(line[len(WAITING_PREFIX) + 1 :])
