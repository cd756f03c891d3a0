"""Localization and identification metrics of a run, computed from a RunLog only.

Definitions (K steps, robot i, error e_i(k) = ||estimated xy - true xy|| [m]):
- ``mean_error_m`` / ``median_error_m``: over all robots and the second half of the run
  (steps k >= K // 2), robot-steps without an estimate left out.
- robot ``final_error_m``: error at the robot's last step with an estimate.
- robot ``converged``: an estimate with error < CONVERGED_ERROR_M at every step of the last
  CONVERGED_WINDOW_FRACTION of the run (at least one step).
- robot ``convergence_step``: first step s such that every estimate from s on has error
  < CONVERGED_ERROR_M (None if the last estimate is not below it). The swarm's is the latest
  robot's (None unless every robot has one); ``convergence_time_s`` is the time of that step.
- ``identification``: the argmax of the own (``single``) / fused vector against the true label,
  over robot-steps whose true label is a landmark (``*_accuracy``) and over all robot-steps
  with an estimate, "none" included (``*_accuracy_with_none``).
- ``lost_robots``: robots whose final error is above LOST_ERROR_M.
- ``consistency``: over robot-steps from each robot's first estimate within CONVERGED_ERROR_M
  on, the fraction at which the true position lies inside the estimate's own 99 % ellipse
  (squared Mahalanobis distance of the xy error under the estimate's xy covariance <=
  CHI2_2DOF_99); robots that never come within CONVERGED_ERROR_M count as lost instead (None
  if no robot does). ``consistency_robot_steps``: how many robot-steps it is over.
- ``status_fractions``: fraction of robot-steps with an estimate in each status (global,
  tracking, lost; EstimateMsg.status).
- ``partial``: fewer steps recorded than the run had planned (``planned_steps``, the metadata's
  ``steps``): the run stopped early; ``stopped`` says why when the run itself wrote the metrics
  (the metadata's ``stopped``: a file it could not write, an interrupt), None otherwise.
Floats are written with their exact repr, so equal runs give byte-identical metrics.json.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from deploy.runs.run_log import STATUSES, RunLog
from deploy.runs.write_error import writing
from deploy.step import MISSING_LABEL

CONVERGED_ERROR_M = 2.0
CONVERGED_WINDOW_FRACTION = 0.1
LOST_ERROR_M = 5.0
CHI2_2DOF_99 = 9.210340371976184  # 99 % quantile of chi^2 with 2 degrees of freedom (-2 ln 0.01)


def inside_own_ellipse(log: RunLog) -> np.ndarray:
    """(K, n) bool: true xy inside the estimate's 99 % xy ellipse (False where missing)."""
    delta = log.est_poses[..., :2] - log.true_poses[..., :2]
    cov = log.est_covariances[..., :2, :2]
    a, b, d = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    det = a * d - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        mahalanobis_sq = (
            d * delta[..., 0] ** 2 - 2 * b * delta[..., 0] * delta[..., 1] + a * delta[..., 1] ** 2
        ) / det
    ok = np.isfinite(mahalanobis_sq) & (det > 0)
    return ok & (np.where(ok, mahalanobis_sq, np.inf) <= CHI2_2DOF_99)


def consistency(log: RunLog, errors_m: np.ndarray) -> tuple[float | None, int]:
    """(fraction of robot-steps after each robot's first error < CONVERGED_ERROR_M inside its 99 %
    ellipse, count)."""
    inside = inside_own_ellipse(log)
    hits = total = 0
    for i in range(errors_m.shape[1]):
        close = np.flatnonzero(errors_m[:, i] < CONVERGED_ERROR_M)
        if not close.size:
            continue
        valid = ~np.isnan(errors_m[close[0] :, i])
        hits += int(inside[close[0] :, i][valid].sum())
        total += int(valid.sum())
    return (hits / total if total else None), total


def position_errors_m(log: RunLog) -> np.ndarray:
    """(K, n) ||estimated xy - true xy|| [m]; NaN where a robot had no estimate."""
    delta = log.est_poses[..., :2] - log.true_poses[..., :2]
    return np.hypot(delta[..., 0], delta[..., 1])


def heading_errors_rad(log: RunLog) -> np.ndarray:
    """(K, n) |wrapped estimated yaw - true yaw| in [0, pi]; NaN where missing."""
    delta = log.est_poses[..., 2] - log.true_poses[..., 2]
    return np.abs(np.arctan2(np.sin(delta), np.cos(delta)))


def convergence_steps(
    errors_m: np.ndarray, threshold_m: float = CONVERGED_ERROR_M
) -> list[int | None]:
    """Per robot: first step index from which every estimate is below threshold_m (None if
    never)."""
    result: list[int | None] = []
    for column in errors_m.T:
        valid = ~np.isnan(column)
        if not valid.any():
            result.append(None)
            continue
        bad = np.flatnonzero(valid & ~(column < threshold_m))
        last_valid = int(np.flatnonzero(valid)[-1])
        if bad.size and bad[-1] == last_valid:
            result.append(None)
        else:
            start = int(bad[-1]) + 1 if bad.size else 0
            result.append(int(np.flatnonzero(valid[start:])[0]) + start)
    return result


