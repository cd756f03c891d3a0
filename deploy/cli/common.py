"""What `swarm sim` and `swarm run` share: option types (Annotated), config resolution, run folder,
summary.

Both commands take the same run options and resolve them the same way (``resolve_run``), so a
distributed run and the in-process reference start from the identical (config, events).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from deploy.config import ConfigError, RunConfig, load_config, load_scenario
from deploy.runs.metrics import fmt
from deploy.runs.run_folder import default_run_dir, write_run_config
from deploy.runtime.certs import ACL_FILE, CertError, load_identity, read_swarm_of
from world.city_map import MapError
from world.default_map import default_city
from world.map_file import load_map

# shown in --help: what a run uses when neither the option nor --config sets it
_DEFAULTS = RunConfig()
RobotsOption = Annotated[
    int | None,
    typer.Option(
        "--robots", help=f"Number of robots n (default: config, else {_DEFAULTS.world.n_robots})."
    ),
]
StepsOption = Annotated[
    int | None,
    typer.Option("--steps", help=f"Time steps K (default: config, else {_DEFAULTS.steps})."),
]
SeedOption = Annotated[
    int | None,
    typer.Option("--seed", help=f"Run seed (default: config, else {_DEFAULTS.seed})."),
]
MapOption = Annotated[
    Path | None,
    typer.Option("--map", help="Map file (.json or .geojson); default city if omitted."),
]
ModelOption = Annotated[
    Path | None,
    typer.Option("--model", help="Classifier model (.pt); shipped default if omitted."),
]
ParticlesOption = Annotated[
    int | None,
    typer.Option(
        "--particles",
        help=f"Particles per robot (default: config, else {_DEFAULTS.agent.filter.n_particles}).",
    ),
]
ConfigOption = Annotated[
    Path | None, typer.Option("--config", help="RunConfig TOML file (defaults if omitted).")
]
ScenarioOption = Annotated[
    Path | None, typer.Option("--scenario", help="Link-event scenario TOML ([[event]] tables).")
]
SecureOption = Annotated[
    Path | None,
    typer.Option(
        "--secure",
        help="Certificate directory of `swarm certs init`: tls/ only, mutual TLS, access control.",
    ),
]
FormationOption = Annotated[
    str | None,
    typer.Option(
        "--formation", help="Formation preset: line | spread | split (default: config, else line)."
    ),
]

InitialPoseOption = Annotated[
    list[str] | None,
    typer.Option(
        "--initial-pose",
        metavar="X,Y,YAW",
        help="What the robots know at the start, as AMCL's initial pose: X,Y,YAW [m, m, rad] for "
        "the formation (every robot), repeated once per robot for each its own, or `formation` "
        "for the world config's formation start (its route point, facing along the route). "
        "Default: the global start (config agent.start).",
    ),
]
InitialSigmaOption = Annotated[
    str | None,
    typer.Option(
        "--initial-sigma",
        metavar="XY_M,YAW_RAD",
        help="XY_M,YAW_RAD: standard deviations of --initial-pose (default 10,0.2).",
    ),
]
StartRegionOption = Annotated[
    str | None,
    typer.Option(
        "--start-region",
        metavar="BOX|POLYGON",
        help="The robots start somewhere in this region: xmin,ymin,xmax,ymax or a polygon "
        "x0,y0,x1,y1,x2,y2,... [m] (uniform over its free space).",
    ),
]


def _numbers(option: str, text: str, count: int | None = None) -> tuple[float, ...]:
    """Comma-separated finite numbers of an option; typer.Exit (one line) if not."""
    try:
        values = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        raise fail(f"{option} {text!r}: expected comma-separated numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise fail(f"{option} {text!r}: expected finite numbers")
    if count is not None and len(values) != count:
        raise fail(f"{option} {text!r}: expected {count} numbers, got {len(values)}")
    return values


def start_changes(
    initial_pose: list[str] | None, initial_sigma: str | None, start_region: str | None
) -> dict[str, object]:
    """The agent.start table of the start options ({} = the config's own); typer.Exit on a bad
    value (the map checks come later, agent.start.check_start)."""
    if initial_pose and start_region is not None:
        raise fail("give --initial-pose or --start-region, not both")
    if initial_sigma is not None and not initial_pose:
        raise fail("--initial-sigma needs --initial-pose")
    table: dict[str, object] = {}
    if initial_pose:
        table["kind"] = "pose"
        if initial_pose == ["formation"]:
            table["pose_source"] = "formation"
        else:
            poses = [list(_numbers("--initial-pose", p, 3)) for p in initial_pose]
            table["pose" if len(poses) == 1 else "poses"] = poses[0] if len(poses) == 1 else poses
    if initial_sigma is not None:
        xy, yaw = _numbers("--initial-sigma", initial_sigma, 2)
        if not (0 < xy <= 1e5 and 0 < yaw <= math.pi):
            raise fail(
                f"--initial-sigma {initial_sigma!r}: expected 0 < XY_M <= 100000 and "
                "0 < YAW_RAD <= pi"
            )
        table["sigma_xy_m"], table["sigma_yaw_rad"] = xy, yaw
    if start_region is not None:
        region = _numbers("--start-region", start_region)
        if not (len(region) == 4 or (len(region) >= 6 and len(region) % 2 == 0)):
            raise fail(
                f"--start-region {start_region!r}: expected xmin,ymin,xmax,ymax or a polygon "
                "x0,y0,x1,y1,x2,y2,... (>= 3 vertices)"
            )
        if len(region) == 4 and not (region[0] < region[2] and region[1] < region[3]):
            raise fail(f"--start-region {start_region!r}: expected xmin < xmax and ymin < ymax")
        table["kind"], table["region"] = "region", list(region)
    return table


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` on stderr; the caller raises the returned Exit."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=code)


def need_file(path: Path | None, what: str) -> None:
    """Exit with code 2 unless ``path`` is None or an existing file (a directory is named as
    such)."""
    if path is not None and path.is_dir():
        raise fail(f"{path}: {what} expected, got a directory")
    if path is not None and not path.is_file():
        raise fail(f"{path}: {what} not found")


def load_map_or_default(map_path: Path | None):
    """The CityMap of ``--map`` (the default city if None); a bad map file exits with code 2."""
    if map_path is None:
        return default_city()
    need_file(map_path, "map file")
    try:
        return load_map(map_path)
    except MapError as exc:
        raise fail(str(exc)) from None


def build_config(
    config_file: Path | None,
    robots: int | None,
    steps: int | None,
    seed: int | None,
    map_path: Path | None,
    model: Path | None,
    fusion: str | None,
    particles: int | None,
    formation: str | None = None,
    start: dict[str, object] | None = None,
) -> RunConfig:
    """The config file (or defaults) with the CLI options on top; ConfigError on bad values.
    ``start``: the agent.start table of the start options (start_changes), replacing the
    config's."""
    config = load_config(config_file)
    if formation is not None:
        config = config.with_formation(formation)
    changes: dict[str, object] = {}
    for key, value in (
        ("world.n_robots", robots),
        ("steps", steps),
        ("seed", seed),
        ("agent.fusion.mode", fusion),
        ("agent.filter.n_particles", particles),
    ):
        if value is not None:
            changes[key] = value
    if map_path is not None:
        changes["map_path"] = str(map_path)
    if model is not None:
        changes["model_path"] = str(model)
    if start:
        changes["agent.start"] = start
    return config.replace(**changes) if changes else config


def resolve_run(
    config_file,
    robots,
    steps,
    seed,
    map_path,
    model,
    fusion,
    particles,
    scenario,
    formation=None,
    start: dict[str, object] | None = None,
):
    """(RunConfig, link events) of the run options; a missing file or bad value exits with code
    2, before anything starts (the start knowledge is checked against the map here too)."""
    for path, what in (
        (config_file, "config file"),
        (map_path, "map file"),
        (model, "model file"),
        (scenario, "scenario file"),
    ):
        need_file(path, what)
    try:
        config = build_config(
            config_file, robots, steps, seed, map_path, model, fusion, particles, formation, start
        )
        events = load_scenario(scenario, config.world.n_robots, config.steps) if scenario else []
    except ConfigError as exc:
        raise fail(str(exc)) from None
    check_start_on_map(config)
    return config, events


def check_start_on_map(config: RunConfig) -> None:
    """Exit with code 2 (one line) unless the config's start knowledge fits its map."""
    # lazy import: run_setup loads cv2 (swarm start-up time)
    from deploy.run_setup import load_city, resolve_start

    if config.agent.start.kind == "global":
        return
    try:
        resolve_start(config, load_city(config))
    except (ValueError, MapError) as exc:
        raise fail(str(exc)) from None


def prepare_run_folder(out: Path | None, prefix: str, config: RunConfig, events: list) -> Path:
    """The run folder (``--out`` or the default) with its config.json; exits with code 2 if
    unwritable."""
    out_dir = out or default_run_dir(prefix, config)
    try:
        write_run_config(out_dir, config, events)
    except OSError as exc:
        raise fail(f"{out_dir}: cannot write run folder ({exc.strerror or exc})") from None
    return out_dir


def summary_table(metrics: dict, title: str):
    """A rich table of the per-robot errors and identification accuracy in ``metrics``."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(title))
    for column in (
        "robot",
        "final error [m]",
        "mean error [m] (2nd half)",
        "converged",
        "converged at step",
        "final status",
    ):
        table.add_column(escape(column), justify="right")  # "[m]" would be read as rich markup
    for robot in metrics["robots"]:
        table.add_row(
            f"R{robot['id']}",
            fmt(robot["final_error_m"]),
            fmt(robot["mean_error_m"]),
            "yes" if robot["converged"] else "no",
            "-" if robot["convergence_step"] is None else str(robot["convergence_step"]),
            robot.get("final_status") or "-",
        )
    ident = metrics["identification"]
    starts = list(dict.fromkeys(r.get("start") or "global" for r in metrics["robots"]))
    table.caption = (
        f"start: {'; '.join(starts) if len(starts) <= 2 else 'one initial pose per robot'}\n"
        f"mean {fmt(metrics['mean_error_m'])} m, median {fmt(metrics['median_error_m'])} m, "
        f"max final {fmt(metrics['max_final_error_m'])} m; identification single "
        f"{fmt(ident['single_accuracy'], 3)}, fused {fmt(ident['fused_accuracy'], 3)}; "
        f"lost robots (final > {fmt(metrics.get('lost_error_threshold_m'), 0)} m) "
        f"{metrics.get('lost_robots', 'n/a')}; consistency (99 % ellipse) "
        f"{fmt(metrics.get('consistency'), 2)}"
    )
    return table


def secure_profile(
    directory: Path | None,
    name: str,
    swarm_id: str | None = None,
    n_robots: int | None = None,
):
    """The SecureProfile of identity ``name`` in ``directory`` (None without --secure).

    Any problem (missing, expired or wrong-CA certificate, loose key permissions, an ACL of another
    swarm) is one line naming the file and exit code 2: never a fallback to plain TCP."""
    if directory is None:
        return None
    try:
        return load_identity(directory, name, swarm_id, n_robots).profile()
    except CertError as error:
        raise fail(f"--secure: {error}") from None


def secure_swarm_id(directory: Path | None, swarm_id: str | None) -> str | None:
    """The swarm id of a --secure run: the certificate directory's (``swarm_id`` must then
    match)."""
    if directory is None:
        return swarm_id
    try:
        known, _ = read_swarm_of(directory)
    except CertError as error:
        raise fail(f"--secure: {error}") from None
    if swarm_id is not None and swarm_id != known:
        raise fail(
            f"--secure: {Path(directory) / ACL_FILE}: the ACL is for swarm {known!r}, not "
            f"--swarm-id "
            f"{swarm_id!r}"
        )
    return known
