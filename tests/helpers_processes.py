"""Test helpers for multi-process runs: unique swarm ids, orphan checks, log checks."""
from __future__ import annotations

import sys
import time
import uuid
from pathlib import Path

from deploy.processes import pids_with_cmdline_containing

SESSION_CLOSED_LINE = "zenoh session closed"


def unique_swarm_id(prefix: str = "t") -> str:
    """A swarm id no other test (or stray process) uses: it is also the token the orphan scan looks for."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


def swarm_cli(*args: str) -> list[str]:
    """The command line of ``swarm ARGS`` run with this interpreter."""
    return [sys.executable, "-m", "deploy", *args]


def assert_no_orphans(token: str, timeout_s: float = 10.0) -> None:
    """Fail if a process whose command line contains ``token`` is still alive after ``timeout_s``."""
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
        assert SESSION_CLOSED_LINE in text, f"{name}.log has no '{SESSION_CLOSED_LINE}' line:\n{text[-2000:]}"


def make_untrained_model(path: Path, seed: int = 0) -> Path:
    """A real (untrained, seeded) landmark CNN for the default city, saved where ``--model`` can load it.

    The distributed tests need the agents' subprocesses to run the true classifier code path
    without waiting for `swarm classifier train`.
    """
    import torch

    from agent.classifier.dataset import class_names_for
    from agent.classifier.model import CnnArchitecture, LandmarkCnn, save_model
    from world.default_map import default_city

    city = default_city()
    names = class_names_for(city)
    torch.manual_seed(seed)
    model = LandmarkCnn(CnnArchitecture(n_classes=len(names)))
    save_model(model, {"map_id": city.map_id, "map_name": city.name, "class_names": names}, path)
    return path
