"""Experiment matrix: maps x formations x fusion modes x seeds -> results.csv, results.md.

Each run is ``run_in_process`` on ``base.with_formation(formation).replace(seed=s,
agent.fusion.mode=f)`` (with the map's map_path and model_path when maps are given), with its own
folder ``<out>/[<map>/]<formation>/<fusion>_seed<s>/`` (run.mcap, metrics.json). The table has one
block of rows per map ("default" = the base config's own map). Runs are independent, so they can
go to a process pool (``spawn`` start method: no forked torch or zenoh state).

Formations are the presets of world.config.FORMATION_PRESETS (line | spread | split). Seeds: tune
on seeds < 1000, report on seeds >= 1000 (README). Per cell (formation, fusion) the table gives the
mean over runs of the run's mean error with a 95 % t-interval over seeds, the median of run medians,
the worst final error, lost robots (final error > 5 m), converged robots, the median time to
converge over robots (robots that never converge count as infinitely late), the identification
accuracy of own and fused vectors, and the consistency (deploy.runs.metrics).
"""

from __future__ import annotations

import csv
import math
import multiprocessing
import statistics
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from deploy.config import ConfigError, RunConfig
from deploy.runs.metrics import fmt, write_metrics
from deploy.runs.write_error import writing
from world.config import FORMATION_PRESETS

CSV_COLUMNS = (
    "map",
    "formation",
    "fusion",
    "seed",
    "n_robots",
    "steps",
    "mean_error_m",
    "median_error_m",
    "max_final_error_m",
    "lost_robots",
    "converged_count",
    "convergence_step",
    "convergence_times_s",
    "consistency",
    "single_accuracy",
    "fused_accuracy",
    "lost_fraction",
    "wall_time_s",
)

# two-sided 95 % quantiles of Student's t for 1..30 degrees of freedom (then the normal 1.96)
_T95 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def t_interval_95(values: list[float]) -> tuple[float, float] | None:
    """(mean, half width) of the 95 % t-interval; half width 0 for one value; None for none."""
    if not values:
        return None
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, 0.0
    df = len(values) - 1
    t = _T95[df - 1] if df <= len(_T95) else 1.96
    return mean, t * statistics.stdev(values) / math.sqrt(len(values))


def run_one(config: RunConfig, run_dir: str, formation: str, map_label: str = "default") -> dict:
    """One run of the matrix (top-level so a spawned worker can call it); returns its CSV row."""
    # lazy import: loads cv2, mcap only when needed
    from deploy.sim.in_process import RunStopped, run_in_process

    try:
        # camera frames: 9 kB/robot/step
        log = run_in_process(config, run_dir, progress=False, images=False)
    except RunStopped as stopped:  # a full disk: the matrix stops with the one line
        raise stopped.error from None
    metrics = write_metrics(log, Path(run_dir) / "metrics.json")
    times = metrics["convergence_times_s"]
    return {
        "map": map_label,
        "formation": formation,
        "fusion": metrics["fusion"],
        "seed": metrics["seed"],
        "n_robots": metrics["n_robots"],
        "steps": metrics["steps"],
        "mean_error_m": metrics["mean_error_m"],
        "median_error_m": metrics["median_error_m"],
        "max_final_error_m": metrics["max_final_error_m"],
        "lost_robots": metrics["lost_robots"],
        "converged_count": metrics["converged_count"],
        "convergence_step": metrics["convergence_step"],
        "convergence_times_s": ";".join("inf" if t is None else repr(t) for t in times),
        "consistency": metrics["consistency"],
        "lost_fraction": metrics["status_fractions"]["lost"],
        "single_accuracy": metrics["identification"]["single_accuracy"],
        "fused_accuracy": metrics["identification"]["fused_accuracy"],
        "wall_time_s": round(log.metadata["wall_time_s"], 2),
    }


def run_experiment(
    base: RunConfig,
    seeds: list[int],
    fusions: list[str],
    formations: list[str],
    out_dir: str | Path,
    jobs: int = 1,
    on_done=None,
    maps: list[tuple[str, str, str | None]] | None = None,
) -> list[dict]:
    """Run the matrix, write results.csv and results.md in out_dir; returns the rows.

    ``maps``: (label, map_path, model_path or None = the base config's) per map; None = the base
    config's map alone, labelled "default", in the folders of a one-map experiment."""
    if jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    if not seeds:
        raise ConfigError("at least one seed is needed")
    unknown = [f for f in formations if f not in FORMATION_PRESETS]
    if unknown or not formations:
        raise ConfigError(f"unknown formation(s) {unknown} (known: {', '.join(FORMATION_PRESETS)})")
    labels = [label for label, _, _ in maps or []]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"map labels must be distinct, got {labels}")
    out = Path(out_dir)
    targets = [("default", base, out)]
    if maps:
        targets = [
            (
                label,
                base.replace(
                    map_path=str(map_path),
                    model_path=str(model) if model is not None else base.model_path,
                ),
                out / label,
            )
            for label, map_path, model in maps
        ]
    plan = []  # seed-major: a matrix cut short still has every cell on the same whole seeds
    for seed in seeds:
        for label, config, folder in targets:
            for formation in formations:
                shaped = config.with_formation(formation)
                for fusion in fusions:
                    plan.append(
                        (
                            shaped.replace(seed=seed, **{"agent.fusion.mode": fusion}),
                            str(folder / formation / f"{fusion}_seed{seed}"),
                            formation,
                            label,
                        )
                    )
    out.mkdir(parents=True, exist_ok=True)
    rows = []

    def finished(row: dict) -> None:
        rows.append(row)
        # results so far, after every run
        write_results(sorted(rows, key=_row_order(plan)), fusions, out)
        if on_done:
            on_done(row)

    if jobs == 1:
        for item in plan:
            finished(run_one(*item))
    else:
        with ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context("spawn")
        ) as pool:
            futures = [pool.submit(run_one, *item) for item in plan]
            for future in as_completed(futures):
                finished(future.result())
    rows = sorted(rows, key=_row_order(plan))
    write_results(rows, fusions, out)
    return rows


