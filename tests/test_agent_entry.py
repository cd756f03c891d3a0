"""The agent process loads only what it runs (issue 9): `python -m deploy agent` (what `swarm run`
starts) without typer, click, rich, pydantic, torch, numba, matplotlib, mcap, shapely, foxglove, or
OpenSSL's libcrypto; and `swarm agent` (through typer) takes the same options and errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from helpers_processes import swarm_cli, unique_swarm_id, wait_for_text

from deploy.runtime.processes import start_process, stop_processes

NOT_IN_AN_AGENT = {
    "typer",
    "click",
    "rich",
    "pydantic",
    "pydantic_core",
    "torch",
    "numba",
    "llvmlite",
    "matplotlib",
    "mcap",
    "shapely",
    "foxglove",
    "scipy",
    "onnx",
    "onnxruntime",
    "PIL",
}
NOT_MAPPED = ("libcrypto", "libtorch", "_pydantic_core", "libllvmlite")


def _imported_top_level(stderr_text: str) -> set[str]:
    """Top-level module names of the ``-X importtime`` lines."""
    names = set()
    for line in stderr_text.splitlines():
        if line.startswith("import time:") and line.count("|") == 2:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


def test_agent_process_loads_only_what_it_runs(tmp_path):
    swarm_id = unique_swarm_id("lean")
    log_path = tmp_path / "agent.log"
    agent = start_process(
        [
            sys.executable,
            "-X",
            "importtime",
            "-m",
            "deploy",
            "agent",
            "--id",
            "0",
            "--swarm-id",
            swarm_id,
            "--connect",
            "tcp/127.0.0.1:9",
            "--world-timeout-s",
            "60",
        ],
        log_path,
    )
    try:
        wait_for_text(log_path, "waiting for frames", 60.0, [agent])  # pipeline built, session open
        maps = Path(f"/proc/{agent.pid}/maps").read_text()
    finally:
        stop_processes([agent])
    imported = _imported_top_level(log_path.read_text(errors="replace"))
    assert {"numpy", "zenoh", "cv2", "agent", "protocol"} <= imported  # the instrument sees imports
    assert imported & NOT_IN_AN_AGENT == set()
    assert [lib for lib in NOT_MAPPED if lib in maps] == []


@pytest.mark.slow
def test_swarm_agent_through_typer_and_without_it_give_the_same_errors(tmp_path):
    typer_cli = [sys.executable, "-c", "from deploy.cli.app import main; main()", "agent"]
    for args, message in (
        (["--id", "9"], "error: --id 9 is outside the swarm (0..4)"),
        (["--id", "0", "--connect", "udp/x"], "error: --connect: endpoint 'udp/x' must look like"),
        (["--id", "x"], "error: argument --id: invalid int value: 'x'"),
        (["--id", "0", "--config", str(tmp_path / "none.toml")], "config file not found"),
        (
            ["--id", "0", "--client", "--listen", "tcp/127.0.0.1:7450"],
            "error: --client opens no listening port: leave out --listen",
        ),
    ):
        for command in (swarm_cli("agent", *args), typer_cli + args):
            done = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
            assert done.returncode == 2, (command, done.stderr)
            lines = done.stderr.strip().splitlines()
            assert len(lines) == 1 and message in lines[0], (command, done.stderr)
