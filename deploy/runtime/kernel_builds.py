"""`swarm build`: compile every kernel back-end now, side by side, instead of at first use.

Each compiled kernel is otherwise built by the first process that needs it (world/aot_kernels.py
for the ahead-of-time modules, numba's cache for the JIT ones): 15-25 s of CPU each on this
machine, paid by the first `swarm run` (its world and agents wait for it) or the first test that
asks. Here each build runs in a child process of its own (``python -m deploy.runtime.kernel_builds
NAME``), as many at once as there are cores, and every one is said in a line with its time. The
builds are the ones the runs use; this module only asks for them early.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass


def _camera_aot() -> None:
    from world import camera_aot

    camera_aot.load()


def _ray_cast_aot() -> None:
    from agent import facade_aot

    facade_aot.load()


def _camera_numba() -> None:
    from world.camera import CameraRenderer
    from world.config import CameraConfig
    from world.default_map import default_city

    CameraRenderer(default_city(), CameraConfig(), kernel="numba")  # its warm-up compiles


def _ray_cast_numba() -> None:
    import numpy as np

    from agent.facade_index import make_facade_index
    from world.default_map import default_city

    city = default_city()
    xmin, ymin, xmax, ymax = city.bounds
    particles = np.array([[xmin, ymin, 0.0], [xmax, ymax, 1.0]])
    for kind in ("brute", "grid"):  # one kernel, called with the arguments of both
        make_facade_index(city, kind, 0, 10.0, backend="numba").view(particles, 40.0)


@dataclass(frozen=True)
class KernelBuild:
    name: str  # the child's command-line word
    what: str  # for the user
    run: Callable[[], None]


BUILDS = (
    KernelBuild("camera-aot", "camera kernels (ahead of time, the world's default)", _camera_aot),
    KernelBuild(
        "ray-cast-aot", "ray-cast kernel (ahead of time, the agents' default)", _ray_cast_aot
    ),
    KernelBuild("camera-numba", "camera kernels (numba JIT cache)", _camera_numba),
    KernelBuild("ray-cast-numba", "ray-cast kernel (numba JIT cache)", _ray_cast_numba),
)
BUILD_NAMES = tuple(build.name for build in BUILDS)


@dataclass(frozen=True)
class BuildResult:
    build: KernelBuild
    seconds: float
    error: str | None  # the child's last line of output when it failed


def unknown_builds(names: tuple[str, ...]) -> list[str]:
    """The names in ``names`` that are no build of BUILDS, in their order."""
    return [name for name in dict.fromkeys(names) if name not in BUILD_NAMES]


def build_kernels(
    names: tuple[str, ...] = BUILD_NAMES,
    jobs: int | None = None,
    said: Callable[[BuildResult], None] = lambda result: None,
) -> list[BuildResult]:
    """Run the builds ``names`` (a ValueError names an unknown one), ``jobs`` child processes at a
    time (default: one per core); ``said`` hears of each as it ends. Results in BUILDS order."""
    unknown = unknown_builds(names)
    if unknown:
        raise ValueError(
            f"unknown kernel build(s) {sorted(unknown)}; expected some of {list(BUILD_NAMES)}"
        )
    jobs = max(1, jobs or os.cpu_count() or 1)
    chosen = [build for build in BUILDS if build.name in names]

    def run_child(build: KernelBuild) -> BuildResult:
        started = time.monotonic()
        done = subprocess.run(
            [sys.executable, "-m", __name__, build.name], capture_output=True, text=True
        )
        lines = (done.stderr or done.stdout).strip().splitlines()
        error = None if done.returncode == 0 else (lines or [f"exit code {done.returncode}"])[-1]
        return BuildResult(build, time.monotonic() - started, error)

    results: dict[str, BuildResult] = {}
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        for future in as_completed([pool.submit(run_child, build) for build in chosen]):
            result = future.result()
            results[result.build.name] = result
            said(result)
    return [results[build.name] for build in chosen]


def main(argv: list[str]) -> int:
    """``python -m deploy.runtime.kernel_builds NAME``: one build, in this process."""
    by_name = {build.name: build for build in BUILDS}
    if len(argv) != 1 or argv[0] not in by_name:
        print(
            "usage: python -m deploy.runtime.kernel_builds NAME (one of "
            f"{', '.join(BUILD_NAMES)}); `swarm build` runs them all",
            file=sys.stderr,
        )
        return 2
    try:
        by_name[argv[0]].run()
    except Exception as error:  # the parent shows this one line, not a traceback
        print(f"{type(error).__name__}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
