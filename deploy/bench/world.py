"""World step time on the default map: ``python -m deploy.bench.world [--robots 5 50] [--steps K]
[--repeats N] [--json]``.

Per robot count, the mean wall time of ``SwarmWorld.step()`` with the camera rendered by the numba
JIT kernels (world/camera_kernels.py; the world's default is their ahead-of-time build, as fast
within a few per cent: ``deploy.bench.render`` compares the two), by the numpy twin (the old path,
the reference), and with rendering replaced by a constant blank image (formation, eq (1), sensors,
comm graph only). The three are timed in turns, ``--repeats`` times each, so load from other
processes hits them alike; the figures are medians over the repeats (wall time, and this process's
CPU time, which a loaded machine inflates less), and ``speedup`` is numpy / numba wall time in one
run. Robots drive as the formation controller arranges them (50 robots: rows of 5 following each
other).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from world.camera import CameraRenderer
from world.config import WorldConfig
from world.default_map import default_city
from world.env import SwarmWorld


class BlankRenderer:
    """Stands in for the camera: a constant image, no ray casting (used to time everything else)."""

    def __init__(self, width_px: int, height_px: int) -> None:
        self._image = np.zeros((height_px, width_px, 3), dtype=np.uint8)

    def render(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self._image

    def render_batch(self, poses: np.ndarray, rngs: list) -> np.ndarray:
        return np.broadcast_to(self._image, (len(poses), *self._image.shape))

    def labels(self, poses: np.ndarray) -> np.ndarray:
        raise RuntimeError("BlankRenderer has no labels; ground truth is not timed here")


def make_world(n_robots: int, renderer: str, seed: int = 0) -> SwarmWorld:
    """A reset world of n_robots whose camera is "numba", "numpy" or "blank"."""
    city = default_city()
    config = dataclasses.replace(WorldConfig(), n_robots=n_robots)
    if renderer == "blank":
        camera = BlankRenderer(config.camera.width_px, config.camera.height_px)
    else:
        camera = CameraRenderer(city, config.camera, kernel=renderer)
    world = SwarmWorld(city, config, renderer=camera)
    world.reset(seed=seed)
    world.step()  # warm-up (and the kernels' first call)
    return world


def time_steps_ms(world: SwarmWorld, steps: int) -> tuple[float, float]:
    """Mean wall time and mean CPU time (this process) of the next ``steps`` world steps [ms]."""
    start, start_cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        world.step()
    return (time.perf_counter() - start) / steps * 1e3, (
        time.process_time() - start_cpu
    ) / steps * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[5, 50])
    parser.add_argument("--steps", type=int, default=10, help="world steps per timing")
    parser.add_argument(
        "--repeats", type=int, default=5, help="timings per renderer (median reported)"
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per robot count")
    args = parser.parse_args()
    if min(args.robots) < 1 or args.steps < 1 or args.repeats < 1:
        parser.error("--robots, --steps and --repeats must be >= 1")
    for n_robots in args.robots:
        worlds = {name: make_world(n_robots, name) for name in ("numba", "numpy", "blank")}
        times = {name: [] for name in worlds}
        for _ in range(args.repeats):
            for name, world in worlds.items():
                times[name].append(time_steps_ms(world, args.steps))
        ms = {
            name: float(np.median([wall for wall, _ in values])) for name, values in times.items()
        }
        cpu = {
            name: float(np.median([used for _, used in values])) for name, values in times.items()
        }
        result = {
            "robots": n_robots,
            "steps": args.steps,
            "repeats": args.repeats,
            "step_ms_numba": ms["numba"],
            "step_ms_numpy": ms["numpy"],
            "step_ms_blank": ms["blank"],
            "cpu_ms_numba": cpu["numba"],
            "cpu_ms_numpy": cpu["numpy"],
            "cpu_ms_blank": cpu["blank"],
            "speedup": ms["numpy"] / ms["numba"],
        }
        if args.json:
            print(json.dumps(result))
        else:
            print(
                f"{n_robots:3d} robots: {ms['numba']:8.2f} ms/step with images (numba), "
                f"{ms['numpy']:8.2f} ms/step (numpy, old path) -> {result['speedup']:.1f}x; "
                f"{ms['blank']:7.2f} ms/step without rendering "
                f"(median of {args.repeats} x {args.steps} steps); CPU ms/step numba "
                f"{cpu['numba']:.2f}, "
                f"numpy {cpu['numpy']:.2f}, blank {cpu['blank']:.2f}"
            )


if __name__ == "__main__":
    main()
