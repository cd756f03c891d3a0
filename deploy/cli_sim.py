"""Top-level `swarm` commands of this area: `sim` (in-process swarm), `report`, `experiment`."""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from deploy.config import ConfigError, RunConfig, load_config



def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=2)


def _need_file(path: Optional[Path], what: str) -> None:
    if path is not None and not path.is_file():
        raise _fail(f"{path}: {what} not found")


def build_config(config_file: Optional[Path], robots: Optional[int], steps: Optional[int], seed: Optional[int],
                 map_path: Optional[Path], model: Optional[Path], fusion: Optional[str],
                 particles: Optional[int]) -> RunConfig:
    """The config file (or defaults) with the CLI options on top; ConfigError on bad values."""
    config = load_config(config_file)
    changes: dict[str, object] = {}
    for key, value in (("world.n_robots", robots), ("steps", steps), ("seed", seed),
                       ("agent.fusion.mode", fusion), ("agent.filter.n_particles", particles)):
        if value is not None:
            changes[key] = value
    if map_path is not None:
        changes["map_path"] = str(map_path)
    if model is not None:
        changes["model_path"] = str(model)
    return config.replace(**changes) if changes else config


def write_run_outputs(log, out_dir: Path) -> dict:
    """metrics.json and the figures of a RunLog in out_dir; returns the metrics."""
    from deploy.figures import write_figures
    from deploy.metrics import write_metrics
    metrics = write_metrics(log, out_dir / "metrics.json")
    write_figures(log, out_dir)
    return metrics


def _summary_table(metrics: dict, title: str):
    from rich.table import Table
    table = Table(title=title)
    for column in ("robot", "final error [m]", "mean error [m] (2nd half)", "converged", "converged at step"):
        table.add_column(column, justify="right")
    for robot in metrics["robots"]:
        table.add_row(f"R{robot['id']}", _fmt(robot["final_error_m"]), _fmt(robot["mean_error_m"]),
                      "yes" if robot["converged"] else "no", str(robot["convergence_step"]))
    ident = metrics["identification"]
    table.caption = (f"mean {_fmt(metrics['mean_error_m'])} m, median {_fmt(metrics['median_error_m'])} m, "
                     f"max final {_fmt(metrics['max_final_error_m'])} m; identification single "
                     f"{_fmt(ident['single_accuracy'], 3)}, fused {_fmt(ident['fused_accuracy'], 3)}")
    return table


