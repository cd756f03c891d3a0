"""Top-level `swarm` commands of this area: `sim` (in-process swarm), `report`, `experiment`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from deploy.cli.common import (
    ConfigOption,
    FormationOption,
    InitialPoseOption,
    InitialSigmaOption,
    MapOption,
    ModelOption,
    ParticlesOption,
    RobotsOption,
    ScenarioOption,
    SeedOption,
    StartRegionOption,
    StepsOption,
    build_config,
    check_start_on_map,
    fmt,
    need_file,
    prepare_run_folder,
    resolve_run,
    start_changes,
    summary_table,
)
from deploy.cli.common import fail as _fail
from deploy.cli.live_options import LiveOption, NoImagesOption, checked_live_port
from deploy.config import ConfigError, RunConfig, parse_seeds
from deploy.runs.run_folder import write_run_outputs
from deploy.runs.write_error import WRITE_ERROR_EXIT_CODE, WriteError
from deploy.sim.experiment import run_experiment
from deploy.viewer.live import LiveViewError
from world.config import FORMATION_PRESETS

_DEFAULTS = RunConfig()  # the defaults named in --help


def sim(
    robots: RobotsOption = None,
    steps: StepsOption = None,
    seed: SeedOption = None,
    map_path: MapOption = None,
    model: ModelOption = None,
    fusion: Annotated[
        str | None,
        typer.Option(
            "--fusion",
            help=f"single | nbc | wnbc | coop | oracle (default: config, else "
            f"{_DEFAULTS.agent.fusion.mode}).",
        ),
    ] = None,
    particles: ParticlesOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Run folder (default runs/sim_<fusion>_seed<S>)."),
    ] = None,
    config_file: ConfigOption = None,
    scenario: ScenarioOption = None,
    formation: FormationOption = None,
    initial_pose: InitialPoseOption = None,
    initial_sigma: InitialSigmaOption = None,
    start_region: StartRegionOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
    live: LiveOption = None,
    no_images: NoImagesOption = False,
) -> None:
    """Run the swarm in one process (lockstep reference) and write the run folder.

    The folder gets config.json, run.mcap (the recording), metrics.json and the figures (PNG).
    A file that cannot be written (disk full) stops the run: one line, exit code 3, and the folder
    keeps the steps recorded (metrics.json "partial": true)."""
    from rich.console import Console

    # lazy import: loads cv2, mcap only when this command runs (swarm start-up time)
    from deploy.sim.in_process import RunStopped, run_in_process

    start = start_changes(initial_pose, initial_sigma, start_region)
    run_options = (config_file, robots, steps, seed, map_path, model, fusion, particles)
    config, events = resolve_run(*run_options, scenario, formation, start)
    live_port = checked_live_port(live)
    out_dir = prepare_run_folder(out, "sim", config, events)
    if live_port is not None:
        typer.echo(
            f"live view: Foxglove -> Open connection -> ws://127.0.0.1:{live_port}", err=True
        )
    started = time.perf_counter()
    try:
        log = run_in_process(
            config,
            out_dir,
            progress=not quiet,
            events=events,
            images=not no_images,
            live_port=live_port,
        )
    except RunStopped as stopped:  # the recording could not be written: keep what it holds
        raise _partial_run(stopped.log, out_dir) from None
    except WriteError as exc:
        raise _fail(str(exc), code=WRITE_ERROR_EXIT_CODE) from None
    except (ConfigError, ValueError, FileNotFoundError, LiveViewError) as exc:
        raise _fail(str(exc)) from None
    metrics = _write_outputs(log, out_dir, figures=config.figures)
    console = Console()
    console.print(
        summary_table(
            metrics,
            f"swarm sim: {config.agent.fusion.mode}, seed {config.seed}, "
            f"{log.n_robots} robots, {log.n_steps} steps",
        )
    )
    console.print(f"wall time {time.perf_counter() - started:.1f} s; run folder {out_dir}")


def report(
    run: Annotated[Path, typer.Argument(help="Run folder (with run.mcap) or an .mcap file.")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Output folder (default: the run folder).")
    ] = None,
) -> None:
    """Remake metrics.json and the figures (PNG) from a recording (run.mcap) alone."""
    from rich.console import Console

    # lazy import: loads mcap only when this command runs (swarm start-up time)
    from deploy.runs.recorder import read_recording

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
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _fail(f"{out_dir}: cannot make the output folder ({exc.strerror or exc})") from None
    metrics = _write_outputs(log, out_dir)
    partial = (
        f", partial: {metrics['steps']} of {metrics['planned_steps']} planned"
        if metrics["partial"]
        else ""
    )
    Console().print(
        summary_table(metrics, f"swarm report: {mcap_path} ({log.n_steps} steps{partial})")
    )


def _write_outputs(log, out_dir: Path, figures: bool = True) -> dict:
    """metrics.json and the figures; a file that cannot be written is one line, exit code 3."""
    try:
        return write_run_outputs(log, out_dir, figures=figures)
    except WriteError as exc:
        raise _fail(str(exc), code=WRITE_ERROR_EXIT_CODE) from None


def _partial_run(log, out_dir: Path) -> typer.Exit:
    """A run stopped by a write error: metrics.json ("partial": true) and the figures of the steps
    recorded, when they can be written; the one line; exit code 3."""
    kept = "no metrics.json (no step recorded)"
    if log.n_steps:
        try:
            write_run_outputs(log, out_dir)
            kept = 'metrics.json of the recorded steps ("partial": true)'
        except WriteError as exc:
            kept = f"no metrics.json or figures ({exc})"
    return _fail(f"{log.metadata['stopped']}; {kept} in {out_dir}", code=WRITE_ERROR_EXIT_CODE)


def experiment(
    seeds: Annotated[
        str,
        typer.Option(
            "--seeds",
            help="Seeds: a range 1000-1019, a list 3,5,8, or both (0-3,10). "
            "Tune on seeds < 1000, report on seeds >= 1000.",
        ),
    ] = "1000-1019",
    fusion: Annotated[
        str, typer.Option("--fusion", help="Comma-separated fusion modes.")
    ] = "single,nbc,wnbc,coop,oracle",
    formation: Annotated[
        str, typer.Option("--formation", help="Comma-separated formations: line, spread, split.")
    ] = "line",
    steps: Annotated[
        int | None,
        typer.Option(
            "--steps", help=f"Time steps per run (default: config, else {_DEFAULTS.steps})."
        ),
    ] = None,
    robots: Annotated[
        int | None,
        typer.Option(
            "--robots", help=f"Robots per run (default: config, else {_DEFAULTS.world.n_robots})."
        ),
    ] = None,
    particles: Annotated[
        int | None,
        typer.Option(
            "--particles",
            help=f"Particles per robot (default: config, else "
            f"{_DEFAULTS.agent.filter.n_particles}).",
        ),
    ] = None,
    config_file: Annotated[
        Path | None, typer.Option("--config", help="Base RunConfig TOML file.")
    ] = None,
    out: Annotated[
        Path,
        typer.Option(
            "--out", help="Output folder (results.csv, results.md, one run folder per run)."
        ),
    ] = Path("runs/experiment"),
    jobs: Annotated[int, typer.Option("--jobs", help="Parallel runs (spawned processes).")] = 1,
    map_paths: Annotated[
        str | None,
        typer.Option(
            "--map",
            help="Comma-separated map files: the matrix on each, one block of rows per map "
            "(default: the config's map, else the shipped city).",
        ),
    ] = None,
    models: Annotated[
        str | None,
        typer.Option(
            "--model",
            help="Comma-separated classifier models, one per --map (without --map: one, for the "
            "config's map; default: the config's model).",
        ),
    ] = None,
    initial_pose: InitialPoseOption = None,
    initial_sigma: InitialSigmaOption = None,
    start_region: StartRegionOption = None,
) -> None:
    """Run maps x formations x fusion modes x seeds; write results.csv and results.md."""
    from rich.console import Console

    need_file(config_file, "config file")
    maps = _experiment_maps(map_paths, models)
    start = start_changes(initial_pose, initial_sigma, start_region)
    modes = [m.strip() for m in fusion.split(",") if m.strip()]
    formations = [f.strip() for f in formation.split(",") if f.strip()]
    try:
        seed_list = parse_seeds(seeds)
    except ValueError as exc:
        raise _fail(f"--seeds: {exc}") from None
    if jobs < 1:
        raise _fail(f"--jobs must be >= 1, got {jobs}")
    bad = [f for f in formations if f not in FORMATION_PRESETS]
    if bad or not formations or len(set(formations)) != len(formations):
        raise _fail(
            f"--formation must list distinct formations of {', '.join(FORMATION_PRESETS)}, got "
            f"{formation!r}"
        )
    if not modes or len(set(modes)) != len(modes):
        raise _fail(f"--fusion must list distinct modes, got {fusion!r}")
    try:
        base = build_config(
            config_file, robots, steps, None, None, None, None, particles, start=start
        )
        for mode in modes:
            base.replace(**{"agent.fusion.mode": mode})
        if maps is None and models is not None:  # one model for the config's (or default) map
            base = base.replace(model_path=models.strip())
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    for _, map_path, model in maps or [(None, base.map_path, base.model_path)]:
        check_start_on_map(base.replace(map_path=map_path, model_path=model))
    console = Console()
    n_maps = len(maps) if maps else 1
    console.print(
        f"{n_maps} map(s) x {len(formations)} formation(s) x {len(modes)} fusion mode(s) x "
        f"{len(seed_list)} seed(s) ({seeds}) = "
        f"{n_maps * len(formations) * len(modes) * len(seed_list)} runs"
    )

    def done(row: dict) -> None:
        console.print(
            f"{row['map']} {row['formation']:>6} {row['fusion']:>7} seed {row['seed']:>4}: "
            f"mean error {fmt(row['mean_error_m'])} m, lost {row['lost_robots']}, converged "
            f"{row['converged_count']}/{row['n_robots']} ({row['wall_time_s']} s)"
        )

    try:
        run_experiment(base, seed_list, modes, formations, out, jobs=jobs, on_done=done, maps=maps)
    except WriteError as exc:  # a full disk: the file and the step (the rows so far are kept)
        raise _fail(str(exc), code=WRITE_ERROR_EXIT_CODE) from None
    console.print((out / "results.md").read_text(encoding="utf-8"))
    console.print(f"wrote {out / 'results.csv'} and {out / 'results.md'}")


def _experiment_maps(map_paths: str | None, models: str | None):
    """[(label, map path, model path or None)] of --map / --model (None without --map, where
    --model is one model for the config's map); the label is the map file's stem. Exits with code
    2 on a missing file or a --model count that does not match."""
    if map_paths is None:
        if models is not None:
            model_list = [p.strip() for p in models.split(",") if p.strip()]
            if len(model_list) != 1:
                raise _fail(f"--model: {len(model_list)} model(s) for the one map (no --map)")
            need_file(Path(model_list[0]), "model file")
        return None
    paths = [Path(p.strip()) for p in map_paths.split(",") if p.strip()]
    model_list = [Path(p.strip()) for p in models.split(",") if p.strip()] if models else []
    if not paths:
        raise _fail(f"--map {map_paths!r}: no map file")
    if model_list and len(model_list) != len(paths):
        raise _fail(f"--model: {len(model_list)} model(s) for {len(paths)} map(s)")
    for path in paths:
        need_file(path, "map file")
    for path in model_list:
        need_file(path, "model file")
    labels = [path.stem for path in paths]
    if len(set(labels)) != len(labels):
        raise _fail(f"--map: two maps share a file name ({', '.join(labels)})")
    return [
        (label, str(path), str(model_list[k]) if model_list else None)
        for k, (label, path) in enumerate(zip(labels, paths))
    ]


def register(app: typer.Typer) -> None:
    """Add this module's commands to the top-level app."""
    app.command("sim")(sim)
    app.command("report")(report)
    app.command("experiment")(experiment)
