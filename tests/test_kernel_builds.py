"""`swarm build` (deploy/runtime/kernel_builds.py): every kernel back-end built ahead of its first
use, each in a child process, a failure one line naming the build."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from helpers_processes import swarm_cli
from typer.testing import CliRunner

from agent import facade_aot
from deploy.cli.app import app
from deploy.runtime.kernel_builds import BUILD_NAMES, build_kernels
from world import camera_aot


def test_the_defaults_are_built_and_said_with_their_time():
    said = []
    results = build_kernels(("camera-aot", "ray-cast-aot"), jobs=2, said=said.append)
    assert [r.build.name for r in results] == ["camera-aot", "ray-cast-aot"]
    assert all(r.error is None and r.seconds > 0 for r in results), results
    assert sorted(r.build.name for r in said) == ["camera-aot", "ray-cast-aot"]
    for build in (camera_aot.BUILD, facade_aot.BUILD):  # where the runs load them from
        assert build.module_path().is_file()


def test_unknown_builds_are_refused_before_anything_runs():
    with pytest.raises(ValueError, match=r"unknown kernel build\(s\) \['gpu'\]"):
        build_kernels(("camera-aot", "gpu"))
    result = CliRunner().invoke(app, ["build", "--only", "gpu"])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"error: --only gpu: not a kernel build; expected one of {', '.join(BUILD_NAMES)}"
    ]
    child = subprocess.run(
        [sys.executable, "-m", "deploy.runtime.kernel_builds"], capture_output=True, text=True
    )
    assert child.returncode == 2 and child.stderr.startswith("usage: python -m ")


def test_a_failing_build_is_one_line_naming_it_and_exit_1(tmp_path):
    fake = tmp_path / "numba"  # a numba that does not import, ahead of the real one
    fake.mkdir()
    (fake / "__init__.py").write_text("raise ImportError('this numba is broken')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.getcwd()])}
    done = subprocess.run(
        swarm_cli("build", "--only", "ray-cast-numba", "--only", "camera-aot"),
        capture_output=True,
        text=True,
        env=env,
    )
    assert done.returncode == 1, done.stderr
    errors = sorted(done.stderr.strip().splitlines())
    assert errors[0] == (
        "error: camera kernels (ahead of time, the world's default): RuntimeError: numba (its "
        "numba/_version.py) not found: the compiled camera kernels cannot be built or checked; "
        "install numba or the numpy renderer (CameraRenderer kernel 'numpy') needs no build"
    ), done.stderr
    assert errors[1] == (
        "error: ray-cast kernel (numba JIT cache): ImportError: this numba is broken"
    ), done.stderr
    assert "Traceback" not in done.stderr + done.stdout
