"""How well the robots identify what is on their optical axis, on their own views (per view).

One run of the world and the classifier per (formation, seed), no filter
(`deploy.sim.fusion_replay.capture`: the robots' paths and vectors do not depend on the
estimates), then per robot-step the vector that enters the particle filter, for a robot alone
("single": its own calibrated vector) and with its neighbours ("fused": the run config's fusion,
`agent.fusion.fuse` as the robots call it, hop distances from the communication graph). Views:
"empty" (no landmark on the axis within the camera range: the "none" class), "landmark", and
"near an edge" (the axis label changes within +-EDGE_WINDOW_DEG of the axis), and "near misses"
(an empty axis with a landmark near_miss_deg beside it: the filter expects that landmark there with
near_miss_weight, agent/measurement_model.py).

Printed by `swarm classifier eval --seeds ...` (one table per formation and over all), or as JSON.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.classifier.calibration import expected_calibration_error
from agent.classifier.dataset import class_index
from agent.config import FusionConfig, MeasurementConfig
from agent.fusion import calibrated_fusion, fuse
from agent.gossip import GossipEntry
from agent.measurement_model import casts_near_miss_rays, expects_near_miss_landmark
from deploy.config import RunConfig
from deploy.sim.fusion_replay import capture
from deploy.sim.route_dataset import LABEL_RULES

EDGE_WINDOW_DEG = 10.0
_EDGE_PROBES_DEG = (-10.0, -7.5, -5.0, -2.5, 2.5, 5.0, 7.5, 10.0)
ROWS = (
    "empty_read_as_landmark",
    "empty_read_as_landmark_beyond_near_miss",
    "near_miss_read_as_landmark",
    "landmark_right",
    "landmark_read_as_none",
    "near_edge_right",
    "away_from_edge_right",
    "ece",
    "mean_log_p_true",
    "mean_log_p_expected",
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


def view_metrics(
    vectors: np.ndarray,
    labels: np.ndarray,
    edge: np.ndarray,
    near: np.ndarray,
    measurement: MeasurementConfig | None = None,
) -> dict:
    """The rows of ROWS for (N, C) vectors with the none class last, (N,) class labels (none =
    C - 1), (N,) near-an-edge flags and (N,) near-miss landmarks (-1: none, near_miss_landmark).
    "mean_log_p_expected": mean log p~ of what the filter expects at the true pose (the axis
    label, or the near-miss mixture; `measurement`'s floor and weight, the defaults if None),
    untempered."""
    measurement = MeasurementConfig() if measurement is None else measurement
    none = vectors.shape[1] - 1
    read = vectors.argmax(axis=1)
    empty = labels == none
    miss = near >= 0

    # the axis's class (near misses: none, whatever the label rule)
    axis_class = np.where(miss, none, labels)

    def share(mask: np.ndarray, hits: np.ndarray) -> float | None:
        return float(np.mean(hits[mask])) if mask.any() else None

    return {
        "empty_read_as_landmark": share(empty, read != none),
        "empty_read_as_landmark_beyond_near_miss": share(empty & ~miss, read != none),
        "near_miss_read_as_landmark": share(miss, read == near),
        "landmark_right": share(~empty, read == labels),
        "landmark_read_as_none": share(~empty, read == none),
        "near_edge_right": share(edge, read == labels),
        "away_from_edge_right": share(~edge, read == labels),
        "ece": expected_calibration_error(vectors, labels),
        "mean_log_p_true": float(
            np.mean(np.log(np.maximum(vectors[np.arange(len(labels)), labels], 1e-12)))
        ),
        "mean_log_p_expected": float(
            np.mean(
                near_miss_log_likelihood(
                    vectors,
                    axis_class,
                    near,
                    measurement.near_miss_weight,
                    measurement.likelihood_floor,
                )
            )
        ),
    }


def view_report(
    base: RunConfig,
    formations: list[str],
    seeds: list[int],
    calibration,
    label_rule: str = "axis",
    fusion_record: dict | None = None,
) -> dict:
    """{formation | "all": {"n_views", "empty_share", "near_edge_share", "single": ROWS,
    "fused": ROWS}} over runs of `base` with each formation and seed (the base config's fusion
    settings give "fused", its mode replaced by "wnbc" when it fuses no vectors, with the model
    card's fusion calibration `fusion_record` as the robots run it: agent.fusion.calibrated_fusion).

    `label_rule` "axis": a view's class is the landmark on the optical axis, else none (the camera's
    rule); "filter": the class the filter expects most there, the axis or, where the near-miss term
    expects the landmark beside an empty axis (agent.measurement_model.expects_near_miss_landmark),
    that landmark (as route datasets labelled "filter"). Near misses are those of the axis rule
    either way."""
    if label_rule not in LABEL_RULES:
        raise ValueError(f"label rule must be one of {LABEL_RULES}, got {label_rule!r}")
    near_is_label = label_rule == "filter" and expects_near_miss_landmark(
        base.agent.filter.measurement
    )
    fusion = base.agent.fusion
    if fusion.mode in ("single", "oracle") or (
        fusion.mode == "coop" and fusion.coop_vectors == "single"
    ):
        fusion = dataclasses.replace(fusion, mode="wnbc", coop_vectors="wnbc")
    fusion = calibrated_fusion(fusion, fusion_record)
    near_deg = base.agent.filter.measurement.near_miss_deg
    probes = len(_EDGE_PROBES_DEG)
    offsets = np.radians(np.asarray([*_EDGE_PROBES_DEG, -near_deg, near_deg]))
    keys = ("single", "fused", "labels", "edge", "near")
    collected: dict[str, dict[str, list]] = {}
    for name in formations:
        parts = collected.setdefault(name, {key: [] for key in keys})
        for seed in seeds:
            data = capture(base.with_formation(name).replace(seed=seed), offsets)
            vectors = entering_vectors(data, fusion, calibration)
            c = vectors["single"].shape[-1]
            labels = class_index(data["labels"], c).reshape(-1)
            rays = data["ray_labels"]
            edge = np.any(rays[..., :probes] != data["labels"][..., None], axis=-1).reshape(-1)
            # at 0 deg the side rays are the axis: no near misses
            near = near_miss_landmark(data["labels"], rays[..., probes], rays[..., probes + 1])
            if near_is_label:
                labels = near_miss_as_label(labels, near.reshape(-1))
            parts["single"].append(vectors["single"].reshape(-1, c))
            parts["fused"].append(vectors["fused"].reshape(-1, c))
            parts["labels"].append(labels)
            parts["edge"].append(edge)
            parts["near"].append(near.reshape(-1))
    report = {}
    merged: dict[str, list] = {key: [] for key in keys}
    for name, parts in collected.items():
        arrays = {key: np.concatenate(value) for key, value in parts.items()}
        for key in merged:
            merged[key].append(arrays[key])
        report[name] = _table(arrays, base.agent.filter.measurement)
    if len(collected) > 1:
        merged_arrays = {key: np.concatenate(value) for key, value in merged.items()}
        report["all"] = _table(merged_arrays, base.agent.filter.measurement)
    return report


def _table(arrays: dict, measurement: MeasurementConfig) -> dict:
    labels, edge, near = arrays["labels"], arrays["edge"], arrays["near"]
    none = arrays["single"].shape[1] - 1
    empty = labels == none
    axis_empty = empty | (near >= 0)
    return {
        "n_views": int(len(labels)),
        "empty_share": float(np.mean(empty)),
        "near_edge_share": float(np.mean(edge)),
        # of the views whose axis sees no landmark (either label rule)
        "near_miss_share_of_empty": float(np.mean(near[axis_empty] >= 0))
        if axis_empty.any()
        else 0.0,
        "single": view_metrics(arrays["single"], labels, edge, near, measurement),
        "fused": view_metrics(arrays["fused"], labels, edge, near, measurement),
    }


NEIGHBOUR_EXPONENTS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
FUSED_EXPONENTS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def fit_fusion(
    captures: list[dict],
    fusion: FusionConfig,
    calibration,
    measurement: MeasurementConfig | None = None,
) -> dict:
    """The fused vector's calibration: (neighbour_exponent, fused_exponent) of the grids above
    maximising the mean log p~ of the filter's expected measurement at the true pose (every view;
    the near-miss mixture of `measurement`, whose two side rays every capture must then hold,
    near_miss_capture_offsets, else ValueError; eq 20 untempered, the floor mixed in) of the
    vector that enters the filter, over captured runs (tuning seeds). `calibration`: the view
    calibration the robots apply (None: the CNN's vector as it is). Returns {"neighbour_exponent",
    "fused_exponent", "nll", "nll_single" (minus those means), "n_views", "table": [[e, f, nll],
    ...]}."""
    measurement = MeasurementConfig() if measurement is None else measurement
    if fusion.mode not in ("wnbc", "coop"):
        fusion = dataclasses.replace(fusion, mode="wnbc")
    fusion = dataclasses.replace(fusion, coop_vectors="wnbc")
    side_rays = near_miss_capture_offsets(measurement)
    labels, near = [], []
    for index, data in enumerate(captures):
        c = np.asarray(data["probs"]).shape[-1]
        labels.append(class_index(data["labels"], c).reshape(-1))
        rays = data.get("ray_labels")
        if side_rays is None:  # no near-miss term: the axis alone
            near.append(np.full(labels[-1].shape, -1))
        elif rays is not None and np.shape(rays)[-1] == len(side_rays):
            near.append(near_miss_landmark(data["labels"], rays[..., 0], rays[..., 1]).reshape(-1))
        else:
            raise ValueError(
                f"capture {index} has no labels of the near-miss term's two side rays (capture it "
                "with near_miss_capture_offsets(measurement)); a measurement without near misses "
                "(near_miss_deg = 0) scores the axis alone"
            )
    labels, near = np.concatenate(labels), np.concatenate(near)

    def nll(vectors: np.ndarray) -> float:
        return -float(
            np.mean(
                near_miss_log_likelihood(
                    vectors,
                    labels,
                    near,
                    measurement.near_miss_weight,
                    measurement.likelihood_floor,
                )
            )
        )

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


def near_miss_capture_offsets(measurement: MeasurementConfig) -> np.ndarray | None:
    """Ray offsets for `capture` that give fit_fusion the near misses of `measurement` (-deg,
    +deg), None for the axis alone."""
    if not casts_near_miss_rays(measurement):
        return None
    return np.radians([-measurement.near_miss_deg, measurement.near_miss_deg])


NEAR_MISS_DEGREES = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
NEAR_MISS_WEIGHTS = (0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)


def near_miss_offsets_rad(degrees=NEAR_MISS_DEGREES) -> np.ndarray:
    """(2 D,) ray offsets for `capture`: -deg and +deg for each of the D angles."""
    return np.radians(np.concatenate([-np.asarray(degrees), np.asarray(degrees)]))


def near_miss_landmark(labels: np.ndarray, minus: np.ndarray, plus: np.ndarray) -> np.ndarray:
    """(N,) landmark a ray beside an empty axis sees (+deg first, as the filter's
    FacadeMeasurementModel.view), -1 where the axis sees a landmark or neither ray does."""
    near = np.where(plus >= 0, plus, minus)
    return np.where(labels < 0, near, -1)


def near_miss_as_label(labels: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Class indices with each near miss (its axis is empty: near_miss_landmark) labelled as the
    landmark beside it: the "filter" label rule (view_report)."""
    return np.where(near >= 0, near, labels)


