"""Top-level `swarm` commands of the distributed swarm: `run`, `world`, `agent`, `router`."""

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
    ScenarioOption,
    SecureOption,
    SeedOption,
    StartRegionOption,
    StepsOption,
    need_file,
    prepare_run_folder,
    resolve_run,
    secure_profile,
    secure_swarm_id,
    start_changes,
    summary_table,
)
from deploy.cli.common import fail as _fail
from deploy.cli.live_options import LiveOption, NoImagesOption, checked_live_port
from deploy.config import ConfigError, RunConfig, load_config, load_scenario
from deploy.runtime.agent_cli import main as agent_main
from deploy.runtime.fault_proxy import FaultScriptError, load_fault_script
from protocol import ProtocolError, check_swarm_id

_ENDPOINT_HELP = "tcp/HOST:PORT"
PeriodOption = Annotated[
    float | None,
    typer.Option(
        "--period-s", help="realtime: wall-clock step period [s] (default: world.time_step_s)."
    ),
]


def _check_swarm_id(swarm_id: str) -> str:
    try:
        return check_swarm_id(swarm_id)
    except ProtocolError as error:
        raise _fail(f"--swarm-id: {error.message}") from None


def _check_endpoints(
    endpoints: list[str], option: str, listen: bool, secure: Path | None = None
) -> list[str]:
    """Valid endpoints; ``tls/`` exactly when --secure is given (no silent plain-TCP fallback)."""
    # lazy import: loads zenoh only when this command runs (swarm start-up time)
    from protocol.zenoh_config import ZenohConfigError, check_endpoint

    try:
        checked = [check_endpoint(e, listen=listen) for e in endpoints]
    except ZenohConfigError as error:
        raise _fail(f"{option}: {error}") from None
    for endpoint in checked:
        if secure is not None and not endpoint.startswith("tls/"):
            raise _fail(
                f"{option} {endpoint}: --secure uses tls/ endpoints only "
                f"(tls/{endpoint.split('/', 1)[1]})"
            )
        if secure is None and endpoint.startswith("tls/"):
            raise _fail(f"{option} {endpoint}: a tls/ endpoint needs --secure DIR (certificates)")
    return checked


def _config(config_file: Path | None, seed: int | None, steps: int | None) -> RunConfig:
    need_file(config_file, "config file")
    try:
        config = load_config(config_file)
        changes = {k: v for k, v in (("seed", seed), ("steps", steps)) if v is not None}
        return config.replace(**changes) if changes else config
    except ConfigError as error:
        raise _fail(str(error)) from None


