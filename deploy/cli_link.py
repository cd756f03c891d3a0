"""`swarm link ...`: inject link failures into a running swarm (cut, restore, partition, heal, list, play).

Each command sends one LinkCommand to the world's link-control queryable (``deploy.link_client``) and
prints its LinkReply. The endpoint and swarm id default to ``SWARM_CONNECT`` / ``SWARM_ID`` (as printed
by `swarm run`). Exit codes: 0 done, 1 the world rejected the command, 2 bad syntax, 3 no world answered.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer

app = typer.Typer(no_args_is_help=True, help="Inject link failures into a running swarm.")

EXIT_REJECTED, EXIT_SYNTAX, EXIT_NO_ANSWER = 1, 2, 3
_WORDS = {"ignore_unknown_options": True}   # so that `cut -1 2` reaches our parser (clear message) as words

SwarmIdOption = Annotated[Optional[str], typer.Option(
    "--swarm-id", envvar="SWARM_ID", help="Swarm id (default: $SWARM_ID, printed by `swarm run`).")]
ConnectOption = Annotated[Optional[str], typer.Option(
    "--connect", envvar="SWARM_CONNECT", help="World endpoint tcp/HOST:PORT (default: $SWARM_CONNECT).")]
TimeoutOption = Annotated[float, typer.Option("--timeout-s", help="Wait this long for the world's reply [s].")]
ZenohConfigOption = Annotated[Optional[Path], typer.Option("--zenoh-config", help="Zenoh JSON5 config file.")]


class _Target:
    """Where to send: checked swarm id, endpoint, timeout, zenoh config file."""

    def __init__(self, swarm_id: Optional[str], connect: Optional[str], timeout_s: float,
                 zenoh_config: Optional[Path]) -> None:
        from protocol import ProtocolError, check_swarm_id
        from protocol.zenoh_config import ZenohConfigError, check_endpoint
        if swarm_id is None:
            raise _fail("no swarm id: pass --swarm-id or export SWARM_ID (printed by `swarm run`)")
        if connect is None:
            raise _fail("no world endpoint: pass --connect tcp/HOST:PORT or export SWARM_CONNECT")
        try:
            self.swarm_id = check_swarm_id(swarm_id)
        except ProtocolError as error:
            raise _fail(f"--swarm-id: {error.message}") from None
        try:
            self.endpoint = check_endpoint(connect, listen=False)
        except ZenohConfigError as error:
            raise _fail(f"--connect: {error}") from None
        if not 0 < timeout_s <= 600:
            raise _fail(f"--timeout-s must be in (0, 600], got {timeout_s}")
        if zenoh_config is not None and not zenoh_config.is_file():
            raise _fail(f"{zenoh_config}: zenoh config file not found")
        self.timeout_s = timeout_s
        self.zenoh_config = str(zenoh_config) if zenoh_config else None

    def send(self, command):
        """The world's LinkReply; a missing world is one line and exit code 3."""
        from deploy.link_client import LinkClientError, send_link_command
        try:
            return send_link_command(self.endpoint, self.swarm_id, command, timeout_s=self.timeout_s,
                                     zenoh_config_file=self.zenoh_config)
        except LinkClientError as error:
            raise _fail(f"no swarm {self.swarm_id!r} answered at {self.endpoint} within {self.timeout_s:g} s "
                        f"({_reason(error)})", EXIT_NO_ANSWER) from None


def _reason(error: Exception) -> str:
    text = str(error)
    if text.startswith("no world"):
        return "is `swarm run` / `swarm world` running with that --swarm-id?"
    return text.splitlines()[0].split(" at /", 1)[0].strip()[:300]   # zenoh appends its source location


def _fail(message: str, code: int = EXIT_SYNTAX) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=code)


def _event(action: str, words: list[str]):
    from deploy.link_events import LinkSyntaxError, parse_cli_event
    try:
        return parse_cli_event(action, words)
    except LinkSyntaxError as error:
        raise _fail(f"swarm link {action}: {error}") from None


def _robot_ids(reply) -> list[int]:
    return sorted({r for component in reply.components for r in component})


def _command(event, target: _Target):
    """The LinkCommand of ``event`` (a one-group partition asks the world for its robots first)."""
    from deploy.link_events import LinkSyntaxError, link_command, list_command
    robot_ids = None
    if event.action == "partition" and len(event.groups) == 1:
        robot_ids = _robot_ids(target.send(list_command(target.swarm_id)))
    try:
        return link_command(event, target.swarm_id, robot_ids)
    except LinkSyntaxError as error:
        raise _fail(f"swarm link {event.action}: {error}") from None


def _print_reply(reply, target: _Target, action: str) -> None:
    from rich.console import Console
    from rich.markup import escape
    console = Console()
    groups = " | ".join(str(list(g)) for g in reply.partition_groups)
    cuts = ", ".join(f"{i}-{j}" for i, j in reply.cut_pairs)
    overrides = "; ".join(p for p in (f"cuts {cuts}" if cuts else "", f"partition {groups}" if groups else "") if p)
    now = reply.applies_from_step - 1
    if action == "list":
        where = f"world at step {now}" if reply.components else "world not stepping yet"
        console.print(f"swarm [bold]{reply.swarm_id}[/] at {target.endpoint}: {where}")
    else:
        console.print(f"[bold]{action}[/] applies from step [bold]{reply.applies_from_step}[/] "
                      f"(swarm {reply.swarm_id} at {target.endpoint})")
    console.print(f"  components (step {max(now, 0)}): "
                  + (" ".join(str(list(c)) for c in reply.components) or "- (the world has not started)"))
    console.print(f"  links: {', '.join(f'{i}-{j}' for i, j in reply.edges) or 'none'}")
    console.print(f"  overrides: {overrides or 'none'}")
    if not reply.ok:
        console.print(f"  [red]{escape(reply.message)}[/]")