def _fmt(value, digits: int = 2) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def sim(
    robots: Annotated[Optional[int], typer.Option("--robots", help="Number of robots n.")] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Time steps K.")] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Run seed.")] = None,
    map_path: Annotated[Optional[Path], typer.Option("--map", help="Map file; default city if omitted.")] = None,
    model: Annotated[Optional[Path], typer.Option("--model", help="Classifier model; shipped default if omitted.")] = None,
    fusion: Annotated[Optional[str], typer.Option("--fusion", help="single | nbc | wnbc | oracle.")] = None,
    particles: Annotated[Optional[int], typer.Option("--particles", help="Particles per robot.")] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder (default runs/sim_<fusion>_seed<S>).")] = None,
    config_file: Annotated[Optional[Path], typer.Option("--config", help="RunConfig TOML file.")] = None,
    scenario: Annotated[Optional[Path], typer.Option("--scenario", help="Link-event scenario TOML ([[event]] tables).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Run the swarm in one process (lockstep reference) and write the run folder."""
    from rich.console import Console

    from deploy.sim import load_scenario, run_in_process
    for path, what in ((config_file, "config file"), (map_path, "map file"), (model, "model file"),
                       (scenario, "scenario file")):
        _need_file(path, what)
    try:
        config = build_config(config_file, robots, steps, seed, map_path, model, fusion, particles)
        events = load_scenario(scenario, config.world.n_robots, config.steps) if scenario else []
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    out_dir = out or Path("runs") / f"sim_{config.agent.fusion.mode}_seed{config.seed}"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.json").write_text(json.dumps(
            {"config": config.to_dict(), "link_events": [e.to_dict() for e in events]},
            sort_keys=True, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise _fail(f"{out_dir}: cannot write run folder ({exc.strerror or exc})") from None
    started = time.perf_counter()
    try:
        log = run_in_process(config, out_dir, progress=not quiet, events=events)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    metrics = write_run_outputs(log, out_dir)
    console = Console()
    console.print(_summary_table(metrics, f"swarm sim: {config.agent.fusion.mode}, seed {config.seed}, "
                                          f"{log.n_robots} robots, {log.n_steps} steps"))
    console.print(f"wall time {time.perf_counter() - started:.1f} s; run folder {out_dir}")


def report(
    run: Annotated[Path, typer.Argument(help="Run folder (with run.mcap) or an .mcap file.")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Output folder (default: the run folder).")] = None,
) -> None:
    """Remake metrics.json and the figures from a recording alone."""
    from rich.console import Console

    from deploy.recorder import read_recording
    mcap_path = run / "run.mcap" if run.is_dir() else run
    if not mcap_path.is_file():
        raise _fail(f"{mcap_path}: recording not found")
    try:
        log = read_recording(mcap_path)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    if log.n_steps == 0:
        raise _fail(f"{mcap_path}: recording has no whole step")
    out_dir = out or mcap_path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = write_run_outputs(log, out_dir)
    Console().print(_summary_table(metrics, f"swarm report: {mcap_path} ({log.n_steps} steps)"))


def experiment(
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds 0..N-1.")] = 10,
    fusion: Annotated[str, typer.Option("--fusion", help="Comma-separated fusion modes.")] = "single,nbc,wnbc,oracle",
    scenario: Annotated[str, typer.Option("--scenario", help="Formation scenario: line | spread.")] = "line",
    steps: Annotated[Optional[int], typer.Option("--steps", help="Time steps per run.")] = None,
    robots: Annotated[Optional[int], typer.Option("--robots", help="Robots per run.")] = None,
    particles: Annotated[Optional[int], typer.Option("--particles", help="Particles per robot.")] = None,
    config_file: Annotated[Optional[Path], typer.Option("--config", help="Base RunConfig TOML file.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("runs/experiment"),
    jobs: Annotated[int, typer.Option("--jobs", help="Parallel runs (spawned processes).")] = 1,
) -> None:
    """Run seeds x fusion modes; write results.csv and results.md."""
    from rich.console import Console

    from deploy.experiment import SCENARIOS, run_experiment
    _need_file(config_file, "config file")
    modes = [m.strip() for m in fusion.split(",") if m.strip()]
    if seeds < 1:
        raise _fail(f"--seeds must be >= 1, got {seeds}")
    if jobs < 1:
        raise _fail(f"--jobs must be >= 1, got {jobs}")
    if scenario not in SCENARIOS:
        raise _fail(f"--scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    if not modes or len(set(modes)) != len(modes):
        raise _fail(f"--fusion must list distinct modes, got {fusion!r}")
    try:
        base = build_config(config_file, robots, steps, None, None, None, None, particles)
        for mode in modes:
            base.replace(**{"agent.fusion.mode": mode})
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    console = Console()

    def done(row: dict) -> None:
        console.print(f"{row['fusion']:>7} seed {row['seed']:>3}: mean error {_fmt(row['mean_error_m'])} m, "
                      f"converged {row['converged_count']}/{row['n_robots']} ({row['wall_time_s']} s)")

    run_experiment(base, list(range(seeds)), modes, scenario, out, jobs=jobs, on_done=done)
    console.print((out / "results.md").read_text(encoding="utf-8"))
    console.print(f"wrote {out / 'results.csv'} and {out / 'results.md'}")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the top-level app."""
    app.command("sim")(sim)
    app.command("report")(report)
    app.command("experiment")(experiment)
