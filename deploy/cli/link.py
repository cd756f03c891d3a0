"""`swarm link ...`: inject link failures into a running swarm (cut, restore, partition, heal,
list, play).

Each command sends one LinkCommand to the world's link-control queryable
(``deploy.runtime.link_client``) and prints its LinkReply. The endpoint and swarm id default to
``SWARM_CONNECT`` / ``SWARM_ID`` (as printed by `swarm run`). Exit codes: 0 done, 1 the world
rejected the command, 2 bad syntax, 3 no world answered.

The options every command shares (--swarm-id, --connect, --timeout-s, --zenoh-config, --secure,
--at-step) are declared once, on the sub-app's callback; they may stand before the command or after
it (``swarm link cut 0 1 --at-step 50``: `_LinkGroup` moves them before it), and each command's
--help lists them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperCommand, TyperGroup

from deploy.cli.common import secure_profile, secure_swarm_id
from deploy.cli.usage_errors import UsageError
from deploy.config import ConfigError, load_scenario
from deploy.runtime.link_commands import (
    LinkSyntaxError,
    link_command,
    list_command,
    parse_cli_event,
)
from protocol import ProtocolError, check_swarm_id
from protocol.limits import MAX_ROBOTS, MAX_STEP

EXIT_REJECTED, EXIT_SYNTAX, EXIT_NO_ANSWER = 1, 2, 3
_WORDS = {
    "ignore_unknown_options": True
}  # so that `cut -1 2` reaches our parser (clear message) as words

SwarmIdOption = Annotated[
    str | None,
    typer.Option(
        "--swarm-id",
        envvar="SWARM_ID",
        help="Swarm id (default: $SWARM_ID, printed by `swarm run`).",
    ),
]
ConnectOption = Annotated[
    str | None,
    typer.Option(
        "--connect",
        envvar="SWARM_CONNECT",
        help="World endpoint tcp/HOST:PORT (default: $SWARM_CONNECT).",
    ),
]
TimeoutOption = Annotated[
    float, typer.Option("--timeout-s", help="Wait this long for the world's reply [s].")
]
ZenohConfigOption = Annotated[
    Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file.")
]
SecureDirOption = Annotated[
    Path | None,
    typer.Option(
        "--secure",
        envvar="SWARM_SECURE",
        help="Certificate directory (the operator identity; tls/ endpoint).",
    ),
]
AtStepOption = Annotated[
    int | None,
    typer.Option(
        "--at-step",
        min=1,
        help="World step the change applies from (default: the next step; a past step is "
        "rejected).",
    ),
]


class _LinkGroup(TyperGroup):
    """`swarm link`: the shared options (declared on the callback) may also follow the command."""

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        names = {opt for p in self.params for opt in p.opts if not getattr(p, "is_flag", False)}
        try:
            args = _shared_options_first(args, set(self.commands), names)
        except ValueError as error:
            raise UsageError(str(error), ctx) from None
        return super().parse_args(ctx, args)


def _shared_options_first(args: list[str], commands: set[str], names: set[str]) -> list[str]:
    """`args` with the shared options found after the command (``--name value`` or
    ``--name=value``, up to a ``--``) moved before it; everything else keeps its order.
    ValueError for an option without its value."""
    start = 0
    while start < len(args) and args[start] not in commands:
        start += 2 if args[start] in names else 1
    if start >= len(args):
        return args
    moved, kept, rest = [], [], args[start + 1 :]
    index = 0
    while index < len(rest):
        token = rest[index]
        if token == "--":
            kept.extend(rest[index:])
            break
        if token.split("=", 1)[0] in names:
            width = 1 if "=" in token else 2
            if index + width > len(rest):
                raise ValueError(f"Option '{token}' requires an argument")
            moved.extend(rest[index : index + width])
            index += width
        else:
            kept.append(token)
            index += 1
    return [*args[:start], *moved, args[start], *kept]


class _LinkCommand(TyperCommand):
    """A `swarm link` command whose --help also lists the sub-app's shared options."""

    def format_options(self, ctx, formatter) -> None:
        super().format_options(ctx, formatter)
        group = ctx.parent
        if group is None:
            return
        records = [
            record
            for param in group.command.get_params(group)
            if "--help" not in param.opts and (record := param.get_help_record(group))
        ]
        with formatter.section("Options of `swarm link` (before or after the command)"):
            formatter.write_dl(records)