def compute_metrics(log: RunLog) -> dict:
    """The metrics.json content of a run (see the module docstring for definitions)."""
    if log.n_steps < 1:
        raise ValueError("cannot compute metrics of a run with no recorded step")
    errors = position_errors_m(log)
    headings = heading_errors_rad(log)
    k_steps = log.n_steps
    half = errors[k_steps // 2 :]
    window = max(1, int(math.ceil(CONVERGED_WINDOW_FRACTION * k_steps)))
    conv = convergence_steps(errors)
    planned = log.metadata.get("steps")
    planned = None if planned is None else int(planned)

    robots = []
    finals = []
    starts = log.metadata.get("start") or []
    for i in range(errors.shape[1]):
        column = errors[:, i]
        valid = np.flatnonzero(~np.isnan(column))
        final = float(column[valid[-1]]) if valid.size else None
        tail = column[-window:]
        converged = bool(np.all(tail < CONVERGED_ERROR_M))  # NaN (missing) compares False
        if final is not None:
            finals.append(final)
        robots.append(
            {
                "id": i,
                "final_error_m": final,
                "mean_error_m": _nanmean(half[:, i]),
                "final_heading_error_rad": float(headings[valid[-1], i]) if valid.size else None,
                "converged": converged,
                "convergence_step": conv[i],
                "start": starts[i] if i < len(starts) else None,
                "final_status": (
                    STATUSES[int(log.status[valid[-1], i])]
                    if log.status is not None and valid.size and log.status[valid[-1], i] >= 0
                    else None
                ),
            }
        )

    swarm_conv = max(conv) if conv and all(c is not None for c in conv) else None
    consistent, consistency_steps = consistency(log, errors)
    status = log.status if log.status is not None else np.full(errors.shape, -1)
    with_status = int((status >= 0).sum())
    return {
        "fusion": log.fusion,
        "seed": log.seed,
        "steps": k_steps,
        "n_robots": log.n_robots,
        "map_id": log.metadata.get("map_id"),
        "time_step_s": log.metadata.get("time_step_s"),
        "converged_error_threshold_m": CONVERGED_ERROR_M,
        "robots": robots,
        "mean_error_m": _nanmean(half),
        "median_error_m": _nanmedian(half),
        "mean_heading_error_rad": _nanmean(headings[k_steps // 2 :]),
        "max_final_error_m": max(finals) if finals else None,
        "converged_count": sum(r["converged"] for r in robots),
        "lost_error_threshold_m": LOST_ERROR_M,
        "lost_robots": sum(1 for f in finals if f > LOST_ERROR_M),
        "consistency": consistent,
        "consistency_robot_steps": consistency_steps,
        "status_fractions": {
            name: (float((status == code).sum() / with_status) if with_status else None)
            for code, name in enumerate(STATUSES)
        },
        "convergence_times_s": [None if c is None else float(log.time_s[c]) for c in conv],
        "convergence_step": swarm_conv,
        "convergence_time_s": float(log.time_s[swarm_conv]) if swarm_conv is not None else None,
        "identification": identification_accuracy(log),
        "link_events": len(log.link_events),
        "recorded_steps": [int(log.step[0]), int(log.step[-1])],
        "planned_steps": planned,
        "partial": planned is not None and k_steps < planned,
        "stopped": log.metadata.get("stopped"),
    }


def identification_accuracy(log: RunLog) -> dict:
    """Argmax accuracy of own and fused vectors vs the true label (landmarks only, and with
    none)."""
    has_estimate = log.own_labels != MISSING_LABEL
    landmark = has_estimate & (log.true_labels >= 0)
    return {
        "single_accuracy": _fraction(log.own_labels == log.true_labels, landmark),
        "fused_accuracy": _fraction(log.fused_labels == log.true_labels, landmark),
        "single_accuracy_with_none": _fraction(log.own_labels == log.true_labels, has_estimate),
        "fused_accuracy_with_none": _fraction(log.fused_labels == log.true_labels, has_estimate),
        "landmark_robot_steps": int(landmark.sum()),
        "robot_steps": int(has_estimate.sum()),
    }


def metrics_json(metrics: dict) -> str:
    """Deterministic text: sorted keys, exact float repr, no NaN."""
    return json.dumps(metrics, sort_keys=True, indent=2, allow_nan=False) + "\n"


def write_metrics(log: RunLog, path: str | Path) -> dict:
    """compute_metrics to ``path``; WriteError (deploy.runs.write_error) if it cannot be written."""
    metrics = compute_metrics(log)
    with writing(path):
        Path(path).write_text(metrics_json(metrics), encoding="utf-8")
    return metrics


def _nanmean(values: np.ndarray) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    return float(v.mean()) if v.size else None


def _nanmedian(values: np.ndarray) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    return float(np.median(v)) if v.size else None


def _fraction(hits: np.ndarray, mask: np.ndarray) -> float | None:
    count = int(mask.sum())
    return float(np.sum(hits & mask) / count) if count else None


def fmt(value: float | None, digits: int = 2) -> str:
    """A metric for a table: ``digits`` decimals, or ``n/a`` for None (no estimate, no landmark
    seen)."""
    return "n/a" if value is None else f"{value:.{digits}f}"
