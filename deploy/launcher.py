"""`swarm run`: start one world process and n agent processes on loopback, watch, stop, report.

Each process opens its own Zenoh session (peer mode, multicast scouting off, explicit loopback
endpoints picked here). The resolved run configuration is written once to ``<out>/config.toml``
and every process loads that file, so they all run the same (config, seed). The world prints one
``PROGRESS <step> <steps>`` line per step on stdout; everything else goes to ``<out>/logs/*.log``.
"""
from __future__ import annotations

import math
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

from deploy.config import RunConfig
from deploy.processes import start_process, stop_processes
from deploy.world_process import PROGRESS_PREFIX
from protocol.zenoh_config import free_tcp_port


@dataclass(frozen=True)
class LaunchPlan:
    swarm_id: str
    world_endpoint: str
    agent_endpoints: tuple[str, ...]
    out_dir: Path
    config_path: Path
    log_dir: Path
    secure_dir: Path | None = None    # --secure DIR: every process uses its identity in DIR, tls/ endpoints


def new_swarm_id() -> str:
    return f"swarm-{uuid.uuid4().hex[:8]}"


def plan_launch(config: RunConfig, out_dir: Path, swarm_id: str, host: str = "127.0.0.1",
                secure_dir: Path | None = None) -> LaunchPlan:
    """Free loopback ports for the world and every agent; the config file path; the log folder."""
    ports = free_tcp_ports(1 + config.world.n_robots, host)
    protocol = "tcp" if secure_dir is None else "tls"
    return LaunchPlan(
        swarm_id=swarm_id,
        world_endpoint=f"{protocol}/{host}:{ports[0]}",
        agent_endpoints=tuple(f"{protocol}/{host}:{p}" for p in ports[1:]),
        out_dir=out_dir, config_path=out_dir / "config.toml", log_dir=out_dir / "logs", secure_dir=secure_dir)


def free_tcp_ports(count: int, host: str) -> list[int]:
    """``count`` distinct free ports (asked one by one; distinct because each is checked against the others)."""
    ports: list[int] = []
    while len(ports) < count:
        port = free_tcp_port(host)
        if port not in ports:
            ports.append(port)
    return ports


def world_command(plan: LaunchPlan, mode: str, scenario: Path | None, lease_s: float | None,
                  period_s: float | None = None) -> list[str]:
    args = [sys.executable, "-m", "deploy", "world", "--listen", plan.world_endpoint,
            "--swarm-id", plan.swarm_id, "--config", str(plan.config_path), "--mode", mode,
            "--out", str(plan.out_dir), "--progress"]
    if scenario is not None:
        args += ["--scenario", str(scenario)]
    if lease_s is not None:
        args += ["--lease-s", repr(lease_s)]
    if period_s is not None:
        args += ["--period-s", repr(period_s)]
    return args + _secure_args(plan)


def _secure_args(plan: LaunchPlan) -> list[str]:
    return [] if plan.secure_dir is None else ["--secure", str(plan.secure_dir)]


def agent_command(plan: LaunchPlan, robot_id: int, lease_s: float | None) -> list[str]:
    args = [sys.executable, "-m", "deploy", "agent", "--id", str(robot_id),
            "--connect", plan.world_endpoint, "--listen", plan.agent_endpoints[robot_id],
            "--swarm-id", plan.swarm_id, "--config", str(plan.config_path)]
    if lease_s is not None:
        args += ["--lease-s", repr(lease_s)]
    return args + _secure_args(plan)


