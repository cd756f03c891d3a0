"""One-line usage errors for the `swarm` app.

A bad option value (``--particles abc``, a missing required option, an unknown command) is
printed as the single line ``error: <what> (see `swarm ... --help`)`` on stderr with exit code 2,
like the errors the commands themselves raise (``deploy.cli.common.fail``). Running a group with
no arguments still prints its help.
"""

from __future__ import annotations

import sys

import typer
from typer.core import TyperGroup

try:  # typer >= 0.26 vendors click
    from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError
except ImportError:  # older typer depends on click itself
    from click.exceptions import ClickException, NoArgsIsHelpError, UsageError


class OneLineErrorGroup(TyperGroup):
    """The root group: parse errors become one ``error:`` line instead of usage + hint + message."""

    def main(self, *args, standalone_mode: bool = True, **kwargs):
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            result = super().main(*args, standalone_mode=False, **kwargs)
        except NoArgsIsHelpError as help_request:
            help_request.show()
            sys.exit(help_request.exit_code)
        except ClickException as error:
            ctx = getattr(error, "ctx", None)
            hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
            typer.echo(f"error: {error.format_message().rstrip('.')}{hint}", err=True)
            sys.exit(error.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            sys.exit(1)
        sys.exit(result if isinstance(result, int) else 0)  # an Exit(code) comes back as its code


__all__ = ["OneLineErrorGroup", "UsageError"]  # UsageError: for sub-apps that parse by hand