def run(
    robots: Annotated[
        int | None, typer.Option("--robots", help="Number of robots n (one OS process each).")
    ] = None,
    steps: StepsOption = None,
    seed: SeedOption = None,
    fusion: Annotated[
        str | None,
        typer.Option(
            "--fusion",
            help="single | nbc | wnbc | coop (default: config, else coop; oracle: `swarm sim` "
            "only).",
        ),
    ] = None,
    particles: ParticlesOption = None,
    map_path: MapOption = None,
    model: ModelOption = None,
    config_file: ConfigOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Run folder (default runs/run_<fusion>_seed<S>)."),
    ] = None,
    mode: Annotated[
        str, typer.Option("--mode", help="lockstep (reproduces `swarm sim`) | realtime (period T).")
    ] = "lockstep",
    period_s: PeriodOption = None,
    swarm_id: Annotated[
        str | None, typer.Option("--swarm-id", help="Swarm id [a-z0-9_-] (default: random).")
    ] = None,
    scenario: ScenarioOption = None,
    formation: FormationOption = None,
    initial_pose: InitialPoseOption = None,
    initial_sigma: InitialSigmaOption = None,
    start_region: StartRegionOption = None,
    lease_s: Annotated[
        float | None,
        typer.Option("--lease-s", help="Zenoh link lease [s] (dead-link detection)."),
    ] = None,
    live: LiveOption = None,
    no_images: NoImagesOption = False,
    secure: SecureOption = None,
    faults: Annotated[
        Path | None,
        typer.Option(
            "--faults",
            help="Fault script (TOML): every link through the seeded fault proxy (latency, "
            "jitter, bandwidth, stalls, resets).",
        ),
    ] = None,
    topology: Annotated[
        str,
        typer.Option(
            "--topology",
            help="peer (a full mesh) | router (a `swarm router`, agents as its zenoh clients) | "
            "auto: a router above 10 robots (docs/deploy.md, Topology).",
        ),
    ] = "auto",
) -> None:
    """Run the swarm distributed: one world process + one process per robot, over Zenoh on loopback.

    Peer mode, no router, multicast scouting off, free 127.0.0.1 ports. Prints the swarm id and the
    world endpoint (for `swarm link ...` from another terminal), shows a progress bar, and writes
    the same run folder as `swarm sim` (+ logs/ with one log per process). In lockstep mode the
    result equals `swarm sim` with the same config and seed. Ctrl-C stops every process. A file of
    the run folder that cannot be written (disk full) stops the run: one line, exit code 3, the
    steps recorded are kept (metrics.json "partial": true).

    Example: swarm run --robots 5 --steps 100 --particles 500
    """
    import json

    from rich.console import Console

    # lazy import: loads cv2, mcap, zenoh only when this command runs (swarm start-up time)
    from deploy.runtime.launcher import TOPOLOGIES, launch
    from deploy.runtime.world_process import MODES

    if mode not in MODES:
        raise _fail(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    if topology not in TOPOLOGIES:
        raise _fail(f"--topology must be one of {', '.join(TOPOLOGIES)}, got {topology!r}")
    if faults is not None and topology == "router":
        raise _fail(
            "--faults puts the fault proxy into a peer mesh: use it without --topology router"
        )
    _check_period(period_s, mode)
    live_port = checked_live_port(live)
    if swarm_id is not None:
        _check_swarm_id(swarm_id)
    swarm_id = secure_swarm_id(secure, swarm_id)
    start = start_changes(initial_pose, initial_sigma, start_region)
    run_options = (config_file, robots, steps, seed, map_path, model, fusion, particles)
    config, events = resolve_run(*run_options, scenario, formation, start)
    if config.agent.fusion.mode == "oracle":
        raise _fail(
            "--fusion oracle needs ground truth, which robots never receive in a distributed run; "
            "use `swarm sim --fusion oracle` for that baseline"
        )
    from deploy.run_setup import load_city, load_classifier

    try:  # here, not in n agent processes: a bad map or model is one clear line
        load_classifier(config, load_city(config))
    except (ValueError, OSError) as error:  # ConfigError, MapError, a file that is not a model
        raise _fail(str(error)) from None
    for name in ["world"] + [
        f"robot-{i}" for i in range(config.world.n_robots)
    ]:  # every identity, up front
        secure_profile(secure, name, swarm_id, config.world.n_robots)
    if faults is not None:
        try:
            load_fault_script(faults)
        except FaultScriptError as error:
            raise _fail(str(error)) from None
    out_dir = prepare_run_folder(out, "run", config, events)
    started = time.perf_counter()
    try:
        code = launch(
            config,
            out_dir,
            mode=mode,
            swarm_id=swarm_id,
            scenario=scenario,
            lease_s=lease_s,
            period_s=period_s,
            secure_dir=secure.resolve() if secure else None,
            faults=faults.resolve() if faults else None,
            live_port=live_port,
            images=not no_images,
            topology=topology,
        )
    except RuntimeError as error:  # the fault proxy, the router or the agent fork server
        raise _fail(str(error), code=1) from None
    if code != 0:
        raise typer.Exit(code=code)
    metrics_path = out_dir / "metrics.json"
    if not metrics_path.is_file():
        raise _fail(
            f"the world process wrote no {metrics_path}; see {out_dir / 'logs' / 'world.log'}",
            code=1,
        )
    metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
    console = Console()
    console.print(
        summary_table(
            metrics,
            f"swarm run ({mode}): {config.agent.fusion.mode}, seed {config.seed}, "
            f"{config.world.n_robots} robots, {metrics['steps']} steps",
        )
    )
    elapsed = time.perf_counter() - started
    console.print(f"wall time {elapsed:.1f} s; run folder {out_dir}")


def _default_endpoint(host_port: str, secure: Path | None) -> str:
    return f"{'tcp' if secure is None else 'tls'}/{host_port}"


def _check_period(period_s: float | None, mode: str) -> None:
    if period_s is None:
        return
    if mode != "realtime":
        raise _fail(
            f"--period-s sets the realtime step period: it needs --mode realtime (got --mode "
            f"{mode})"
        )
    if not 0 < period_s < float("inf"):
        raise _fail(f"--period-s must be a positive number of seconds, got {period_s}")


def world(
    listen: Annotated[
        list[str] | None,
        typer.Option(
            "--listen",
            help=f"Endpoint to listen on ({_ENDPOINT_HELP}; default tcp/127.0.0.1:7447, tls/ with "
            f"--secure).",
        ),
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option("--connect", help="Endpoint to connect to (e.g. a router)."),
    ] = None,
    swarm_id: Annotated[
        str | None,
        typer.Option(
            "--swarm-id",
            help="Swarm id [a-z0-9_-] (default: 'default', or the --secure directory's).",
        ),
    ] = None,
    config_file: Annotated[
        Path | None, typer.Option("--config", help="RunConfig TOML file.")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Run seed (overrides the config).")
    ] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", help="Time steps K (overrides the config).")
    ] = None,
    mode: Annotated[str, typer.Option("--mode", help="lockstep | realtime.")] = "lockstep",
    step_timeout_s: Annotated[
        float,
        typer.Option(
            "--step-timeout-s", help="lockstep: longest wait for one step's estimates [s]."
        ),
    ] = 30.0,
    period_s: PeriodOption = None,
    start_timeout_s: Annotated[
        float, typer.Option("--start-timeout-s", help="Wait this long for all agents [s].")
    ] = 120.0,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Run folder (default runs/run_<fusion>_seed<S>)."),
    ] = None,
    scenario: Annotated[
        Path | None, typer.Option("--scenario", help="Link-event scenario TOML.")
    ] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file.")
    ] = None,
    lease_s: Annotated[
        float | None, typer.Option("--lease-s", help="Zenoh link lease [s].")
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress", help="Print PROGRESS lines on stdout (for `swarm run`).")
    ] = False,
    live: LiveOption = None,
    no_images: NoImagesOption = False,
    secure: SecureOption = None,
) -> None:
    """The world process: simulates robots and sensors, publishes frames, collects estimates,
    records."""
    # lazy import: loads cv2, mcap, zenoh only when this command runs (swarm start-up time)
    from deploy.runtime.world_process import MODES, WorldOptions, run_world

    if mode not in MODES:
        raise _fail(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    for value, name in (
        (step_timeout_s, "--step-timeout-s"),
        (start_timeout_s, "--start-timeout-s"),
    ):
        if not value > 0:
            raise _fail(f"{name} must be > 0, got {value}")
    _check_period(period_s, mode)
    need_file(zenoh_config, "zenoh config file")
    need_file(scenario, "scenario file")
    config = _config(config_file, seed, steps)
    swarm_id = secure_swarm_id(secure, swarm_id) or "default"
    profile = secure_profile(secure, "world", _check_swarm_id(swarm_id), config.world.n_robots)
    listen = listen or [_default_endpoint("127.0.0.1:7447", secure)]
    try:
        events = load_scenario(scenario, config.world.n_robots, config.steps) if scenario else []
    except ConfigError as error:
        raise _fail(str(error)) from None
    options = WorldOptions(
        swarm_id=_check_swarm_id(swarm_id),
        listen=tuple(_check_endpoints(listen, "--listen", True, secure)),
        connect=tuple(_check_endpoints(connect or [], "--connect", False, secure)),
        mode=mode,
        step_timeout_s=step_timeout_s,
        period_s=period_s,
        start_timeout_s=start_timeout_s,
        out_dir=out,
        progress=progress,
        zenoh_config_file=str(zenoh_config) if zenoh_config else None,
        lease_s=lease_s,
        images=not no_images,
        live_port=checked_live_port(live),
        secure=profile,
    )
    code = run_world(options, config, events)
    if code != 0:
        raise typer.Exit(code=code)


def agent(ctx: typer.Context) -> None:
    """One robot process: classifier, gossip over Zenoh, WNBC fusion, particle filter.

    Options (--id, --connect, --listen, --swarm-id, --config, ...): `swarm agent --help`; they are
    defined in deploy/runtime/agent_cli.py, which `python -m deploy agent` runs without typer."""

    code = agent_main(list(ctx.args))
    if code != 0:
        raise typer.Exit(code=code)


def router(
    listen: Annotated[
        list[str] | None,
        typer.Option(
            "--listen",
            help=f"Endpoint to listen on ({_ENDPOINT_HELP}; default tcp/0.0.0.0:7447, tls/ with "
            f"--secure).",
        ),
    ] = None,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Other routers to connect to.")
    ] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file.")
    ] = None,
    secure: SecureOption = None,
) -> None:
    """A Zenoh router (for robots on several machines); runs until Ctrl-C."""
    import zenoh

    # lazy import: loads zenoh only when this command runs (swarm start-up time)
    from deploy.runtime.node_common import SESSION_CLOSED_LINE, install_stop_signals, make_logger
    from protocol.zenoh_config import ZenohConfigError, make_router_config

    need_file(zenoh_config, "zenoh config file")
    profile = secure_profile(secure, "router")
    listen = listen or [_default_endpoint("0.0.0.0:7447", secure)]
    log = make_logger("router")
    try:
        zconfig = make_router_config(
            _check_endpoints(listen, "--listen", True, secure),
            _check_endpoints(connect or [], "--connect", False, secure),
            zenoh_config,
            secure=profile,
        )
    except ZenohConfigError as error:
        raise _fail(str(error)) from None
    stop = install_stop_signals()
    with zenoh.open(zconfig) as session:
        log.info(
            "zenoh router %s listening on %s; Ctrl-C to stop", session.zid(), ", ".join(listen)
        )
        while not stop.wait(0.5):
            pass
    log.info(SESSION_CLOSED_LINE)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the top-level app."""
    app.command("run")(run)
    app.command("world")(world)
    app.command(
        "agent",
        context_settings={
            "allow_extra_args": True,
            "ignore_unknown_options": True,
            "help_option_names": [],
        },
    )(agent)
    app.command("router")(router)