app = typer.Typer(
    cls=_LinkGroup,
    no_args_is_help=True,
    rich_markup_mode=None,
    help="Inject link failures into a running swarm.",
)


@dataclass(frozen=True)
class _Options:
    """The shared options as given (checked when a command builds its `_Target`)."""

    swarm_id: str | None
    connect: str | None
    timeout_s: float
    zenoh_config: Path | None
    secure: Path | None
    at_step: int | None


@app.callback()
def _shared_options(
    ctx: typer.Context,
    swarm_id: SwarmIdOption = None,
    connect: ConnectOption = None,
    timeout_s: TimeoutOption = 5.0,
    zenoh_config: ZenohConfigOption = None,
    secure: SecureDirOption = None,
    at_step: AtStepOption = None,
) -> None:
    """Inject link failures into a running swarm (the options may follow the command too)."""
    ctx.obj = _Options(swarm_id, connect, timeout_s, zenoh_config, secure, at_step)


def _target(ctx: typer.Context, action: str) -> tuple[_Target, int | None]:
    """The checked target of the shared options, and --at-step (refused where it means nothing)."""
    options: _Options = ctx.obj
    if options.at_step is not None and action in ("list", "play"):
        why = "it changes nothing" if action == "list" else "each event has its own step"
        raise _fail(f"swarm link {action} takes no --at-step ({why})")
    target = _Target(
        options.swarm_id, options.connect, options.timeout_s, options.zenoh_config, options.secure
    )
    return target, options.at_step


class _Target:
    """Where to send: checked swarm id, endpoint, timeout, zenoh config file."""

    def __init__(
        self,
        swarm_id: str | None,
        connect: str | None,
        timeout_s: float,
        zenoh_config: Path | None,
        secure: Path | None = None,
    ) -> None:
        # lazy import: loads zenoh only when this command runs (swarm start-up time)
        from protocol.zenoh_config import ZenohConfigError, check_endpoint

        if secure is not None:
            swarm_id = secure_swarm_id(secure, swarm_id)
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
        if (secure is not None) != self.endpoint.startswith("tls/"):
            raise _fail(
                f"--connect {self.endpoint}: "
                + (
                    "--secure uses tls/ endpoints only"
                    if secure is not None
                    else "a tls/ endpoint needs --secure DIR"
                )
            )
        self.secure = secure_profile(secure, "operator", self.swarm_id)
        self.timeout_s = timeout_s
        self.zenoh_config = str(zenoh_config) if zenoh_config else None

    def send(self, command):
        """The world's LinkReply; a missing world is one line and exit code 3."""
        # lazy import: loads zenoh only when this command runs (swarm start-up time)
        from deploy.runtime.link_client import LinkClientError, send_link_command

        try:
            return send_link_command(
                self.endpoint,
                self.swarm_id,
                command,
                timeout_s=self.timeout_s,
                zenoh_config_file=self.zenoh_config,
                secure=self.secure,
            )
        except LinkClientError as error:
            raise _fail(
                f"no swarm {self.swarm_id!r} answered at {self.endpoint} within "
                f"{self.timeout_s:g} s "
                f"({_reason(error)})",
                EXIT_NO_ANSWER,
            ) from None


def _reason(error: Exception) -> str:
    text = str(error)
    if text.startswith("no world"):
        return "is `swarm run` / `swarm world` running with that --swarm-id?"
    # zenoh appends its source location
    return text.splitlines()[0].split(" at /", 1)[0].strip()[:300]


def _fail(message: str, code: int = EXIT_SYNTAX) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=code)


def _event(action: str, words: list[str]):
    try:
        return parse_cli_event(action, words)
    except LinkSyntaxError as error:
        raise _fail(f"swarm link {action}: {error}") from None


def _command(event, target: _Target, at_step: int | None = None):
    try:
        return link_command(event, target.swarm_id, at_step)
    except ProtocolError as error:
        raise _fail(f"swarm link {event.action}: {error.message}") from None