def near_miss_log_likelihood(
    vectors: np.ndarray, labels: np.ndarray, near: np.ndarray, weight: float, floor: float
) -> np.ndarray:
    """(N,) log p~ of the filter's expected measurement at the true pose (eq 20 untempered, the
    floor mixed in): the axis label's, or on near misses log((1 - w) p~_none + w p~_near).
    `labels`: class indices, none = C - 1; `near` from near_miss_landmark."""
    c = vectors.shape[1]
    mixed = (1.0 - floor) * vectors + floor / c
    rows = np.arange(len(labels))
    axis = mixed[rows, labels]
    beside = mixed[rows, np.maximum(near, 0)]
    return np.log(np.where(near >= 0, (1.0 - weight) * axis + weight * beside, axis))


def fit_near_miss(captures: list[dict], calibration, floor: float) -> dict:
    """The near-miss sensor model (agent.config.MeasurementConfig.near_miss_deg / _weight): the
    (angle, weight) of the grids above maximising the mean log p~ of the vector entering the filter
    over every view of captured runs (tuning seeds; `capture(..., near_miss_offsets_rad())`).
    Returns {"near_miss_deg", "near_miss_weight", "mean_log_p", "mean_log_p_axis", "n_views",
    "table": [[deg, weight, mean_log_p, near-miss share of the empty views, read as the landmark,
    read as none], ...]}."""
    d = len(NEAR_MISS_DEGREES)
    vectors, labels, minus, plus = [], [], [], []
    for data in captures:
        probs = np.asarray(data["probs"], dtype=np.float64)
        own = probs if calibration is None else calibration.posterior(probs)
        rays = np.asarray(data["ray_labels"])
        if rays.shape[-1] != 2 * d:
            raise ValueError(f"a near-miss fit needs captures with {2 * d} ray offsets")
        vectors.append(own.reshape(-1, own.shape[-1]))
        labels.append(np.asarray(data["labels"]).reshape(-1))
        minus.append(rays[..., :d].reshape(-1, d))
        plus.append(rays[..., d:].reshape(-1, d))
    vectors, axis_labels = np.concatenate(vectors), np.concatenate(labels)
    minus, plus = np.concatenate(minus), np.concatenate(plus)
    c = vectors.shape[1]
    labels = class_index(axis_labels, c)
    read = vectors.argmax(axis=1)
    no_near = np.full(len(labels), -1)
    axis_only = float(np.mean(near_miss_log_likelihood(vectors, labels, no_near, 0.0, floor)))
    table = []
    for j, deg in enumerate(NEAR_MISS_DEGREES):
        near = near_miss_landmark(axis_labels, minus[:, j], plus[:, j])
        miss = near >= 0
        share = float(np.mean(miss[axis_labels < 0])) if np.any(axis_labels < 0) else 0.0
        as_landmark = float(np.mean(read[miss] == near[miss])) if miss.any() else 0.0
        as_none = float(np.mean(read[miss] == c - 1)) if miss.any() else 0.0
        for weight in NEAR_MISS_WEIGHTS:
            score = float(np.mean(near_miss_log_likelihood(vectors, labels, near, weight, floor)))
            table.append([deg, weight, score, share, as_landmark, as_none])
    best = max(table, key=lambda row: row[2])
    return {
        "near_miss_deg": best[0],
        "near_miss_weight": best[1],
        "mean_log_p": best[2],
        "mean_log_p_axis": axis_only,
        "n_views": int(len(labels)),
        "table": table,
    }
