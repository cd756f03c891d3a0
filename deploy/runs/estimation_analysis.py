"""Root-cause numbers and figures for docs/estimation.md, from recorded runs (run.mcap) only.

    python -m deploy.runs.estimation_analysis RUN_DIR [RUN_DIR ...] --out docs/figures/NAME

For every run: per-robot signed bias (estimate - truth, along x and y) over time, the error with
the robot's own 1-sigma / 99 % radius, and its status; printed numbers (JSON lines):
  - lock_ons: robots whose error exceeds LOCK_ON_ERROR_M for >= 20 consecutive steps, with the
    (true label -> fused label) confusions of the 30 steps before the lock-on started;
  - tight_offsets: robot-steps with error in [3, 10) m while the estimate's largest std < 1.5 m
    (a confident cloud in the wrong place) and the longest such stretch [s];
  - other_building: fraction of robot-steps at which a robot and at least one radio neighbour
    see a landmark and the neighbour's true label differs (the neighbour's vector describes
    another building); also the fraction at which the neighbour's *fused* label is wrong;
  - shared_offset: the second half's root-mean-square error split exactly into the swarm's shared
    offset (the mean of the robots' error vectors at a step) and each robot's own part around it
    (total^2 = shared^2 + own^2). A range constraint between robots is unchanged when every robot
    moves by the same vector, so cooperation without relative measurements can shrink only the
    own part; the shared one is left to what the robots see.
  - track_bias_m: the second half's mean error in each robot's track frame: "along" its direction
    of travel (> 0: the estimate is ahead of the robot) and "cross" it (> 0: to the left, ENU
    counter-clockwise), over robot-steps at which the robot moves. A bias shared by every run of a
    route is a systematic error (the same views misread alike); noise averages out.
  - error_by_window_m: the mean error over the robots in consecutive windows of WINDOW_STEPS steps
    (how fast the swarm converges, and whether the second half is still converging).
After the runs, one JSON line per (formation, fusion) averages shared_offset, track_bias_m and
error_by_window_m over its runs.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from deploy.runs.metrics import position_errors_m
from deploy.runs.recorder import read_recording
from deploy.viewer.colours import robot_colour_rgb

LOCK_ON_ERROR_M = 10.0
TIGHT_STD_M = 1.5
WINDOW_STEPS = 50  # error_by_window_m


def shared_offset_split(delta_m: np.ndarray) -> dict[str, float]:
    """Root-mean-square error of (K, n, 2) error vectors (estimate - truth; NaN rows = no estimate,
    skipped), split into the swarm's shared offset and the robots' own parts:
    mean |e_i|^2 = mean |e_bar|^2 + mean |e_i - e_bar|^2, e_bar = mean over robots at a step."""
    delta = np.asarray(delta_m, dtype=np.float64)
    if delta.ndim != 3 or delta.shape[2] != 2:
        raise ValueError(f"error vectors must be (K, n, 2), got {delta.shape}")
    complete = np.all(np.isfinite(delta), axis=(1, 2))  # steps at which every robot has an estimate
    if not complete.any():
        raise ValueError("no step at which every robot has an estimate")
    delta = delta[complete]
    shared = delta.mean(axis=1, keepdims=True)
    squared = lambda v: float(np.mean(np.sum(v**2, axis=-1)))  # noqa: E731
    return {
        "total_rms_m": round(math.sqrt(squared(delta)), 4),
        "shared_rms_m": round(math.sqrt(squared(shared)), 4),
        "own_rms_m": round(math.sqrt(squared(delta - shared)), 4),
    }


def track_bias(
    true_xy: np.ndarray, est_xy: np.ndarray, from_step: int = 0, min_step_m: float = 1e-3
) -> dict:
    """Mean error (estimate - truth) of (K, n, 2) positions in each robot's track frame, over steps
    >= `from_step`: "along_m" the direction of travel (central differences of the true
    positions), "cross_m" 90 deg to its left (ENU, counter-clockwise). Robot-steps that move less
    than `min_step_m` per step or have no estimate are skipped; None when none is left."""
    true_xy = np.asarray(true_xy, dtype=np.float64)
    est_xy = np.asarray(est_xy, dtype=np.float64)
    if true_xy.ndim != 3 or true_xy.shape[2] != 2 or est_xy.shape != true_xy.shape:
        raise ValueError(
            f"positions must be two (K, n, 2) arrays of one shape, got {true_xy.shape} and "
            f"{est_xy.shape}"
        )
    if true_xy.shape[0] < 2:
        return {"along_m": None, "cross_m": None}
    velocity = np.gradient(true_xy, axis=0)  # per step
    speed = np.linalg.norm(velocity, axis=-1)
    delta = est_xy - true_xy
    used = (speed > min_step_m) & np.all(np.isfinite(delta), axis=-1)
    used[:from_step] = False
    if not used.any():
        return {"along_m": None, "cross_m": None}
    u = velocity[used] / speed[used, None]
    d = delta[used]
    along = np.sum(d * u, axis=-1)
    cross = u[:, 0] * d[:, 1] - u[:, 1] * d[:, 0]
    return {"along_m": round(float(along.mean()), 3), "cross_m": round(float(cross.mean()), 3)}


def analyse(log) -> dict:
    errors = position_errors_m(log)
    k_steps, n = errors.shape
    cov = log.est_covariances[..., :2, :2]
    largest_std = np.sqrt(np.clip(np.linalg.eigvalsh(np.nan_to_num(cov))[..., -1], 0.0, None))
    names = {b["id"]: b["name"] for b in log.metadata["map"]["buildings"]}
    name = lambda label: names.get(int(label), "none")  # noqa: E731
    lock_ons = []
    for i in range(n):
        far = errors[:, i] > LOCK_ON_ERROR_M
        k = 0
        while k < k_steps:
            if far[k]:
                end = k
                while end < k_steps and far[end]:
                    end += 1
                if end - k >= 20:
                    # 30 steps before and after it began
                    window = slice(max(0, k - 30), min(k + 30, end))
                    wrong = [
                        (name(t), name(f))
                        for t, f in zip(log.true_labels[window, i], log.fused_labels[window, i])
                        if t != f and t >= 0
                    ]
                    locked = np.nanmean(log.est_poses[k:end, i, :2], axis=0)
                    centres = {
                        b["name"]: np.mean(b["footprint"], axis=0)
                        for b in log.metadata["map"]["buildings"]
                    }
                    nearest = min(centres, key=lambda b: float(np.hypot(*(centres[b] - locked))))
                    lock_ons.append(
                        {
                            "robot": i,
                            "from_step": int(log.step[k]),
                            "steps": int(end - k),
                            "error_at_end_m": round(float(errors[end - 1, i]), 1),
                            "locked_near": nearest,
                            "confusions": Counter(f"{a}->{b}" for a, b in wrong).most_common(4),
                        }
                    )
                k = end
            else:
                k += 1
    tight = (errors >= 3.0) & (errors < 10.0) & (largest_std < TIGHT_STD_M)
    longest = 0
    for i in range(n):
        run = 0
        for flag in tight[:, i]:
            run = run + 1 if flag else 0
            longest = max(longest, run)
    other = other_wrong = both = 0
    for k in range(k_steps):
        adjacency = log.adjacency[k]
        for i in range(n):
            if log.true_labels[k, i] < 0:
                continue
            for j in np.flatnonzero(adjacency[i]):
                if log.true_labels[k, j] < 0:
                    continue
                both += 1
                other += int(log.true_labels[k, j] != log.true_labels[k, i])
                other_wrong += int(log.fused_labels[k, j] != log.true_labels[k, i])
    half = k_steps // 2
    bias = log.est_poses[half:, :, :2] - log.true_poses[half:, :, :2]
    return {
        "fusion": log.fusion,
        "seed": log.seed,
        "formation": log.metadata["config"]["world"]["formation"].get("preset"),
        "mean_bias_second_half_m": [
            [round(float(v), 2) for v in np.nanmean(bias[:, i], axis=0)] for i in range(n)
        ],
        "lock_ons": lock_ons,
        "tight_offset_fraction": round(float(tight.mean()), 3),
        "tight_offset_longest_s": round(longest * float(log.metadata["time_step_s"]), 1),
        "neighbour_sees_other_building": round(other / both, 3) if both else None,
        "neighbour_fused_label_not_mine": round(other_wrong / both, 3) if both else None,
        "shared_offset": shared_offset_split(bias),
        "track_bias_m": track_bias(log.true_poses[:, :, :2], log.est_poses[:, :, :2], half),
        "error_by_window_m": [
            round(float(np.nanmean(errors[k : k + WINDOW_STEPS])), 3)
            for k in range(0, k_steps, WINDOW_STEPS)
        ],
    }


def plot(log, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = position_errors_m(log)
    cov = log.est_covariances[..., :2, :2]
    sigma = np.sqrt(np.clip(np.trace(np.nan_to_num(cov), axis1=-2, axis2=-1) / 2.0, 0.0, None))
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    t = log.time_s
    for i in range(log.n_robots):
        colour = robot_colour_rgb(i)  # one colour per robot, as in every figure and the viewer
        bias = log.est_poses[:, i, :2] - log.true_poses[:, i, :2]
        axes[0].plot(t, bias[:, 0], color=colour, lw=1, label=f"R{i} x")
        axes[0].plot(t, bias[:, 1], color=colour, lw=1, ls="--")
        axes[1].semilogy(t, np.maximum(errors[:, i], 1e-2), color=colour, lw=1.2, label=f"R{i}")
        axes[1].semilogy(t, np.maximum(3.03 * sigma[:, i], 1e-2), color=colour, lw=0.6, ls=":")
        if log.status is not None:
            axes[2].plot(
                t, log.status[:, i] + 0.06 * i, color=colour, lw=1.5, drawstyle="steps-post"
            )
    axes[0].set_ylabel("bias x (solid), y (dashed) [m]")
    axes[0].set_ylim(-15, 15)
    axes[0].legend(ncol=5, fontsize=7)
    axes[1].set_ylabel("error [m]; dotted: 99 % radius")
    axes[2].set_yticks([0, 1, 2], ["global", "tracking", "lost"])
    axes[2].set_xlabel("time [s]")
    preset = log.metadata["config"]["world"]["formation"].get("preset")
    axes[0].set_title(f"{preset} / {log.fusion} / seed {log.seed}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="folder for one PNG per run")
    args = parser.parse_args(argv)
    cells = defaultdict(list)
    for run in args.runs:
        try:
            log = read_recording(run / "run.mcap" if run.is_dir() else run)
            numbers = analyse(log)
        except (OSError, ValueError) as error:
            parser.error(f"{run}: {error}" if str(run) not in str(error) else str(error))
        print(json.dumps(numbers), flush=True)
        cells[(numbers["formation"], numbers["fusion"])].append(numbers)
        if args.out is not None:
            plot(
                log,
                args.out / f"{run.parent.parent.name}_{run.parent.name}_{run.name}.png".strip("_"),
            )
    for (formation, fusion), runs in cells.items():
        splits = [numbers["shared_offset"] for numbers in runs]
        biases = [numbers["track_bias_m"] for numbers in runs]
        windows = [numbers["error_by_window_m"] for numbers in runs]
        same_length = len({len(w) for w in windows}) == 1
        print(
            json.dumps(
                {
                    "formation": formation,
                    "fusion": fusion,
                    "runs": len(runs),
                    **{
                        f"mean_{key}": round(float(np.mean([s[key] for s in splits])), 3)
                        for key in splits[0]
                    },
                    **{
                        f"mean_track_bias_{key}": (
                            round(float(np.mean([b[key] for b in biases])), 3)
                            if all(b[key] is not None for b in biases)
                            else None
                        )
                        for key in ("along_m", "cross_m")
                    },
                    "mean_error_by_window_m": (
                        [round(float(v), 2) for v in np.mean(windows, axis=0)]
                        if same_length
                        else None  # runs of different lengths: see the per-run lines
                    ),
                }
            )
        )


if __name__ == "__main__":
    main()