def _print_reply(reply, target: _Target, action: str) -> None:
    from rich.console import Console
    from rich.markup import escape

    console = Console()
    groups = " | ".join(str(list(g)) for g in reply.partition_groups)
    cuts = ", ".join(f"{i}-{j}" for i, j in reply.cut_pairs)
    overrides = "; ".join(
        p for p in (f"cuts {cuts}" if cuts else "", f"partition {groups}" if groups else "") if p
    )
    now = reply.applies_from_step - 1
    if action == "list":
        where = f"world at step {now}" if reply.components else "world not stepping yet"
        console.print(f"swarm [bold]{reply.swarm_id}[/] at {target.endpoint}: {where}")
    else:
        console.print(
            f"[bold]{action}[/] applies from step [bold]{reply.applies_from_step}[/] "
            f"(swarm {reply.swarm_id} at {target.endpoint})"
        )
    console.print(
        f"  components (step {max(now, 0)}): "
        + (" ".join(str(list(c)) for c in reply.components) or "- (the world has not started)")
    )
    console.print(f"  links: {', '.join(f'{i}-{j}' for i, j in reply.edges) or 'none'}")
    console.print(f"  overrides: {overrides or 'none'}")
    if not reply.ok:
        console.print(f"  [red]{escape(reply.message)}[/]")


def _send_and_print(
    action: str, words: list[str], target: _Target, at_step: int | None = None
) -> None:
    command = (
        list_command(target.swarm_id)
        if action == "list"
        else _command(_event(action, words), target, at_step)
    )
    reply = target.send(command)
    _print_reply(reply, target, action)
    if not reply.ok:
        raise typer.Exit(code=EXIT_REJECTED)


@app.command("cut", cls=_LinkCommand, context_settings=_WORDS)
def cut(
    ctx: typer.Context,
    i: Annotated[str, typer.Argument(help="Robot id I.")],
    j: Annotated[str, typer.Argument(help="Robot id J.")],
) -> None:
    """Cut the link I-J (down whatever the distance) from the world's next step."""
    _send_and_print("cut", [i, j], *_target(ctx, "cut"))


@app.command("restore", cls=_LinkCommand, context_settings=_WORDS)
def restore(
    ctx: typer.Context,
    i: Annotated[str, typer.Argument(help="Robot id I.")],
    j: Annotated[str, typer.Argument(help="Robot id J.")],
) -> None:
    """Restore the link I-J (it follows the range graph again, also across a partition)."""
    _send_and_print("restore", [i, j], *_target(ctx, "restore"))


@app.command("partition", cls=_LinkCommand, context_settings=_WORDS)
def partition(
    ctx: typer.Context,
    groups: Annotated[
        list[str],
        typer.Argument(
            help="Groups of robot ids, e.g. 0,1,2 3,4 (one group: the rest form the other)."
        ),
    ],
) -> None:
    """Split the swarm: links between different groups go down from the next step."""
    _send_and_print("partition", groups, *_target(ctx, "partition"))


@app.command("heal", cls=_LinkCommand)
def heal(ctx: typer.Context) -> None:
    """Drop every cut and partition from the next step."""
    _send_and_print("heal", [], *_target(ctx, "heal"))


@app.command("list", cls=_LinkCommand)
def list_links(ctx: typer.Context) -> None:
    """Show the world's step, comm graph, components and active overrides (changes nothing)."""
    _send_and_print("list", [], *_target(ctx, "list"))


@app.command("play", cls=_LinkCommand)
def play(
    ctx: typer.Context,
    scenario: Annotated[
        Path, typer.Argument(help="Scenario TOML ([[event]] step = k, action = ...).")
    ],
) -> None:
    """Send a scenario's events to a running world, each scheduled for its own step.

    The world applies each event exactly at its step, as `swarm sim --scenario` and `swarm run
    --scenario` do; an event whose step the world has already made is rejected (exit code 1).
    """
    from rich.console import Console
    from rich.markup import escape

    target, _ = _target(ctx, "play")
    try:
        events = load_scenario(scenario, MAX_ROBOTS, MAX_STEP)
    except ConfigError as error:
        raise _fail(str(error)) from None
    console = Console()
    for event in events:
        reply = target.send(_command(event, target, at_step=event.step))
        console.print(
            f"step {event.step}: {event.action} -> applies from step {reply.applies_from_step}"
            + ("" if reply.ok else f" [red]{escape(reply.message)}[/]")
        )
        if not reply.ok:
            raise typer.Exit(code=EXIT_REJECTED)
    typer.echo(f"{len(events)} event(s) scheduled")
