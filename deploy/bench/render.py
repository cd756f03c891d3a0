"""Camera benchmark: `python -m deploy.bench.render [--poses N] [--seed S] [--batch B] [--repeats
K]` on the default city.

Prints render time per image over random free-space poses for the three camera kernels (aot, the
default: the compiled kernels built ahead of time; numba, the same source JIT; their numpy twin, the
old path), one image at a time (mean, p95) and in batches of B (``render_batch``, as the world
renders all robots; median of K passes over all poses), with the numpy / aot and aot / numba ratios
of the same run; the kernels are timed in turns. Then label time (one pose
through ``label``, and per pose through the vectorised ``labels``).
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
        poses = np.vstack(
            [poses, np.column_stack([points, rng.uniform(-np.pi, np.pi, len(points))])]
        )
    return poses[:n]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=50, help="images per render_batch call")
    parser.add_argument("--repeats", type=int, default=3, help="batched passes per kernel (median)")
    args = parser.parse_args()
    if args.poses < 1 or args.batch < 1 or args.repeats < 1:
        parser.error("--poses, --batch and --repeats must be >= 1")
    city = default_city()
    config = CameraConfig()
    renderers = {
        kernel: CameraRenderer(city, config, kernel=kernel) for kernel in ("aot", "numba", "numpy")
    }
    rng = np.random.default_rng(args.seed)
    poses = random_free_poses(city, args.poses, rng)
    single_ms = {kernel: [] for kernel in renderers}
    for renderer in renderers.values():
        renderer.render(poses[0], rng)  # warm-up (aot: build or load; numba: compile or load)
    for pose in poses:
        for kernel, renderer in renderers.items():
            start = time.perf_counter()
            renderer.render(pose, rng)
            single_ms[kernel].append(1e3 * (time.perf_counter() - start))
    batch_ms = {kernel: [] for kernel in renderers}
    rngs = [np.random.default_rng(args.seed + i) for i in range(args.batch)]
    for _ in range(args.repeats):
        for kernel, renderer in renderers.items():
            start = time.perf_counter()
            for first in range(0, len(poses), args.batch):
                chunk = poses[first : first + args.batch]
                renderer.render_batch(chunk, rngs[: len(chunk)])
            batch_ms[kernel].append(1e3 * (time.perf_counter() - start) / len(poses))
    label_ms = []
    for pose in poses:
        start = time.perf_counter()
        renderers["aot"].label(pose)
        label_ms.append(1e3 * (time.perf_counter() - start))
    many = random_free_poses(city, 10000, rng)
    start = time.perf_counter()
    renderers["aot"].labels(many)
    labels_us = 1e6 * (time.perf_counter() - start) / len(many)
    print(
        f"map {city.name}: {city.n_landmarks} buildings, {len(city.facade_start)} facades, "
        f"{len(city.clutter)} clutter; image {config.width_px}x{config.height_px}; {len(poses)} "
        f"poses"
    )
    for kernel in renderers:
        print(
            f"render ({kernel}): one at a time mean {np.mean(single_ms[kernel]):.3f} ms, "
            f"p95 {np.percentile(single_ms[kernel], 95):.3f} ms per image; batches of "
            f"{args.batch}: "
            f"{np.median(batch_ms[kernel]):.3f} ms per image (median of {args.repeats})"
        )
    for slow, fast in (("numpy", "aot"), ("aot", "numba")):
        print(
            f"{slow} / {fast}: {np.mean(single_ms[slow]) / np.mean(single_ms[fast]):.2f}x one at "
            f"a time, {np.median(batch_ms[slow]) / np.median(batch_ms[fast]):.2f}x batched"
        )
    print(
        f"label:  mean {np.mean(label_ms):.3f} ms per pose (single); "
        f"labels: {labels_us:.2f} us per pose (vectorised, {len(many)} poses)"
    )


if __name__ == "__main__":
    main()
