"""How well the robots identify what is on their optical axis, on their own views (per view).

One run of the world and the classifier per (formation, seed), no filter
(`deploy.sim.fusion_replay.capture`: the robots' paths and vectors do not depend on the
estimates), then per robot-step the vector that enters the particle filter, for a robot alone
("single": its own calibrated vector) and with its neighbours ("fused": the run config's fusion,
`agent.fusion.fuse` as the robots call it, hop distances from the communication graph). Views:
"empty" (no landmark on the axis within the camera range: the "none" class), "landmark", and
"near an edge" (the axis label changes within +-EDGE_WINDOW_DEG of the axis).

Printed by `swarm classifier eval --seeds ...` (one table per formation and over all), or as JSON.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.classifier.calibration import expected_calibration_error
from agent.config import FusionConfig
from agent.fusion import fuse
from agent.gossip import GossipEntry
from deploy.config import RunConfig
from deploy.sim.fusion_replay import capture

EDGE_WINDOW_DEG = 10.0
_EDGE_PROBES_DEG = (-10.0, -7.5, -5.0, -2.5, 2.5, 5.0, 7.5, 10.0)
ROWS = (
    "empty_read_as_landmark",
    "landmark_right",
    "landmark_read_as_none",
    "near_edge_right",
    "away_from_edge_right",
    "ece",
    "mean_log_p_true",
)


def entering_vectors(data: dict, fusion: FusionConfig, calibration) -> dict:
    """(K, n, C) vectors that enter the filter of a robot alone and with its neighbours, from a
    capture: own = the view calibration's posterior of the CNN's vector (the CNN's vector without
    one); fused = `fuse` with `fusion` over the robots within the graph's hop range; heard (K, n):
    some other robot's vector was fused."""
    probs = np.asarray(data["probs"], dtype=np.float64)
    own = probs if calibration is None else calibration.posterior(probs)
    log_prior = None if calibration is None else calibration.log_prior
    k_steps, n, _ = own.shape
    fused = np.empty_like(own)
    heard = np.zeros((k_steps, n), dtype=bool)
    for k in range(k_steps):
        hops = data["hops"][k]
        for i in range(n):
            mine = GossipEntry(i, 0, float(data["yaws"][k, i]), own[k, i])
            others = [
                GossipEntry(j, int(hops[i, j]), float(data["yaws"][k, j]), own[k, j])
                for j in range(n)
                if j != i and 0 < hops[i, j] <= n
            ]
            heard[k, i] = bool(others)
            fused[k, i] = fuse(
                mine,
                others,
                fusion,
                data["comm_range_m"],
                data["mean_building_size_m"],
                class_log_prior=log_prior,
            )
    return {"single": own, "fused": fused, "heard": heard}


def view_metrics(vectors: np.ndarray, labels: np.ndarray, edge: np.ndarray) -> dict:
    """The rows of ROWS for (N, C) vectors with the none class last, (N,) class labels (none =
    C - 1) and (N,) near-an-edge flags."""
    none = vectors.shape[1] - 1
    read = vectors.argmax(axis=1)
    empty = labels == none

    def share(mask: np.ndarray, hits: np.ndarray) -> float | None:
        return float(np.mean(hits[mask])) if mask.any() else None

    return {
        "empty_read_as_landmark": share(empty, read != none),
        "landmark_right": share(~empty, read == labels),
        "landmark_read_as_none": share(~empty, read == none),
        "near_edge_right": share(edge, read == labels),
        "away_from_edge_right": share(~edge, read == labels),
        "ece": expected_calibration_error(vectors, labels),
        "mean_log_p_true": float(
            np.mean(np.log(np.maximum(vectors[np.arange(len(labels)), labels], 1e-12)))
        ),
    }


