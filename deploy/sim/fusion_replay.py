"""Identification without the filter: capture classifier outputs once, replay fusion settings
offline.

    python -m deploy.sim.fusion_replay --formation spread --seeds 0-3 --steps 400 [--out
    runs/replay]

The fused vector of fusion modes single / nbc / wnbc / coop depends only on the robots' own vectors,
their measured yaws and the hop distances of the communication graph -- not on the particle
filter, and the robots' paths do not depend on the estimates either. So one run of the world and
the classifier (no filter: ~20x cheaper than a full run) gives the identification accuracy of
every fusion setting: eqs (12)-(16) are replayed on the captured vectors (agent.fusion.fuse, the
same function the robots call). Printed: one JSON line per (setting, formation) with the fused
accuracy over robot-steps whose true label is a landmark, over all seeds, and the mean log
probability of the true class.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from agent.config import FusionConfig
from agent.fusion import fuse
from agent.gossip import GossipEntry
from deploy.config import RunConfig, parse_seeds
from world.comm_graph import hop_distances


def capture(config: RunConfig, ray_offsets_rad=None) -> dict:
    """(K, n, C) own vectors, (K, n) measured yaw and true labels, (K, n, n) hops, of one run; with
    `ray_offsets_rad` (R,) also "ray_labels" (K, n, R): the true label of rays at those yaw offsets
    from each true pose (the world's camera labels, -1 = none; deploy.sim.view_edges)."""
    # lazy import: loads cv2 only when needed
    from deploy.run_setup import load_city, load_classifier
    from world.env import SwarmWorld

    city = load_city(config)
    classifier = load_classifier(config, city)
    world = SwarmWorld(city, config.world)
    observations = world.reset(config.seed)
    probs, yaws, labels, hops, ray_labels = [], [], [], [], []
    for k in range(config.steps):
        if k > 0:
            observations = world.step()
        truth = world.ground_truth()
        ids = sorted(observations)
        probs.append([classifier.predict(observations[i].image) for i in ids])
        yaws.append([observations[i].yaw_rad for i in ids])
        labels.append(np.asarray(truth.labels))
        hops.append(hop_distances(np.asarray(truth.adjacency, dtype=bool)))
        if ray_offsets_rad is not None:
            offsets = np.asarray(ray_offsets_rad, dtype=np.float64)
            turned = np.repeat(truth.poses[ids][:, None, :], len(offsets), axis=1)
            turned[:, :, 2] += offsets
            ray_labels.append(world.renderer.labels(turned.reshape(-1, 3)).reshape(len(ids), -1))
    data = {
        "probs": np.asarray(probs),
        "yaws": np.asarray(yaws),
        "labels": np.asarray(labels),
        "hops": np.asarray(hops),
        "n_landmarks": city.n_landmarks,
        "comm_range_m": config.world.comm_range_m,
        "mean_building_size_m": city.mean_building_size_m,
    }
    if ray_offsets_rad is not None:
        data["ray_labels"] = np.asarray(ray_labels)
    return data


def replay(data: dict, fusion: FusionConfig) -> tuple[int, int, float]:
    """(correct, landmark robot-steps, summed log p(true class)) of `fusion` on captured data."""
    probs, yaws, labels, hops = data["probs"], data["yaws"], data["labels"], data["hops"]
    k_steps, n, _ = probs.shape
    correct = total = 0
    log_true = 0.0
    for k in range(k_steps):
        for i in range(n):
            if labels[k, i] < 0:
                continue
            own = GossipEntry(i, 0, float(yaws[k, i]), probs[k, i])
            others = [
                GossipEntry(j, int(hops[k, i, j]), float(yaws[k, j]), probs[k, j])
                for j in range(n)
                if j != i and 0 < hops[k, i, j] < n + 1
            ]
            fused = fuse(own, others, fusion, data["comm_range_m"], data["mean_building_size_m"])
            total += 1
            correct += int(np.argmax(fused) == labels[k, i])
            log_true += float(np.log(max(fused[labels[k, i]], 1e-12)))
    return correct, total, log_true


SETTINGS = {
    "single": {"mode": "single"},
    "nbc": {"mode": "nbc"},
    "wnbc": {"mode": "wnbc"},
    "wnbc_prior_power": {
        "mode": "wnbc",
        "relevance_rule": "prior",
        "hop_relevance": "power",
        "neighbour_exponent": 1.0,
    },
    "wnbc_exp0.3": {"mode": "wnbc", "neighbour_exponent": 0.3},
    "wnbc_exp0.5": {"mode": "wnbc", "neighbour_exponent": 0.5},
    "wnbc_exp1": {"mode": "wnbc", "neighbour_exponent": 1.0},
    "wnbc_yaw4": {"mode": "wnbc", "yaw_concentration": 4.0},
    "wnbc_yaw8": {"mode": "wnbc", "yaw_concentration": 8.0},
    "wnbc_yaw8_exp0.3": {"mode": "wnbc", "yaw_concentration": 8.0, "neighbour_exponent": 0.3},
    "wnbc_yaw4_exp0.3": {"mode": "wnbc", "yaw_concentration": 4.0, "neighbour_exponent": 0.3},
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formation", default="line")
    parser.add_argument("--seeds", default="0-3")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--out", type=Path, default=Path("runs/replay"))
    parser.add_argument("--settings", default=",".join(SETTINGS))
    args = parser.parse_args(argv)
    base = RunConfig().with_formation(args.formation).replace(steps=args.steps)
    captured = []
    for seed in parse_seeds(args.seeds):
        path = args.out / f"{args.formation}_seed{seed}_{args.steps}.npz"
        if path.is_file():
            loaded = np.load(path)
            data = {key: loaded[key] for key in loaded.files}
            data = {
                **data,
                **{k: float(data[k]) for k in ("comm_range_m", "mean_building_size_m")},
                "n_landmarks": int(data["n_landmarks"]),
            }
        else:
            data = capture(base.replace(seed=seed))
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **data)
        captured.append(data)
    for name in args.settings.split(","):
        fusion = dataclasses.replace(FusionConfig(), **SETTINGS[name])
        correct = total = 0
        log_true = 0.0
        for data in captured:
            c, t, lt = replay(data, fusion)
            correct, total, log_true = correct + c, total + t, log_true + lt
        print(
            json.dumps(
                {
                    "setting": name,
                    "formation": args.formation,
                    "seeds": args.seeds,
                    "fused_accuracy": round(correct / total, 4),
                    "mean_log_p_true": round(log_true / total, 4),
                    "landmark_robot_steps": total,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
