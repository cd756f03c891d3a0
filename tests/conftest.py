"""Shared fixtures: small hand-built cities and the untrained model that process tests start agents
with.

Shared fakes that tests construct themselves (not fixtures) live in tests/fakes.py.
"""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
from pathlib import Path

import pytest
from helpers_processes import make_untrained_model
from shared_runs import KillAndCutRun, run_kill_and_cut

from deploy.bench.synthetic_city import city_from_footprints, square
from world.default_map import default_city

# The suite starts a few hundred Python processes (swarm runs, CLI checks). Where
# PYTHONDONTWRITEBYTECODE is set (this machine sets it for every shell), none of them writes a
# bytecode cache, and each one compiles the ~170 modules of ours it imports again: ~0.45 s of CPU
# per process start (a fresh clone, `python -c "import deploy.runtime.agent_process"`: 1.72 s vs
# 1.25 s). The suite's own processes (its workers and everything they start) may write it
# (__pycache__/, git-ignored).
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False


@pytest.fixture(scope="session")
def row_city():
    """Building 0 = [10, 20] x [-5, 5]; building 1 = [25, 35] x [-5, 5] right behind it; bounds
    [-20, 50] x [-20, 20]."""
    return city_from_footprints(
        "row", [square(15, 0, 5), square(30, 0, 5)], (-20.0, -20.0, 50.0, 20.0)
    )


@pytest.fixture(scope="module")
def city():
    """The shipped default city (a test module may override `city` with a city of its own)."""
    return default_city()


@pytest.fixture(scope="session")
def model_path(tmp_path_factory) -> Path:
    """An untrained classifier checkpoint (right shapes, no learning) for agent processes, read
    only: made once per suite run, by the first xdist worker that asks (under a lock, in the
    workers' common temporary directory); the others load it (a worker's first ONNX export
    costs seconds)."""
    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = shared.parent  # the base directory every worker's temporary directory is in
    final = shared / "untrained-model"
    with open(shared / "untrained-model.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not final.is_dir():
            making = Path(tempfile.mkdtemp(prefix="untrained-model.", dir=shared))
            make_untrained_model(making / "untrained.pt")
            making.rename(final)  # whole or not at all
    return final / "untrained.pt"


@pytest.fixture(scope="session")
def kill_and_cut_run(tmp_path_factory, model_path) -> KillAndCutRun:
    """The one 4-robot run (late world, link cut, SIGKILL) that three tests read
    (tests/shared_runs.py)."""
    run_dir = tmp_path_factory.mktemp("kill_and_cut") / "swarm"
    run_dir.mkdir()
    return run_kill_and_cut(run_dir, model_path)