def _send_and_print(action: str, words: list[str], target: _Target) -> None:
    from deploy.link_events import list_command
    command = list_command(target.swarm_id) if action == "list" else _command(_event(action, words), target)
    reply = target.send(command)
    _print_reply(reply, target, action)
    if not reply.ok:
        raise typer.Exit(code=EXIT_REJECTED)


@app.command("cut", context_settings=_WORDS)
def cut(i: Annotated[str, typer.Argument(help="Robot id I.")], j: Annotated[str, typer.Argument(help="Robot id J.")],
        swarm_id: SwarmIdOption = None, connect: ConnectOption = None, timeout_s: TimeoutOption = 5.0,
        zenoh_config: ZenohConfigOption = None) -> None:
    """Cut the link I-J (down whatever the distance) from the world's next step."""
    target = _Target(swarm_id, connect, timeout_s, zenoh_config)
    _send_and_print("cut", [i, j], target)


@app.command("restore", context_settings=_WORDS)
def restore(i: Annotated[str, typer.Argument(help="Robot id I.")], j: Annotated[str, typer.Argument(help="Robot id J.")],
            swarm_id: SwarmIdOption = None, connect: ConnectOption = None, timeout_s: TimeoutOption = 5.0,
            zenoh_config: ZenohConfigOption = None) -> None:
    """Restore the link I-J (it follows the range graph again, also across a partition)."""
    target = _Target(swarm_id, connect, timeout_s, zenoh_config)
    _send_and_print("restore", [i, j], target)


@app.command("partition", context_settings=_WORDS)
def partition(groups: Annotated[list[str], typer.Argument(help="Groups of robot ids, e.g. 0,1,2 3,4 "
                                                                 "(one group: the rest form the other).")],
              swarm_id: SwarmIdOption = None, connect: ConnectOption = None, timeout_s: TimeoutOption = 5.0,
              zenoh_config: ZenohConfigOption = None) -> None:
    """Split the swarm: links between different groups go down from the next step."""
    target = _Target(swarm_id, connect, timeout_s, zenoh_config)
    _send_and_print("partition", groups, target)


@app.command("heal")
def heal(swarm_id: SwarmIdOption = None, connect: ConnectOption = None, timeout_s: TimeoutOption = 5.0,
         zenoh_config: ZenohConfigOption = None) -> None:
    """Drop every cut and partition from the next step."""
    _send_and_print("heal", [], _Target(swarm_id, connect, timeout_s, zenoh_config))


@app.command("list")
def list_links(swarm_id: SwarmIdOption = None, connect: ConnectOption = None, timeout_s: TimeoutOption = 5.0,
               zenoh_config: ZenohConfigOption = None) -> None:
    """Show the world's step, comm graph, components and active overrides (changes nothing)."""
    _send_and_print("list", [], _Target(swarm_id, connect, timeout_s, zenoh_config))


@app.command("play")
def play(scenario: Annotated[Path, typer.Argument(help="Scenario TOML ([[event]] step = k, action = ...).")],
         swarm_id: SwarmIdOption = None, connect: ConnectOption = None, timeout_s: TimeoutOption = 5.0,
         zenoh_config: ZenohConfigOption = None,
         poll_s: Annotated[float, typer.Option("--poll-s", help="How often to ask the world its step [s].")] = 0.01,
         ) -> None:
    """Send a scenario's events to a running world, each when the world is at the step before it.

    Best effort: the world may move on between our look and our command; the step an event
    really applies from is printed ("late" when it is not the scenario's).
    """
    from rich.console import Console
    from rich.markup import escape

    from deploy.config import ConfigError
    from deploy.link_events import link_command, list_command
    from deploy.sim import load_scenario
    from protocol.limits import MAX_ROBOTS, MAX_STEP

    target = _Target(swarm_id, connect, timeout_s, zenoh_config)
    if not 0.001 <= poll_s <= 10:
        raise _fail(f"--poll-s must be in [0.001, 10], got {poll_s}")
    try:
        events = load_scenario(scenario, MAX_ROBOTS, MAX_STEP)
    except ConfigError as error:
        raise _fail(str(error)) from None
    late = 0
    for event in events:
        state = target.send(list_command(target.swarm_id))
        while state.applies_from_step < event.step:
            time.sleep(poll_s)
            state = target.send(list_command(target.swarm_id))
        reply = target.send(link_command(event, target.swarm_id, _robot_ids(state)))
        mark = "" if reply.applies_from_step == event.step else " [yellow](late)[/]"
        late += reply.applies_from_step != event.step
        Console().print(f"step {event.step}: {event.action} -> applies from step {reply.applies_from_step}{mark}"
                        + ("" if reply.ok else f" [red]rejected: {escape(reply.message)}[/]"))
        if not reply.ok:
            raise typer.Exit(code=EXIT_REJECTED)
    typer.echo(f"{len(events)} event(s) sent, {late} late")
