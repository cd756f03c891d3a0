"""Classifier inference benchmark: time per image on one torch thread, and process RSS.

    python -m deploy.bench.classifier [--model PATH] [--n 2000]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("VmRSS not found in /proc/self/status")


def main(argv: list[str] | None = None) -> None:
    from agent.classifier.inference import LandmarkClassifier, default_model_path
    from world.default_map import default_city

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=default_model_path())
    parser.add_argument("--n", type=int, default=2000, help="timed predictions")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    classifier = LandmarkClassifier.load(args.model, default_city(), threads=args.threads)
    images = np.random.default_rng(0).integers(0, 256, (64, *classifier.image_shape), dtype=np.uint8)
    for image in images:                                   # warm-up
        classifier.predict(image)
    times_ms = np.empty(args.n)
    for i in range(args.n):
        start = time.perf_counter()
        classifier.predict(images[i % len(images)])
        times_ms[i] = (time.perf_counter() - start) * 1e3
    print(f"model {args.model} ({args.model.stat().st_size / 1e3:.0f} kB), {classifier.n_classes} classes, "
          f"{args.threads} thread(s), {args.n} images {classifier.image_shape}")
    print(f"inference per image: mean {times_ms.mean():.3f} ms, p95 {np.percentile(times_ms, 95):.3f} ms, "
          f"max {times_ms.max():.3f} ms")
    print(f"RSS with model loaded: {rss_mb():.1f} MB")


if __name__ == "__main__":
    main()
