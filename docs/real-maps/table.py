"""The Done-when numbers of docs/real-maps.md from experiment folders' metrics.json files.

    python docs/real-maps/table.py cells DIR...        one row per map x start x fusion
    python docs/real-maps/table.py paired NEW OLD      per-seed difference NEW - OLD, per formation

`cells`: runs (seeds), mean error over the second half (mean over seeds +- 95 % t-interval),
robots with a final error <= 2 m (the issue's "converged"), robots converged by the project's
definition (< 2 m over the last part of the run, deploy.runs.metrics), lost robots (final > 5 m),
the worst final error, the median convergence time (deploy.runs.metrics: from the first step
after which the error stays < 2 m; robots without one left out), the landmarks passed (distinct
true labels in any robot's view over the run, mean over runs) and the fraction of robot-steps
showing no landmark that the fused vector reads as one (both read from run.mcap). A run that
stopped (or is still running) has no metrics.json: `stopped` lists run folders (with a run.mcap)
without one.
"""

from __future__ import annotations

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

from deploy.runs.recorder import read_recording
from deploy.sim.experiment import t_interval_95

FINAL_OK_M = 2.0


def _runs(folder: Path):
    """(run folder, metrics or None) for every run folder below `folder`."""
    for run in sorted(p.parent for p in folder.rglob("run.mcap")):
        path = run / "metrics.json"
        yield run, json.loads(path.read_text()) if path.exists() else None


def _start(metrics: dict) -> str:
    """global, pose +- sigma or region: the first word(s) of agent.start's description."""
    kinds = set()
    for robot in metrics["robots"]:
        text = str(robot["start"])
        kinds.add(f"pose {text.split('+-')[1].strip()}" if "+-" in text else text.split(" (")[0])
    return " / ".join(sorted(kinds))


def _interval(values: list[float]) -> str:
    result = t_interval_95(values)
    return "n/a" if result is None else f"{result[0]:.2f} +- {result[1]:.2f}"


def _from_recording(run: Path) -> dict:
    """Landmarks passed; robot-steps whose view shows no landmark, and those the fused vector
    reads as one."""
    log = read_recording(run / "run.mcap")
    truth, fused = log.true_labels, log.fused_labels
    none = truth < 0
    return {
        "landmarks_passed": len(set(truth[truth >= 0].tolist())),
        "none_views": int(none.sum()),
        "none_read_as_landmark": int(((fused >= 0) & none).sum()),
    }


def _share(runs: list[dict], part: str, whole: str) -> str:
    total = sum(m[whole] for m in runs)
    return f"{sum(m[part] for m in runs) / total:.2f}" if total else "n/a"


def cells(folders: list[Path]) -> None:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    stopped: list[Path] = []
    for folder in folders:
        for run, metrics in _runs(folder):
            if metrics is None:
                stopped.append(run)
                continue
            label = run.parent.parent.name if run.parent.parent != folder else "default"
            key = (label, run.parent.name, _start(metrics), metrics["fusion"])
            groups[key].append({**metrics, **_from_recording(run)})
    print(
        "| map | formation | start | fusion | runs (seeds) | steps | mean error 2nd half [m] |"
        " final <= 2 m | converged | lost (> 5 m) | max final [m] |"
        " median converge [s] (robots with one) | landmarks passed |"
        " none views read as a landmark |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (label, formation, start, fusion), runs in sorted(groups.items()):
        finals = [r["final_error_m"] for m in runs for r in m["robots"]]
        robots = len(finals)
        ok = sum(1 for f in finals if f is not None and f <= FINAL_OK_M)
        times = [t for m in runs for t in m["convergence_times_s"] if t is not None]
        seeds = sorted(m["seed"] for m in runs)
        steps = sorted({m["steps"] for m in runs})
        print(
            f"| {label} | {formation} | {start} | {fusion} | "
            f"{len(runs)} ({seeds[0]}-{seeds[-1]}) | {'/'.join(map(str, steps))} | "
            f"{_interval([m['mean_error_m'] for m in runs])} | "
            f"{ok}/{robots} | {sum(m['converged_count'] for m in runs)}/{robots} | "
            f"{sum(m['lost_robots'] for m in runs)}/{robots} | "
            f"{max(f for f in finals if f is not None):.2f} | "
            f"{statistics.median(times) if times else 'n/a'} | "
            f"{statistics.fmean(m['landmarks_passed'] for m in runs):.1f} | "
            f"{_share(runs, 'none_read_as_landmark', 'none_views')} |"
        )
    for run in stopped:
        print(f"stopped (no metrics.json): {run}")


def paired(new: Path, old: Path) -> None:
    def table(folder: Path) -> dict[tuple, float]:
        return {
            (run.parent.name, m["fusion"], m["seed"]): m["mean_error_m"]
            for run, m in _runs(folder)
            if m is not None
        }

    a, b = table(new), table(old)
    print("| formation | fusion | seeds | new | old | new - old (95 % t) | new better | equal |")
    print("|---|---|---|---|---|---|---|---|")
    for formation, fusion in sorted({k[:2] for k in a.keys() & b.keys()}):
        keys = sorted(k for k in a.keys() & b.keys() if k[:2] == (formation, fusion))
        diffs = [a[k] - b[k] for k in keys]
        print(
            f"| {formation} | {fusion} | {len(keys)} ({keys[0][2]}-{keys[-1][2]}) | "
            f"{statistics.fmean(a[k] for k in keys):.2f} | "
            f"{statistics.fmean(b[k] for k in keys):.2f} | {_interval(diffs)} | "
            f"{sum(d < 0 for d in diffs)} | {sum(d == 0 for d in diffs)} |"
        )


if __name__ == "__main__":
    command, *args = sys.argv[1:] or ["help"]
    if command == "cells" and args:
        cells([Path(a) for a in args])
    elif command == "paired" and len(args) == 2:
        paired(Path(args[0]), Path(args[1]))
    else:
        sys.exit(__doc__)
