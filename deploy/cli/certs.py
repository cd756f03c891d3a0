"""`swarm certs ...`: make the swarm's identities (`init`) and show or rewrite its access control
(`acl`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from deploy.cli.common import fail as _fail
from deploy.runtime.certs import ACL_FILE, CertError, describe, init_certs, read_swarm_of
from protocol import ProtocolError, check_swarm_id
from protocol.acl import acl_document

app = typer.Typer(
    no_args_is_help=True,
    rich_markup_mode=None,
    help="Certificates and access control for `--secure DIR`.",
)


def _swarm_id(swarm_id: str) -> str:
    try:
        return check_swarm_id(swarm_id)
    except ProtocolError as error:
        raise _fail(f"--swarm-id: {error.message}") from None


@app.command("init")
def init(
    directory: Annotated[
        Path, typer.Argument(help="Directory to create (keys are written with mode 0600).")
    ],
    robots: Annotated[
        int,
        typer.Option(
            "--robots", min=1, max=256, help="Number of robots n (robot-0 .. robot-<n-1>)."
        ),
    ],
    swarm_id: Annotated[
        str, typer.Option("--swarm-id", help="Swarm id the ACL is made for [a-z0-9_-].")
    ] = "default",
    days: Annotated[
        int, typer.Option("--days", min=1, max=3650, help="Validity of every certificate [days].")
    ] = 365,
    host: Annotated[
        list[str] | None,
        typer.Option("--host", help="Extra DNS name / IP for the certificates' subjectAltName."),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace existing keys and certificates.")
    ] = False,
) -> None:
    """A CA, one certificate per robot (CN robot-<i>), the world, the operator and a router, and
    acl.json5.

    Example: swarm certs init certs --robots 5 --swarm-id demo
    """
    try:
        written = init_certs(
            directory, robots, _swarm_id(swarm_id), days=days, hosts=tuple(host or ()), force=force
        )
    except CertError as error:
        raise _fail(str(error)) from None
    except OSError as error:
        raise _fail(f"{directory}: cannot write ({error.strerror or error})") from None
    typer.echo(f"wrote {len(written)} files to {directory} (swarm {swarm_id}, {robots} robots):")
    typer.echo(describe(directory))
    typer.echo(f"keep {directory / 'ca.key'} offline: only `swarm certs init` needs it")


@app.command("acl")
def acl(
    directory: Annotated[
        Path | None, typer.Argument(help="Certificate directory (its acl.json5).")
    ] = None,
    swarm_id: Annotated[
        str | None, typer.Option("--swarm-id", help="Swarm id (default: the directory's).")
    ] = None,
    robots: Annotated[
        int | None,
        typer.Option(
            "--robots", min=1, max=256, help="Number of robots (default: the directory's)."
        ),
    ] = None,
    write: Annotated[
        bool, typer.Option("--write", help="Write DIRECTORY/acl.json5 instead of printing.")
    ] = False,
) -> None:
    """Print the access-control rules generated from protocol/keys.py (zenoh's access_control
    block)."""
    if directory is None and (swarm_id is None or robots is None):
        raise _fail("give a certificate directory, or both --swarm-id and --robots")
    if directory is not None and (swarm_id is None or robots is None):
        try:
            known_id, known_n = read_swarm_of(directory)
        except CertError as error:
            if not write:
                raise _fail(str(error)) from None
            known_id, known_n = swarm_id, robots
        swarm_id = swarm_id or known_id
        robots = robots or known_n
    if swarm_id is None or robots is None:
        raise _fail("the ACL needs --swarm-id and --robots")
    text = acl_document(_swarm_id(swarm_id), robots)
    if write:
        if directory is None:
            raise _fail("--write needs a certificate directory")
        (directory / ACL_FILE).write_text(text, encoding="utf-8")
        typer.echo(f"wrote {directory / ACL_FILE} (swarm {swarm_id}, {robots} robots)")
    else:
        typer.echo(text, nl=False)
