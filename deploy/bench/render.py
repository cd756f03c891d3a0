"""Camera benchmark: `python -m deploy.bench.render [--poses N] [--seed S]` on the default city.

Prints render time per image (mean, p95) over random free-space poses, and label time
(one pose through ``label``, and per pose through the vectorised ``labels``).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from world.camera import CameraRenderer
from world.config import CameraConfig
from world.default_map import default_city


def random_free_poses(city, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) poses uniform over the free space of the map's bounds, uniform yaw."""
    xmin, ymin, xmax, ymax = city.bounds
    poses = np.zeros((0, 3))
    while len(poses) < n:
        points = rng.uniform([xmin, ymin], [xmax, ymax], size=(2 * n, 2))
        points = points[city.is_free(points)]
        poses = np.vstack([poses, np.column_stack([points, rng.uniform(-np.pi, np.pi, len(points))])])
    return poses[:n]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.poses < 1:
        parser.error("--poses must be >= 1")
    city = default_city()
    config = CameraConfig()
    renderer = CameraRenderer(city, config)
    rng = np.random.default_rng(args.seed)
    poses = random_free_poses(city, args.poses, rng)
    renderer.render(poses[0], rng)                      # warm-up
    render_ms = []
    for pose in poses:
        start = time.perf_counter()
        renderer.render(pose, rng)
        render_ms.append(1e3 * (time.perf_counter() - start))
    label_ms = []
    for pose in poses:
        start = time.perf_counter()
        renderer.label(pose)
        label_ms.append(1e3 * (time.perf_counter() - start))
    many = random_free_poses(city, 10000, rng)
    start = time.perf_counter()
    renderer.labels(many)
    labels_us = 1e6 * (time.perf_counter() - start) / len(many)
    print(f"map {city.name}: {city.n_landmarks} buildings, {len(city.facade_start)} facades, "
          f"{len(city.clutter)} clutter; image {config.width_px}x{config.height_px}; {len(poses)} poses")
    print(f"render: mean {np.mean(render_ms):.2f} ms, p95 {np.percentile(render_ms, 95):.2f} ms per image")
    print(f"label:  mean {np.mean(label_ms):.3f} ms per pose (single); "
          f"labels: {labels_us:.2f} us per pose (vectorised, {len(many)} poses)")


if __name__ == "__main__":
    main()