def launch(config: RunConfig, out_dir: Path, *, mode: str = "lockstep", swarm_id: str | None = None,
           scenario: Path | None = None, lease_s: float | None = None, period_s: float | None = None,
           console: Console | None = None, secure_dir: Path | None = None) -> int:
    """Run the swarm as OS processes until the world finishes; returns the world's exit code.

    Ctrl-C (SIGINT) or SIGTERM stops every child: SIGINT, then SIGTERM, then SIGKILL.
    """
    console = console or Console(stderr=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = plan_launch(config, out_dir, swarm_id or new_swarm_id(), secure_dir=secure_dir)
    write_config_toml(config, plan.config_path)
    console.print(f"swarm id [bold]{plan.swarm_id}[/]  world endpoint [bold]{plan.world_endpoint}[/]")
    console.print("  link control from another terminal:")
    secure = "" if secure_dir is None else f" SWARM_SECURE={secure_dir}"
    console.print(f"    export SWARM_CONNECT={plan.world_endpoint} SWARM_ID={plan.swarm_id}{secure}", soft_wrap=True)
    console.print("    swarm link list   (or: swarm link cut 0 1, partition ..., heal)", soft_wrap=True)
    console.print(f"  logs: {plan.log_dir}")

    stop_requested = threading.Event()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, _frame):
        stop_requested.set()

    procs: list[subprocess.Popen] = []
    try:
        for sig in previous:
            signal.signal(sig, on_signal)
        world = start_process(world_command(plan, mode, scenario, lease_s, period_s), plan.log_dir / "world.log",
                              stdout_pipe=True)
        procs.append(world)
        for i in range(config.world.n_robots):
            procs.append(start_process(agent_command(plan, i, lease_s), plan.log_dir / f"agent_{i}.log"))
        world_code = _watch(world, procs, config.steps, stop_requested, console, plan.log_dir)
    finally:
        codes = stop_processes(procs)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if stop_requested.is_set():
        console.print("[yellow]interrupted: every process stopped[/]")
        return 130
    names = ["world"] + [f"agent_{i}" for i in range(len(codes) - 1)]
    bad = {name: code for name, code in zip(names, codes) if code != 0}
    if bad:
        # a dead robot is part of what the swarm survives: the run still counts if the world finished
        colour = "red" if world_code != 0 else "yellow"
        console.print(f"[{colour}]processes with a non-zero exit code: {bad}; see {plan.log_dir}[/]")
    if world_code == 0:
        console.print(f"run folder: [bold]{out_dir}[/]")
    return world_code


def _watch(world: subprocess.Popen, procs: list[subprocess.Popen], steps: int,
           stop_requested: threading.Event, console: Console, log_dir: Path) -> int:
    """Follow the world's progress lines until it exits (or a stop is requested); returns its code."""
    done = [0]
    reader = threading.Thread(target=_read_progress, args=(world, done), daemon=True)
    reader.start()
    columns = (TextColumn("[bold]swarm run"), BarColumn(), MofNCompleteColumn(), TextColumn("steps"),
               TimeElapsedColumn())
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
                    if done[0] == 0:       # before the first step: the world would wait in vain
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


def write_config_toml(config: RunConfig, path: Path) -> None:
    """The resolved configuration as TOML that ``deploy.config.load_config`` reads back identically.

    Only values that differ from the defaults are written (the file stays short and readable).
    """
    lines: list[str] = []
    _toml_table(_differences(config.to_dict(), RunConfig().to_dict()), [], lines)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _differences(values: dict, defaults: dict) -> dict:
    out = {}
    for key, value in values.items():
        if isinstance(value, dict):
            inner = _differences(value, defaults[key])
            if inner:
                out[key] = inner
        elif value != defaults[key]:
            out[key] = value
    return out


def _toml_table(table: dict, prefix: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and v is not None}
    if prefix and scalars:
        lines.append(f"[{'.'.join(prefix)}]")
    for key, value in scalars.items():
        lines.append(f"{key} = {_toml_value(value, '.'.join(prefix + [key]))}")
    for key, value in table.items():
        if isinstance(value, dict):
            _toml_table(value, prefix + [key], lines)


def _toml_value(value: object, name: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"config value {name} = {value} cannot be written to TOML")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise ValueError(f"config value {name} has unsupported type {type(value).__name__}")
