"""`swarm run`: start one world process and n agent processes on loopback, watch, stop, report.

Each process opens its own Zenoh session (peer mode, multicast scouting off, explicit loopback
endpoints picked here). The resolved run configuration is written once to ``<out>/config.toml``
and every process loads that file, so they all run the same (config, seed). The world prints one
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
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from deploy.config import RunConfig, write_config
from deploy.runtime.fault_proxy import READY_LINE
from deploy.runtime.processes import start_process, stop_processes
from deploy.runtime.world_process import PROGRESS_PREFIX
from protocol.zenoh_config import free_tcp_port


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


def new_swarm_id() -> str:
    return f"swarm-{uuid.uuid4().hex[:8]}"


def plan_launch(
    config: RunConfig,
    out_dir: Path,
    swarm_id: str,
    host: str = "127.0.0.1",
    secure_dir: Path | None = None,
    faults: bool = False,
) -> LaunchPlan:
    """Free loopback ports for the world and every agent; the config file path; the log folder.

    ``faults``: also one front port per process for the fault proxy, and a zenoh config file that
    switches gossip scouting off (so nobody learns a back port and connects around the proxy)."""
    n = config.world.n_robots
    ports = free_tcp_ports((2 if faults else 1) * (1 + n), host)
    protocol = "tcp" if secure_dir is None else "tls"
    endpoints = [f"{protocol}/{host}:{p}" for p in ports]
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
    return args + _secure_args(plan)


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
    args = [
        sys.executable,
        "-m",
        "deploy",
        "agent",
        "--id",
        str(robot_id),
        "--connect",
        world_connect_endpoint(plan),
        "--listen",
        plan.agent_endpoints[robot_id],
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
) -> int:
    """Run the swarm as OS processes until the world finishes; returns the world's exit code.

    Ctrl-C (SIGINT) or SIGTERM stops every child: SIGINT, then SIGTERM, then SIGKILL.
    """
    console = console or Console(stderr=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = plan_launch(
        config,
        out_dir,
        swarm_id or new_swarm_id(),
        secure_dir=secure_dir,
        faults=faults is not None,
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
    if live_port is not None:
        console.print(
            f"  live view: Foxglove -> Open connection -> ws://127.0.0.1:{live_port}",
            soft_wrap=True,
        )

    stop_requested = threading.Event()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, _frame):
        stop_requested.set()

    procs: list[subprocess.Popen] = []
    proxy: list[subprocess.Popen] = []
    try:
        for sig in previous:
            signal.signal(sig, on_signal)
        if faults is not None:
            proxy.append(start_fault_proxy(plan, faults))
        world = start_process(
            world_command(plan, mode, scenario, lease_s, period_s, live_port, images),
            plan.log_dir / "world.log",
            stdout_pipe=True,
        )
        procs.append(world)
        for i in range(config.world.n_robots):
            procs.append(
                start_process(agent_command(plan, i, lease_s), plan.log_dir / f"agent_{i}.log")
            )
        world_code = _watch(world, procs, config.steps, stop_requested, console, plan.log_dir)
    finally:
        codes = stop_processes(procs)
        stop_processes(proxy)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if stop_requested.is_set():
        console.print("[yellow]interrupted: every process stopped[/]")
        return 130
    names = ["world"] + [f"agent_{i}" for i in range(len(codes) - 1)]
    bad = {name: code for name, code in zip(names, codes) if code != 0}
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
    log_path = plan.log_dir / "fault_proxy.log"
    proxy = start_process(fault_proxy_command(plan, script), log_path)
    deadline = time.monotonic() + timeout_s
    while READY_LINE not in (log_path.read_text(errors="replace") if log_path.is_file() else ""):
        if proxy.poll() is not None or time.monotonic() > deadline:
            stop_processes([proxy])
            raise RuntimeError(f"the fault proxy did not start; see {log_path}")
        time.sleep(0.05)
    return proxy


def _watch(
    world: subprocess.Popen,
    procs: list[subprocess.Popen],
    steps: int,
    stop_requested: threading.Event,
    console: Console,
    log_dir: Path,
) -> int:
    """Follow the world's progress lines until it exits (or a stop is requested); returns its
    code."""
    done = [0]
    reader = threading.Thread(target=_read_progress, args=(world, done), daemon=True)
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


def _read_progress(world: subprocess.Popen, done: list[int]) -> None:
    assert world.stdout is not None
    for raw in world.stdout:
        parts = raw.decode(errors="replace").split()
        if len(parts) == 3 and parts[0] == PROGRESS_PREFIX and parts[1].isdigit():
            done[0] = int(parts[1])
