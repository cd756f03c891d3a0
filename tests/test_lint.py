"""The linter as part of the suite: `ruff check .` and `ruff format --check .` from the repository
root, with the rules of [tool.ruff] in pyproject.toml (the venv's ruff, via ``python -m ruff``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize(
    "args", [("check", "."), ("format", "--check", ".")], ids=["check", "format"]
)
def test_ruff_is_clean(args):
    result = subprocess.run(
        [sys.executable, "-m", "ruff", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, (
        f"`ruff {' '.join(args)}` from {ROOT} failed (exit {result.returncode}):\n"
        f"{result.stdout}{result.stderr}"
    )
