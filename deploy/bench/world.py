"""World step time on the default map: ``python -m deploy.bench.world``.

Prints the mean wall time of ``SwarmWorld.step()`` for 5 and 50 robots, with the camera renderer
and with rendering replaced by a constant blank image (formation, eq (1), sensors, comm graph only).
50 robots drive as the formation controller arranges them: rows of 5 following each other.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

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


def time_world_step_ms(n_robots: int, render: bool, steps: int, seed: int = 0) -> float:
    """Mean wall time of one world step [ms] after ``reset``."""
    city = default_city()
    config = dataclasses.replace(WorldConfig(), n_robots=n_robots)
    renderer = None if render else BlankRenderer(config.camera.width_px, config.camera.height_px)
    world = SwarmWorld(city, config, renderer=renderer)
    world.reset(seed=seed)
    world.step()                                   # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        world.step()
    return (time.perf_counter() - start) / steps * 1e3


def main() -> None:
    for n_robots, steps in ((5, 200), (50, 40)):
        with_images = time_world_step_ms(n_robots, render=True, steps=steps)
        without = time_world_step_ms(n_robots, render=False, steps=steps * 5)
        print(f"{n_robots:3d} robots: {with_images:8.2f} ms/step with images, "
              f"{without:7.2f} ms/step without rendering")


if __name__ == "__main__":
    main()