def view_report(base: RunConfig, formations: list[str], seeds: list[int], calibration) -> dict:
    """{formation | "all": {"n_views", "empty_share", "near_edge_share", "single": ROWS,
    "fused": ROWS}} over runs of `base` with each formation and seed (the base config's fusion
    settings give "fused"; its mode is replaced by "wnbc" when it fuses no vectors)."""
    fusion = base.agent.fusion
    if fusion.mode in ("single", "oracle") or (
        fusion.mode == "coop" and fusion.coop_vectors == "single"
    ):
        fusion = dataclasses.replace(fusion, mode="wnbc")
    offsets = np.radians(np.asarray(_EDGE_PROBES_DEG))
    collected: dict[str, dict[str, list]] = {}
    for name in formations:
        parts = collected.setdefault(name, {"single": [], "fused": [], "labels": [], "edge": []})
        for seed in seeds:
            data = capture(base.with_formation(name).replace(seed=seed), offsets)
            vectors = entering_vectors(data, fusion, calibration)
            c = vectors["single"].shape[-1]
            labels = np.where(data["labels"] < 0, c - 1, data["labels"]).reshape(-1)
            edge = np.any(data["ray_labels"] != data["labels"][..., None], axis=-1).reshape(-1)
            parts["single"].append(vectors["single"].reshape(-1, c))
            parts["fused"].append(vectors["fused"].reshape(-1, c))
            parts["labels"].append(labels)
            parts["edge"].append(edge)
    report = {}
    merged: dict[str, list] = {"single": [], "fused": [], "labels": [], "edge": []}
    for name, parts in collected.items():
        arrays = {key: np.concatenate(value) for key, value in parts.items()}
        for key in merged:
            merged[key].append(arrays[key])
        report[name] = _table(arrays)
    if len(collected) > 1:
        report["all"] = _table({key: np.concatenate(value) for key, value in merged.items()})
    return report


def _table(arrays: dict) -> dict:
    labels, edge = arrays["labels"], arrays["edge"]
    none = arrays["single"].shape[1] - 1
    return {
        "n_views": int(len(labels)),
        "empty_share": float(np.mean(labels == none)),
        "near_edge_share": float(np.mean(edge)),
        "single": view_metrics(arrays["single"], labels, edge),
        "fused": view_metrics(arrays["fused"], labels, edge),
    }


NEIGHBOUR_EXPONENTS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
FUSED_EXPONENTS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def fit_fusion(captures: list[dict], fusion: FusionConfig, calibration) -> dict:
    """The fused vector's calibration: (neighbour_exponent, fused_exponent) of the grids above
    minimising the mean NLL of the true class (every view, "none" included) of the vector that
    enters the filter, over captured runs (tuning seeds); returns {"neighbour_exponent",
    "fused_exponent", "nll", "nll_single", "table": [[e, f, nll], ...]}."""
    if fusion.mode not in ("wnbc", "coop"):
        fusion = dataclasses.replace(fusion, mode="wnbc")
    fusion = dataclasses.replace(fusion, coop_vectors="wnbc")
    labels = []
    for data in captures:
        c = np.asarray(data["probs"]).shape[-1]
        labels.append(np.where(data["labels"] < 0, c - 1, data["labels"]).reshape(-1))
    labels = np.concatenate(labels)
    rows = np.arange(len(labels))

    def nll(vectors: np.ndarray) -> float:
        return float(-np.mean(np.log(np.maximum(vectors[rows, labels], 1e-12))))

    table = []
    single = np.concatenate(
        [entering_vectors(data, fusion, calibration)["single"].reshape(-1, c) for data in captures]
    )
    log_prior = 0.0 if calibration is None else calibration.log_prior
    for exponent in NEIGHBOUR_EXPONENTS:
        setting = dataclasses.replace(fusion, neighbour_exponent=exponent, fused_exponent=1.0)
        fused, heard = [], []
        for data in captures:
            vectors = entering_vectors(data, setting, calibration)
            fused.append(vectors["fused"].reshape(-1, c))
            heard.append(vectors["heard"].reshape(-1))
        fused, heard = np.concatenate(fused), np.concatenate(heard)
        log_fused = np.log(np.maximum(fused, 1e-300))
        for scale in FUSED_EXPONENTS:
            z = log_prior + scale * (log_fused - log_prior)
            z = np.exp(z - z.max(axis=1, keepdims=True))
            calibrated = np.where(heard[:, None], z / z.sum(axis=1, keepdims=True), fused)
            table.append([exponent, scale, nll(calibrated)])
    best = min(table, key=lambda row: row[2])
    return {
        "neighbour_exponent": best[0],
        "fused_exponent": best[1],
        "nll": best[2],
        "nll_single": nll(single),
        "n_views": int(len(labels)),
        "table": table,
    }
