"""Experiment matrix: seeds x fusion modes on one formation scenario -> results.csv, results.md.

Each run is ``run_in_process`` on ``base.replace(seed=s, agent.fusion.mode=f, **scenario)``, with
its own folder ``<out>/<fusion>_seed<s>/`` (run.mcap, metrics.json). Runs are independent, so
they can go to a process pool (``spawn`` start method: no forked torch or zenoh state).

Formation scenarios (``SCENARIOS``; dotted RunConfig overrides):
- ``line``: the default line formation, robots side by side sweeping the same way.
- ``spread``: wider spacing and a wider heading sweep; in the formation's look phase each robot
  turns to the facade nearer to it, so the two sides of a spread row look at different
  buildings at the same time, and in the drive phase robot i's sweep is shifted by i x pi
  (neighbours swing opposite ways); NBC then fuses vectors of different buildings, WNBC discounts
  distant robots (eq 14) and different headings (eq 15).
"""
from __future__ import annotations

import csv
import math
import multiprocessing
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from deploy.config import ConfigError, RunConfig
from deploy.metrics import fmt

SCENARIOS: dict[str, dict[str, object]] = {
    "line": {},
    "spread": {
        "world.formation.spacing_m": 4.5,
        "world.formation.heading_sweep_amplitude_rad": math.radians(75.0),
        "world.formation.heading_sweep_phase_step_rad": math.pi,
    },
}

CSV_COLUMNS = ("fusion", "seed", "scenario", "n_robots", "steps", "mean_error_m", "median_error_m",
               "max_final_error_m", "converged_count", "convergence_step", "single_accuracy",
               "fused_accuracy", "wall_time_s")


def scenario_config(base: RunConfig, scenario: str) -> RunConfig:
    if scenario not in SCENARIOS:
        raise ConfigError(f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})")
    return base.replace(**SCENARIOS[scenario]) if SCENARIOS[scenario] else base


def run_one(config: RunConfig, run_dir: str, scenario: str) -> dict:
    """One run of the matrix (top-level so a spawned worker can call it); returns its CSV row."""
    from deploy.metrics import write_metrics
    from deploy.sim import run_in_process

    log = run_in_process(config, run_dir, progress=False, images=False)   # camera frames: 9 kB/robot/step
    metrics = write_metrics(log, Path(run_dir) / "metrics.json")
    return {
        "fusion": metrics["fusion"], "seed": metrics["seed"], "scenario": scenario,
        "n_robots": metrics["n_robots"], "steps": metrics["steps"],
        "mean_error_m": metrics["mean_error_m"], "median_error_m": metrics["median_error_m"],
        "max_final_error_m": metrics["max_final_error_m"], "converged_count": metrics["converged_count"],
        "convergence_step": metrics["convergence_step"],
        "single_accuracy": metrics["identification"]["single_accuracy"],
        "fused_accuracy": metrics["identification"]["fused_accuracy"],
        "wall_time_s": round(log.metadata["wall_time_s"], 2),
    }


def run_experiment(base: RunConfig, seeds: list[int], fusions: list[str], scenario: str,
                   out_dir: str | Path, jobs: int = 1, on_done=None) -> list[dict]:
    """Run the matrix, write results.csv and results.md in out_dir; returns the rows."""
    if jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    if not seeds:
        raise ConfigError("at least one seed is needed")
    base = scenario_config(base, scenario)
    configs = [(base.replace(seed=seed, **{"agent.fusion.mode": fusion}), fusion, seed)
               for fusion in fusions for seed in seeds]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    if jobs == 1:
        for config, fusion, seed in configs:
            rows.append(run_one(config, str(out / f"{fusion}_seed{seed}"), scenario))
            if on_done:
                on_done(rows[-1])
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(run_one, config, str(out / f"{fusion}_seed{seed}"), scenario)
                       for config, fusion, seed in configs]
            for future in futures:
                rows.append(future.result())
                if on_done:
                    on_done(rows[-1])
    write_results(rows, fusions, out)
    return rows


def write_results(rows: list[dict], fusions: list[str], out_dir: Path) -> None:
    with open(out_dir / "results.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row[key] is None else row[key] for key in CSV_COLUMNS})
    (out_dir / "results.md").write_text(results_markdown(rows, fusions), encoding="utf-8")


def summarize(rows: list[dict], fusion: str) -> dict:
    """Per fusion mode: mean of run means, median of run medians, max final error, converged robots."""
    mine = [r for r in rows if r["fusion"] == fusion]

    def values(key: str) -> list[float]:
        return [r[key] for r in mine if r[key] is not None]

    def mean(key: str) -> float | None:
        v = values(key)
        return statistics.fmean(v) if v else None

    return {
        "fusion": fusion, "runs": len(mine),
        "mean_error_m": mean("mean_error_m"),
        "median_error_m": statistics.median(values("median_error_m")) if values("median_error_m") else None,
        "max_final_error_m": max(values("max_final_error_m")) if values("max_final_error_m") else None,
        "converged": sum(r["converged_count"] for r in mine),
        "robots": sum(r["n_robots"] for r in mine),
        "single_accuracy": mean("single_accuracy"), "fused_accuracy": mean("fused_accuracy"),
    }


def results_markdown(rows: list[dict], fusions: list[str]) -> str:
    scenario = rows[0]["scenario"] if rows else "?"
    seeds = sorted({r["seed"] for r in rows})
    lines = [
        f"# Experiment: scenario `{scenario}`, {len(seeds)} seeds ({', '.join(map(str, seeds))}), "
        f"{rows[0]['n_robots'] if rows else '?'} robots, {rows[0]['steps'] if rows else '?'} steps",
        "",
        "Errors over the second half of each run; mean = mean of run means, median = median of run "
        "medians, max = worst final error; converged = robots within 2 m over the last 10 % of the run.",
        "",
        "| fusion | runs | mean error [m] | median error [m] | max final error [m] | converged | "
        "single acc. | fused acc. |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for fusion in fusions:
        s = summarize(rows, fusion)
        lines.append(f"| {fusion} | {s['runs']} | {fmt(s['mean_error_m'])} | {fmt(s['median_error_m'])} | "
                     f"{fmt(s['max_final_error_m'])} | {s['converged']}/{s['robots']} | "
                     f"{fmt(s['single_accuracy'], 3)} | {fmt(s['fused_accuracy'], 3)} |")
    return "\n".join(lines) + "\n"
