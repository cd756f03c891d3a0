"""Run figures from a RunLog only (matplotlib, Agg backend).

- ``trajectories.png`` (the paper's Fig 3): buildings in light grey, one colour per robot
  (``deploy.viewer.colours``, as in the Foxglove scene): ground truth solid, estimate dashed; the
  estimate before the robot converged (global localization: the jumps) drawn light, the converged
  track strong; the change of phase (convergence) marked with a dot, a removed robot with a cross.
- ``particles.png`` (Fig 4): robot 0's particles at 0/25/50/75/100 % of the run, its true path.
- ``errors.png``: position error vs time per robot (log scale), 1 m and convergence lines.
The map drawn is the one recorded in the run metadata (``metadata["map"]["buildings"]``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.collections import PolyCollection

from deploy.runs.metrics import CONVERGED_ERROR_M, convergence_steps, position_errors_m
from deploy.runs.run_log import RunLog
from deploy.runs.write_error import writing
from deploy.viewer.colours import robot_colour_hex

BUILDING_FACE = "#d9d9d9"
BUILDING_EDGE = "#a6a6a6"
GLOBAL_PHASE_ALPHA = 0.3  # estimate before convergence (global localization)


def _draw_map(ax, log: RunLog, names: bool = True) -> None:
    city = log.metadata.get("map", {})
    footprints = [np.asarray(b["footprint"], dtype=float) for b in city.get("buildings", [])]
    # one collection for all footprints: a real map's hundreds of patches cost seconds per figure
    ax.add_collection(
        PolyCollection(
            footprints,
            closed=True,
            facecolors=BUILDING_FACE,
            edgecolors=BUILDING_EDGE,
            linewidths=0.8,
            zorder=1,
        )
    )
    if names:
        for building, poly in zip(city.get("buildings", []), footprints):
            cx, cy = poly.mean(axis=0)
            ax.text(
                cx,
                cy,
                f"{building['id']}",
                ha="center",
                va="center",
                fontsize=7,
                color="#666666",
                zorder=2,
            )
    bounds = city.get("bounds")
    if bounds:
        ax.set_xlim(bounds[0], bounds[2])
        ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")


def _title(log: RunLog) -> str:
    m = log.metadata
    return (
        f"{m.get('map', {}).get('name', 'map')}: {log.n_robots} robots, {log.n_steps} steps, "
        f"fusion {log.fusion}, seed {log.seed}"
    )


def converged_from(log: RunLog) -> list[int | None]:
    """Per robot: the step index from which its estimate stays converged (``deploy.runs.metrics``),
    or None.

    Before it the robot is still localizing globally (its estimate jumps between hypotheses)."""
    return convergence_steps(position_errors_m(log))


def _draw_tracks(ax, log: RunLog, converged: list[int | None]) -> None:
    for i in range(log.n_robots):
        colour = robot_colour_hex(i)
        truth = log.true_poses[:, i, :2]
        est = log.est_poses[:, i, :2]
        ax.plot(truth[:, 0], truth[:, 1], "-", color=colour, linewidth=1.6, zorder=3)
        start = converged[i] if converged[i] is not None else len(est)
        # the global-localization part, light; it ends where the converged track starts
        ax.plot(
            est[: start + 1, 0],
            est[: start + 1, 1],
            "--",
            color=colour,
            alpha=GLOBAL_PHASE_ALPHA,
            linewidth=0.9,
            zorder=4,
        )
        ax.plot(est[start:, 0], est[start:, 1], "--", color=colour, linewidth=1.3, zorder=4)
        if converged[i] is not None:
            ax.plot(
                *est[converged[i]],
                "o",
                color=colour,
                markeredgecolor="black",
                markersize=6,
                zorder=6,
            )
        gone = np.flatnonzero(~log.alive[:, i])
        if gone.size:
            ax.plot(
                *truth[gone[0]], "x", color="black", markersize=8, markeredgewidth=2.0, zorder=6
            )
        ax.plot(*truth[0], "s", color=colour, markeredgecolor="black", markersize=4, zorder=5)
        ax.annotate(
            f"R{i}",
            truth[-1],
            xytext=(4, 4),
            textcoords="offset points",
            fontsize=8,
            color=colour,
            fontweight="bold",
            zorder=7,
        )


def _legend_handles(log: RunLog) -> list:
    handles = [
        Line2D([], [], color="black", linewidth=1.6, label="ground truth (robot colour)"),
        Line2D([], [], color="black", linestyle="--", linewidth=1.3, label="estimate, converged"),
        Line2D(
            [],
            [],
            color="black",
            linestyle="--",
            linewidth=0.9,
            alpha=GLOBAL_PHASE_ALPHA,
            label="estimate, global localization",
        ),
        Line2D(
            [],
            [],
            color="grey",
            marker="o",
            markeredgecolor="black",
            linestyle="",
            label=f"converged (error < {CONVERGED_ERROR_M:g} m from here on)",
        ),
        Line2D(
            [],
            [],
            color="grey",
            marker="s",
            markeredgecolor="black",
            linestyle="",
            markersize=4,
            label="start",
        ),
    ]
    if (~log.alive).any():
        handles.append(
            Line2D(
                [],
                [],
                color="black",
                marker="x",
                linestyle="",
                markeredgewidth=2.0,
                label="robot removed",
            )
        )
    return handles


def plot_trajectories(log: RunLog, path: str | Path) -> None:
    """The whole city (left) and a zoom on where the robots truly drove (right)."""
    fig, (whole, zoom) = plt.subplots(
        1, 2, figsize=(15, 7.2), dpi=120, gridspec_kw={"width_ratios": [1, 1]}
    )
    converged = converged_from(log)
    for ax in (whole, zoom):
        _draw_map(ax, log, names=ax is whole)
        _draw_tracks(ax, log, converged)
    truth = log.true_poses[..., :2].reshape(-1, 2)
    low, high = truth.min(axis=0), truth.max(axis=0)
    margin = max(8.0, 0.1 * float((high - low).max()))
    centre, half = 0.5 * (low + high), 0.5 * float((high - low).max()) + margin
    zoom.set_xlim(centre[0] - half, centre[0] + half)
    zoom.set_ylim(centre[1] - half, centre[1] + half)
    zoom.set_title("zoom on the true paths", fontsize=9)
    whole.legend(handles=_legend_handles(log), loc="upper right", fontsize=8, framealpha=0.9)
    fig.suptitle(_title(log), fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_particles(log: RunLog, path: str | Path) -> None:
    steps = sorted(log.particle_snapshots)
    if not steps:
        raise ValueError("the run has no particle snapshots to plot")
    step_index = {int(s): idx for idx, s in enumerate(log.step)}
    fig, axes = plt.subplots(1, len(steps), figsize=(3.6 * len(steps), 3.9), dpi=120, squeeze=False)
    truth = log.true_poses[:, 0, :2]
    for ax, step in zip(axes[0], steps):
        _draw_map(ax, log, names=False)
        particles = log.particle_snapshots[step]
        ax.plot(truth[:, 0], truth[:, 1], "-", color="black", linewidth=1.0, zorder=3)
        ax.scatter(
            particles[:, 0],
            particles[:, 1],
            s=3.0,
            color=robot_colour_hex(0),
            alpha=0.5,
            linewidths=0,
            zorder=4,
        )
        k = step_index.get(int(step))
        if k is not None:
            ax.plot(*truth[k], "o", color="black", markerfacecolor="white", markersize=5, zorder=5)
            fraction = 100.0 * k / max(1, log.n_steps - 1)
            ax.set_title(f"step {step}, t = {log.time_s[k]:.0f} s ({fraction:.0f} %)", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_size(8)
        ax.yaxis.label.set_size(8)
    fig.suptitle(f"Robot 0 particles -- {_title(log)}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_errors(log: RunLog, path: str | Path) -> None:
    errors = position_errors_m(log)
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=120)
    for i in range(log.n_robots):
        ax.plot(
            log.time_s,
            np.maximum(errors[:, i], 1e-2),
            linewidth=1.0,
            color=robot_colour_hex(i),
            label=f"R{i}",
        )
        if log.status is not None:  # EstimateMsg.status: x = lost, thin dots = still global
            for code, marker, size, name in ((2, "x", 14, "lost"), (0, ".", 3, "global")):
                at = log.status[:, i] == code
                if at.any():
                    ax.scatter(
                        log.time_s[at],
                        np.maximum(errors[at, i], 1e-2),
                        marker=marker,
                        s=size,
                        color=robot_colour_hex(i),
                        linewidths=0.8,
                        label=f"status {name}"
                        if i == int(np.flatnonzero((log.status == code).any(0))[0])
                        else None,
                    )
    ax.axhline(1.0, color="black", linestyle="--", linewidth=0.9, label="1 m")
    ax.axhline(
        CONVERGED_ERROR_M,
        color="grey",
        linestyle=":",
        linewidth=0.9,
        label=f"{CONVERGED_ERROR_M:g} m (converged)",
    )
    step_time = dict(zip(log.step.tolist(), log.time_s.tolist()))
    for n_event, event in enumerate(log.link_events):
        if event["step"] in step_time:
            ax.axvline(
                step_time[event["step"]],
                color="#9467bd",
                linewidth=0.8,
                alpha=0.7,
                label="link event" if n_event == 0 else None,
            )
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_title(f"Position error -- {_title(log)}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_figures(log: RunLog, out_dir: str | Path) -> list[Path]:
    """trajectories.png, particles.png (if snapshots exist), errors.png in out_dir; WriteError
    (deploy.runs.write_error) naming the figure that cannot be written."""
    out = Path(out_dir)
    plots = [(plot_trajectories, out / "trajectories.png"), (plot_errors, out / "errors.png")]
    if log.particle_snapshots:
        plots.append((plot_particles, out / "particles.png"))
    for plot, path in plots:
        with writing(path):
            plot(log, path)
    return [path for _, path in plots]