def _row_order(plan: list) -> callable:
    index = {
        (label, formation, config.agent.fusion.mode, config.seed): k
        for k, (config, _, formation, label) in enumerate(plan)
    }
    return lambda row: index[(row["map"], row["formation"], row["fusion"], row["seed"])]


def write_results(rows: list[dict], fusions: list[str], out_dir: Path) -> None:
    """results.csv and results.md; WriteError (deploy.runs.write_error) if one cannot be
    written."""
    with (
        writing(out_dir / "results.csv"),
        open(out_dir / "results.csv", "w", newline="", encoding="utf-8") as handle,
    ):
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row[key] is None else row[key] for key in CSV_COLUMNS})
    with writing(out_dir / "results.md"):
        (out_dir / "results.md").write_text(results_markdown(rows, fusions), encoding="utf-8")


def summarize(rows: list[dict], formation: str, fusion: str, map_label: str = "default") -> dict:
    """One cell of the table (module docstring)."""
    mine = [
        r
        for r in rows
        if r["fusion"] == fusion
        and r["formation"] == formation
        and r.get("map", "default") == map_label
    ]

    def values(key: str) -> list[float]:
        return [r[key] for r in mine if r[key] is not None]

    def mean(key: str) -> float | None:
        v = values(key)
        return statistics.fmean(v) if v else None

    times = sorted(float(t) for r in mine for t in str(r["convergence_times_s"]).split(";") if t)
    median_time = statistics.median(times) if times else None
    return {
        "map": map_label,
        "formation": formation,
        "fusion": fusion,
        "runs": len(mine),
        "mean_error_m": t_interval_95(values("mean_error_m")),
        "median_error_m": statistics.median(values("median_error_m"))
        if values("median_error_m")
        else None,
        "max_final_error_m": max(values("max_final_error_m"))
        if values("max_final_error_m")
        else None,
        "lost_robots": sum(r["lost_robots"] for r in mine),
        "converged": sum(r["converged_count"] for r in mine),
        "robots": sum(r["n_robots"] for r in mine),
        "convergence_time_s": None
        if median_time is None or math.isinf(median_time)
        else median_time,
        "consistency": mean("consistency"),
        "single_accuracy": mean("single_accuracy"),
        "fused_accuracy": mean("fused_accuracy"),
    }


def results_markdown(rows: list[dict], fusions: list[str]) -> str:
    seeds = sorted({r["seed"] for r in rows})
    formations = list(dict.fromkeys(r["formation"] for r in rows))
    maps = list(dict.fromkeys(r.get("map", "default") for r in rows))
    seed_text = (
        (
            f"{seeds[0]}-{seeds[-1]}"
            if seeds == list(range(seeds[0], seeds[-1] + 1))
            else ", ".join(map(str, seeds))
        )
        if seeds
        else "none"
    )
    lines = [
        f"# Experiment: {len(seeds)} seeds ({seed_text}), {rows[0]['n_robots'] if rows else '?'} "
        f"robots, "
        f"{rows[0]['steps'] if rows else '?'} steps",
        "",
        "Errors over the second half of each run. mean = mean of run means +- 95 % t-interval "
        "over seeds; "
        "median = median of run medians; max final = worst final error; lost = robots with final "
        "error > 5 m; "
        "converged = robots within 2 m over the last 10 % of the run; converge = median time over "
        "robots to "
        "stay within 2 m; consistency = fraction of robot-steps after a robot's first error < 2 m "
        "with the "
        "true position inside the estimate's 99 % ellipse.",
        "",
        "| map | formation | fusion | runs | mean error [m] | median [m] | max final [m] | lost | "
        "converged | "
        "converge [s] | single acc. | fused acc. | consistency |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    cells = [(m, f, u) for m in maps for f in formations for u in fusions]
    for map_label, formation, fusion in cells:
        s = summarize(rows, formation, fusion, map_label)
        if s["runs"]:
            interval = s["mean_error_m"]
            mean_text = "n/a" if interval is None else f"{interval[0]:.2f} +- {interval[1]:.2f}"
            lines.append(
                f"| {map_label} | {formation} | {fusion} | {s['runs']} | {mean_text} | "
                f"{fmt(s['median_error_m'])} | "
                f"{fmt(s['max_final_error_m'])} | {s['lost_robots']}/{s['robots']} | "
                f"{s['converged']}/{s['robots']} | "
                f"{fmt(s['convergence_time_s'], 1)} | {fmt(s['single_accuracy'], 3)} | "
                f"{fmt(s['fused_accuracy'], 3)} | "
                f"{fmt(s['consistency'], 3)} |"
            )
    return "\n".join(lines) + "\n"
