"""`swarm build`: compile the kernels once, now, rather than in the first run that needs them."""

from __future__ import annotations

from typing import Annotated

import typer

from deploy.cli.common import fail as _fail
from deploy.runtime.kernel_builds import BUILD_NAMES, BuildResult, build_kernels, unknown_builds


def build(
    only: Annotated[
        list[str] | None,
        typer.Option(
            "--only",
            metavar="NAME",
            help=f"Build only this one (repeatable): {', '.join(BUILD_NAMES)}. Default: all.",
        ),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs", "-j", min=1, metavar="N", help="Builds at once (default: one per core)."
        ),
    ] = None,
) -> None:
    """Compile the camera and ray-cast kernels (ahead-of-time modules and numba's JIT cache),
    several at once. Each is otherwise built by the first run or test that needs it (15-25 s of
    CPU each); a build that is already there only loads."""
    names = tuple(only) if only else BUILD_NAMES
    unknown = unknown_builds(names)
    if unknown:
        raise _fail(
            f"--only {unknown[0]}: not a kernel build; expected one of {', '.join(BUILD_NAMES)}"
        )

    def say(result: BuildResult) -> None:
        if result.error is None:
            typer.echo(f"{result.build.what}: ready ({result.seconds:.1f} s)")
        else:
            typer.echo(f"error: {result.build.what}: {result.error}", err=True)

    results = build_kernels(names, jobs, say)
    if any(result.error is not None for result in results):
        raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    """Add this module's command to the top-level app."""
    app.command("build")(build)
