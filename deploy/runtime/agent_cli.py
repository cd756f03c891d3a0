"""`swarm agent` / `python -m deploy agent`: the command line of one robot process, without typer.

An agent is meant for a small board, so its process loads only what it runs: argparse here instead
of typer (typer pulls in click, rich and pydantic: 13 MiB of an agent's RSS, issue 9). The typer app
forwards `swarm agent ARGS` here unchanged and ``python -m deploy agent`` (how the launcher starts
agents) comes here without loading typer at all; this module is the one definition of the options.
Bad arguments -> one ``error: ...`` line on stderr and exit code 2, like the other `swarm` commands.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

USAGE_ERROR = 2
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class AgentUsageError(Exception):
    """A bad command-line value (printed as one ``error:`` line, exit code 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's usage + message -> our one line
        raise AgentUsageError(f"{message} (see `swarm agent --help`)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="swarm agent",
        description="One robot process: classifier, gossip over Zenoh, WNBC fusion, "
        "particle filter.",
    )
    p.add_argument("--id", dest="robot_id", type=int, required=True, help="Robot id i in 0..n-1.")
    p.add_argument(
        "--connect", action="append", help="World (or router) endpoint (tcp/HOST:PORT); repeatable."
    )
    p.add_argument(
        "--listen",
        action="append",
        help="Endpoint this agent listens on, for the other agents (default: a free port).",
    )
    p.add_argument(
        "--client",
        action="store_true",
        help="Zenoh client mode: one session to the router named by --connect, no listening "
        "port (the routed topology of larger swarms; docs/deploy.md).",
    )
    p.add_argument(
        "--swarm-id", help="Swarm id [a-z0-9_-] (default: 'default', or the --secure directory's)."
    )
    p.add_argument(
        "--config", dest="config_file", type=Path, help="RunConfig TOML file (same as the world's)."
    )
    p.add_argument("--seed", type=int, help="Run seed (overrides the config).")
    p.add_argument("--model", type=Path, help="Classifier model (overrides the config).")
    p.add_argument("--map", dest="map_path", type=Path, help="Map file (overrides the config).")
    p.add_argument("--zenoh-config", type=Path, help="Zenoh JSON5 config file.")
    p.add_argument("--lease-s", type=float, help="Zenoh link lease [s].")
    p.add_argument(
        "--world-timeout-s",
        type=float,
        default=120.0,
        help="Give up if no world appears within this [s].",
    )
    p.add_argument(
        "--secure",
        type=Path,
        help="Certificate directory of `swarm certs init`: tls/ only, mutual TLS, access control.",
    )
    return p


def _secure(directory: Path | None, robot_id: int, swarm_id: str | None, n_robots: int):
    """(swarm id, SecureProfile or None) of a --secure agent: the directory's swarm id (a --swarm-id
    must match it) and robot-<id>'s identity; any certificate problem is one usage error naming the
    file, never a fallback to plain TCP."""
    if directory is None:
        return swarm_id or "default", None
    # lazy import: before the big imports: malloc is tuned first (deploy/runtime/agent_memory.py)
    from deploy.runtime.certs import ACL_FILE, CertError, load_identity, read_swarm_of

    try:
        known, _ = read_swarm_of(directory)
        if swarm_id is not None and swarm_id != known:
            raise AgentUsageError(
                f"--secure: {directory / ACL_FILE}: the ACL is for swarm {known!r}, not "
                f"--swarm-id {swarm_id!r}"
            )
        return known, load_identity(directory, f"robot-{robot_id}", known, n_robots).profile()
    except CertError as error:
        raise AgentUsageError(f"--secure: {error}") from None


def _need_file(path: Path | None, what: str) -> None:
    if path is not None and path.is_dir():
        raise AgentUsageError(f"{path}: {what} expected, got a directory")
    if path is not None and not path.is_file():
        raise AgentUsageError(f"{path}: {what} not found")


def resolve(args: argparse.Namespace):
    """Checked (AgentOptions, RunConfig) from parsed arguments; AgentUsageError on a bad value."""
    # lazy import: before the big imports: malloc is tuned first (deploy/runtime/agent_memory.py)
    from deploy.config import ConfigError, load_config
    from deploy.runtime.agent_process import AgentOptions
    from protocol import ProtocolError, check_swarm_id
    from protocol.zenoh_config import ZenohConfigError, check_endpoint

    for path, what in (
        (args.config_file, "config file"),
        (args.model, "model file"),
        (args.map_path, "map file"),
        (args.zenoh_config, "zenoh config file"),
    ):
        _need_file(path, what)
    try:
        config = load_config(args.config_file)
        changes = {
            k: v
            for k, v in (
                ("seed", args.seed),
                ("model_path", args.model and str(args.model)),
                ("map_path", args.map_path and str(args.map_path)),
            )
            if v is not None
        }
        config = config.replace(**changes) if changes else config
    except ConfigError as error:
        raise AgentUsageError(str(error)) from None
    if not 0 <= args.robot_id < config.world.n_robots:
        raise AgentUsageError(
            f"--id {args.robot_id} is outside the swarm (0..{config.world.n_robots - 1})"
        )
    if not args.world_timeout_s > 0:
        raise AgentUsageError(f"--world-timeout-s must be > 0, got {args.world_timeout_s}")
    if args.swarm_id is not None:
        try:
            check_swarm_id(args.swarm_id)
        except ProtocolError as error:
            raise AgentUsageError(f"--swarm-id: {error.message}") from None
    swarm_id, profile = _secure(args.secure, args.robot_id, args.swarm_id, config.world.n_robots)
    scheme = "tcp" if args.secure is None else "tls"
    connect, listen = args.connect or [], args.listen or []
    if args.client and listen:
        raise AgentUsageError("--client opens no listening port: leave out --listen")
    if not connect and not listen:
        connect = [DEFAULT_CONNECT.replace("tcp/", f"{scheme}/", 1)]
    if not listen and not args.client:
        # other agents must be able to connect to us directly (a router does not relay between
        # peers):
        # listen on a port the OS picks; zenoh's gossip scouting tells the others where
        loopback = all(
            e.split("/", 1)[-1].startswith(("127.", "localhost:", "[::1]:")) for e in connect
        )
        listen = [f"{scheme}/127.0.0.1:0" if loopback else f"{scheme}/0.0.0.0:0"]
    checked = {}
    for option, endpoints, is_listen in (("--connect", connect, False), ("--listen", listen, True)):
        try:
            checked[option] = tuple(check_endpoint(e, listen=is_listen) for e in endpoints)
        except ZenohConfigError as error:
            raise AgentUsageError(f"{option}: {error}") from None
        for endpoint in checked[
            option
        ]:  # tls/ exactly when --secure is given (no plain-TCP fallback)
            if args.secure is not None and not endpoint.startswith("tls/"):
                raise AgentUsageError(
                    f"{option} {endpoint}: --secure uses tls/ endpoints only "
                    f"(tls/{endpoint.split('/', 1)[1]})"
                )
            if args.secure is None and endpoint.startswith("tls/"):
                raise AgentUsageError(
                    f"{option} {endpoint}: a tls/ endpoint needs --secure DIR (certificates)"
                )
    options = AgentOptions(
        robot_id=args.robot_id,
        swarm_id=swarm_id,
        connect=checked["--connect"],
        listen=checked["--listen"],
        zenoh_config_file=str(args.zenoh_config) if args.zenoh_config else None,
        lease_s=args.lease_s,
        world_timeout_s=args.world_timeout_s,
        secure=profile,
        zenoh_mode="client" if args.client else "peer",
    )
    return options, config


def main(argv: list[str]) -> int:
    """Parse, check, run one agent; the process exit code."""
    # lazy import: before the big imports: malloc is tuned first (deploy/runtime/agent_memory.py)
    from deploy.runtime.agent_memory import builtin_hashes, tune_malloc

    tune_malloc()  # both before the big imports (deploy/runtime/agent_memory.py)
    builtin_hashes()
    try:
        options, config = resolve(build_parser().parse_args(argv))
    except AgentUsageError as error:
        print(f"error: {error}", file=sys.stderr)
        return USAGE_ERROR
    from deploy.runtime.agent_process import run_agent

    return run_agent(options, config)
