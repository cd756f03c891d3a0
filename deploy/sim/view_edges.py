"""Where the CNN errs on the robots' own views: near a facade edge or not (no filter).

    python -m deploy.sim.view_edges --formation line --seeds 0-2 [--steps 400] [--edge-deg 10]

Runs the world and the classifier (`deploy.sim.fusion_replay.capture`) and, for every robot-step,
labels what rays at yaw offsets around the optical axis hit, from the true pose (the world's camera
labels; offline only, the robots never see them). Printed (one JSON object):
  - near_edge / away_from_edge: share of views, CNN accuracy and mean p(true class), where a view is
    "near an edge" when some ray within +-edge_deg of the axis hits another label than the axis;
  - empty views read as a landmark, how often that landmark is in view within +-edge_deg, and the
    mean p(none) of the empty views read right;
  - ray_weights: the mixture weights w_r (symmetric in +-offset) maximising the mean log of
    sum_r w_r p[label of ray r] over the views (EM), with that mean log-score against the axis-only
    score: how wide a cone the CNN's output describes. The vectors are taken as the filter takes
    them (view calibration of the card applied).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from deploy.config import RunConfig, parse_seeds
from deploy.sim.fusion_replay import capture

RAY_OFFSETS_DEG = (-25.0, -20.0, -15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0, 25.0)


def edge_table(probs: np.ndarray, ray_labels: np.ndarray, offsets_deg, edge_deg: float) -> dict:
    """The printed numbers (module docstring) from (V, C) vectors and (V, R) ray labels; the axis
    is the ray at offset 0, "none" the last class."""
    probs = np.asarray(probs, dtype=np.float64)
    ray_labels = np.asarray(ray_labels)
    offsets = np.asarray(offsets_deg, dtype=np.float64)
    if probs.ndim != 2 or ray_labels.shape != (len(probs), len(offsets)) or len(probs) == 0:
        raise ValueError(
            f"need (V, C) vectors and (V, {len(offsets)}) ray labels, got {probs.shape} and "
            f"{ray_labels.shape}"
        )
    if not np.any(offsets == 0.0) or not np.array_equal(np.sort(-offsets), offsets):
        raise ValueError("ray offsets must be sorted, symmetric about 0 and contain 0")
    none = probs.shape[1] - 1
    axis = ray_labels[:, offsets == 0.0][:, 0]
    read = probs.argmax(axis=1)
    rows = np.arange(len(probs))
    window = np.abs(offsets) <= edge_deg
    near = np.any(ray_labels[:, window] != axis[:, None], axis=1)

    def part(mask: np.ndarray) -> dict:
        if not mask.any():
            return {"share": 0.0}
        return {
            "share": round(float(mask.mean()), 3),
            "accuracy": round(float(np.mean(read[mask] == axis[mask])), 3),
            "mean_p_true": round(float(np.mean(probs[rows[mask], axis[mask]])), 3),
        }

    empty = axis == none
    empty_misread = empty & (read != none)
    in_view = np.array([read[v] in ray_labels[v, window] for v in np.flatnonzero(empty_misread)])
    score = probs[rows[:, None], ray_labels]  # (V, R): p of each ray's label
    weights = np.full(len(offsets), 1.0 / len(offsets))
    for _ in range(300):  # EM on the simplex, tied for +-offset
        responsibility = score * weights
        responsibility /= np.maximum(responsibility.sum(axis=1, keepdims=True), 1e-300)
        weights = responsibility.mean(axis=0)
        weights = (weights + weights[::-1]) / 2.0
    log_score = lambda s: float(np.mean(np.log(np.maximum(s, 1e-300))))  # noqa: E731
    return {
        "views": int(len(probs)),
        "edge_deg": edge_deg,
        "near_edge": part(near),
        "away_from_edge": part(~near),
        "empty_views": int(empty.sum()),
        "empty_read_as_landmark": round(float(empty_misread.sum() / max(empty.sum(), 1)), 3),
        "that_landmark_in_view": round(float(in_view.mean()), 3) if in_view.size else None,
        "mean_p_none_read_right": (
            round(float(probs[empty & ~empty_misread, none].mean()), 3)
            if np.any(empty & ~empty_misread)
            else None
        ),
        "ray_offsets_deg": [float(v) for v in offsets],
        "ray_weights": [round(float(v), 3) for v in weights],
        "mean_log_score_axis": round(log_score(score[:, offsets == 0.0][:, 0]), 3),
        "mean_log_score_rays": round(log_score(score @ weights), 3),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formation", default="line")
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--edge-deg", type=float, default=10.0)
    args = parser.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        base = RunConfig().with_formation(args.formation).replace(steps=args.steps)
    except ValueError as error:  # ConfigError is a ValueError
        parser.error(str(error))
    if max(seeds) >= 1000:
        parser.error("seeds >= 1000 are evaluation seeds: analyse tuning seeds (< 1000) only")
    if not 0.0 < args.edge_deg <= max(RAY_OFFSETS_DEG):
        parser.error(f"--edge-deg must be in (0, {max(RAY_OFFSETS_DEG):g}], got {args.edge_deg:g}")
    # lazy import: loads cv2 only when needed
    from deploy.run_setup import load_city, load_classifier

    city = load_city(base)
    log_weights = load_classifier(base, city).view_log_weights
    offsets = np.radians(np.asarray(RAY_OFFSETS_DEG, dtype=np.float64))
    captured = [capture(base.replace(seed=seed), offsets) for seed in seeds]
    probs = np.concatenate([c["probs"].reshape(-1, c["probs"].shape[-1]) for c in captured])
    if log_weights is not None:  # as the filter takes the vectors (view calibration of the card)
        probs = probs * np.exp(log_weights)
        probs /= probs.sum(axis=1, keepdims=True)
    rays = np.concatenate([c["ray_labels"].reshape(-1, len(offsets)) for c in captured])
    labels = np.where(rays < 0, city.n_landmarks, rays)  # none -> the last class
    table = edge_table(probs, labels, RAY_OFFSETS_DEG, args.edge_deg)
    print(json.dumps({"formation": args.formation, "seeds": args.seeds, **table}))


if __name__ == "__main__":
    main()
