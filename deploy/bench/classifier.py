"""Classifier inference benchmark: time per image on one thread, and process RSS.

    python -m deploy.bench.classifier [--model PATH] [--n 2000] [--compare]
    python -m deploy.bench.classifier --reference agent/models/paper.pt [--rounds 7] [--json]

Times the run-time classifier (the ONNX export on cv2.dnn); with --compare also, in the same
process and on the same images, torch (the .pt, what agents ran before) and onnxruntime (if
installed) on one thread, after the RSS of the cv2.dnn classifier alone was read. With
--reference, the model and the reference model are timed in alternating rounds on the same images
(the machine's load affects both alike): median per image of each, their ratio, ONNX sizes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agent.classifier.inference import (
    LandmarkClassifier,
    default_model_path,
    normalise_images,
    onnx_path,
)
from world.default_map import default_city


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("VmRSS not found in /proc/self/status")


def main(argv: list[str] | None = None) -> None:

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=default_model_path())
    parser.add_argument("--n", type=int, default=2000, help="timed predictions")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compare", action="store_true", help="also time torch and onnxruntime")
    parser.add_argument("--reference", type=Path, help="time this model in alternating rounds")
    parser.add_argument("--rounds", type=int, default=7, help="alternating rounds (--reference)")
    parser.add_argument("--json", action="store_true", help="one JSON line (--reference)")
    args = parser.parse_args(argv)
    if args.reference is not None:
        _against_reference(args)
        return
    classifier = LandmarkClassifier.load(args.model, default_city(), threads=args.threads)
    images = np.random.default_rng(0).integers(
        0, 256, (64, *classifier.image_shape), dtype=np.uint8
    )
    for image in images:  # warm-up
        classifier.predict(image)
    times_ms = np.empty(args.n)
    for i in range(args.n):
        start = time.perf_counter()
        classifier.predict(images[i % len(images)])
        times_ms[i] = (time.perf_counter() - start) * 1e3
    print(
        f"model {args.model} ({args.model.stat().st_size / 1e3:.0f} kB), "
        f"{classifier.n_classes} classes, "
        f"{args.threads} thread(s), {args.n} images {classifier.image_shape}"
    )
    print(
        f"inference per image: mean {times_ms.mean():.3f} ms, "
        f"p95 {np.percentile(times_ms, 95):.3f} ms, "
        f"max {times_ms.max():.3f} ms"
    )
    print(f"RSS with model loaded: {rss_mb():.1f} MB")
    if args.compare:
        _compare(args, classifier, images, float(np.median(times_ms)))


def _median_ms(function, images: np.ndarray, n: int) -> float:
    for image in images[:16]:
        function(image)
    times = np.empty(n)
    for i in range(n):
        start = time.perf_counter()
        function(images[i % len(images)])
        times[i] = (time.perf_counter() - start) * 1e3
    return float(np.median(times))


def _compare(args, classifier, images: np.ndarray, cv2_ms: float) -> None:
    # lazy import: loads torch only when needed
    from agent.classifier.model import load_model

    torch_clf = LandmarkClassifier.from_torch(
        load_model(args.model)[0], classifier.card, threads=args.threads
    )
    torch_ms = _median_ms(torch_clf.predict, images, args.n)
    line = (
        f"median per image, same images: cv2.dnn {cv2_ms:.3f} ms, torch {torch_ms:.3f} ms "
        f"({torch_ms / cv2_ms:.1f}x)"
    )
    try:
        import onnxruntime
    except ImportError:
        print(line + ", onnxruntime not installed")
        return
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = args.threads
    session = onnxruntime.InferenceSession(
        str(onnx_path(args.model)), options, providers=["CPUExecutionProvider"]
    )
    ort_ms = _median_ms(
        lambda image: session.run(None, {"images": normalise_images(image[None])}), images, args.n
    )
    print(line + f", onnxruntime {ort_ms:.3f} ms")


def _against_reference(args) -> None:
    import json
    import os

    city = default_city()
    models = {"model": args.model, "reference": args.reference}
    loaded = {k: LandmarkClassifier.load(p, city, threads=args.threads) for k, p in models.items()}
    shape = loaded["model"].image_shape
    images = np.random.default_rng(0).integers(0, 256, (64, *shape), dtype=np.uint8)
    per_round = max(args.n // args.rounds, 16)
    medians: dict[str, list[float]] = {k: [] for k in models}
    for _ in range(args.rounds):
        for key, classifier in loaded.items():
            medians[key].append(_median_ms(classifier.predict, images, per_round))
    result = {
        key: {
            "path": str(path),
            "onnx_kb": round(os.path.getsize(onnx_path(path)) / 1024, 1),
            "median_ms_per_image": round(float(np.median(medians[key])), 4),
            "round_medians_ms": [round(v, 4) for v in medians[key]],
        }
        for key, path in models.items()
    }
    result["ratio"] = round(
        result["model"]["median_ms_per_image"] / result["reference"]["median_ms_per_image"], 3
    )
    result.update({"threads": args.threads, "rounds": args.rounds, "per_round": per_round})
    if args.json:
        print(json.dumps(result))
        return
    for key in models:
        r = result[key]
        print(f"{key} {r['path']}: {r['median_ms_per_image']:.3f} ms/image, ONNX {r['onnx_kb']} kB")
    print(f"ratio model / reference {result['ratio']:.2f} ({args.rounds} alternating rounds)")


if __name__ == "__main__":
    main()
