"""Test helpers for multi-process runs: unique swarm ids, orphan checks, log checks."""

from __future__ import annotations

import atexit
import shutil
import sys
import tempfile
import time
import uuid
from pathlib import Path

from deploy.runtime.processes import pids_with_cmdline_containing, start_process

SESSION_CLOSED_LINE = "zenoh session closed"


def unique_swarm_id(prefix: str = "t") -> str:
    """A swarm id no other test (or stray process) uses: it is also the token the orphan scan looks
    for."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


def swarm_cli(*args: str) -> list[str]:
    """The command line of ``swarm ARGS`` run with this interpreter."""
    return [sys.executable, "-m", "deploy", *args]


def assert_no_orphans(token: str, timeout_s: float = 10.0) -> None:
    """Fail if a process whose command line contains ``token`` is still alive after
    ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    left = pids_with_cmdline_containing(token)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = pids_with_cmdline_containing(token)
    assert not left, f"processes left running: {left}"


def assert_sessions_closed(log_dir: Path, names: list[str]) -> None:
    """Every named process log (``<name>.log``) reports that its zenoh session closed."""
    for name in names:
        text = (log_dir / f"{name}.log").read_text(errors="replace")
        assert SESSION_CLOSED_LINE in text, (
            f"{name}.log has no '{SESSION_CLOSED_LINE}' line:\n{text[-2000:]}"
        )


def make_untrained_model(path: Path, seed: int = 0) -> Path:
    """A real (untrained, seeded) landmark CNN for the default city, saved where ``--model`` can
    load it.

    The distributed tests need the agents' subprocesses to run the true classifier code path
    without waiting for `swarm classifier train`. Its card states identity view and fusion
    calibrations, so the default config runs it.
    """
    import torch

    from agent.classifier.dataset import class_names_for
    from agent.classifier.model import CnnArchitecture, LandmarkCnn, save_model
    from world.default_map import default_city

    city = default_city()
    names = class_names_for(city)
    torch.manual_seed(seed)
    model = LandmarkCnn(CnnArchitecture(n_classes=len(names)))
    n = len(names)
    card = {
        "map_id": city.map_id,
        "map_name": city.name,
        "class_names": names,
        # identity calibrations (the vector as it is), which the default config requires a card
        # to state: offsets 0 and uniform class shares; the fusion exponents of the old defaults
        "view_calibration": {"offsets": [0.0] * n, "class_shares": [1.0 / n] * n},
        "fusion_calibration": {"neighbour_exponent": 0.1, "fused_exponent": 1.0},
    }
    save_model(model, card, path)
    return path


def write_test_config(path: Path, model_path: Path, **values) -> Path:
    """A small RunConfig TOML (top-level keys and dotted ``table.key`` names) using
    ``model_path``. No figures unless ``figures=True`` (matplotlib takes seconds per run, and most
    tests read metrics.json and run.mcap only)."""
    values = {"figures": False, **values}
    tables: dict[str, dict] = {"": {"model_path": str(model_path)}}
    for dotted, value in values.items():
        table, _, key = dotted.rpartition(".")
        tables.setdefault(table, {})[key] = value
    lines = []
    for table, items in sorted(tables.items()):
        if table:
            lines.append(f"[{table}]")
        for key, value in items.items():
            if isinstance(value, bool):
                lines.append(f"{key} = {str(value).lower()}")
            elif isinstance(value, str):
                lines.append(f'{key} = "{value}"')
            else:
                lines.append(f"{key} = {value!r}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def wait_for_text(path: Path, text: str, timeout_s: float, procs=()) -> None:
    """Wait until ``text`` appears in the file at ``path`` (fail early if a watched process
    died)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text(errors="replace"):
            return
        dead = [p.args for p in procs if p.poll() is not None]
        assert not dead, f"process ended while waiting for {text!r} in {path}: {dead}"
        time.sleep(0.1)
    content = path.read_text(errors="replace")[-3000:] if path.is_file() else "(missing)"
    raise AssertionError(f"{text!r} not in {path} after {timeout_s} s:\n{content}")


def start_swarm(
    tmp_path: Path,
    model_path: Path,
    swarm_id: str,
    steps: int,
    n_robots: int,
    lease_s: float = 1.0,
    world_delay_s: float = 0.0,
    world_args: tuple[str, ...] = (),
    world_first: bool = False,
    with_agents: bool = True,
    mode: str = "lockstep",
    period_s: float | None = None,
    **values,
):
    """World + agents as OS processes (no launcher), for tests that need to poke at single
    processes.

    ``values`` are config keys (dotted ``table.key`` names) on top of the small defaults below.
    Returns (LaunchPlan, [world, agent 0, ...]); the config is ``tmp_path / "swarm.toml"``.
    Agents start first (after them, the world waits ``world_delay_s``) unless ``world_first``: then
    the world's link queryable answers while it waits, and ``with_agents=False`` leaves the agents
    to ``start_agents``."""
    config_file = write_test_config(
        tmp_path / "swarm.toml",
        model_path,
        steps=steps,
        **{
            "world.n_robots": n_robots,
            "agent.filter.n_particles": 200,
            "agent.gossip_round_timeout_s": 2.0,
            **values,
        },
    )
    from deploy.config import load_config, write_config
    from deploy.runtime.launcher import plan_launch, world_command

    config = load_config(config_file)
    out = tmp_path / "run"
    out.mkdir()
    plan = plan_launch(config, out, swarm_id)
    write_config(config, plan.config_path)
    agents = [] if world_first or not with_agents else start_agents(plan, n_robots, lease_s)
    time.sleep(world_delay_s)
    world = start_process(
        world_command(plan, mode, None, lease_s, period_s) + list(world_args),
        plan.log_dir / "world.log",
    )
    if world_first and with_agents:
        agents = start_agents(plan, n_robots, lease_s)
    return plan, [world, *agents]


def start_agents(plan, n_robots: int, lease_s: float) -> list:
    """Agent processes 0 .. n_robots-1 of ``plan``, each logging to ``agent_<i>.log``: forked,
    as `swarm run` starts them, by this test process's fork server."""
    from deploy.runtime.launcher import start_agent

    return [start_agent(agent_forks(), plan, i, lease_s) for i in range(n_robots)]


_AGENT_FORKS = []  # this test process's fork server, made on first use


def agent_forks():
    """One agent fork server per test process (an xdist worker): the agents' imports are paid
    once there, not once per agent. Closed (and its log folder removed) when the process exits."""
    if not _AGENT_FORKS:
        from deploy.runtime.agent_forks import AgentForkServer

        folder = Path(tempfile.mkdtemp(prefix="swarm-tests-forks-"))
        server = AgentForkServer(folder / "agent_forks.log", swarm_id="tests")
        _AGENT_FORKS.append(server)

        def close():
            server.close()
            shutil.rmtree(folder, ignore_errors=True)

        atexit.register(close)
    return _AGENT_FORKS[0]
