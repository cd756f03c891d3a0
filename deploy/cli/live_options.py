"""The view's command-line options, shared by `swarm sim`, `swarm run` and `swarm world`."""

from __future__ import annotations

from typing import Annotated

import typer

from deploy.cli.common import fail
from deploy.viewer.live import (
    DEFAULT_LIVE_HOST,
    DEFAULT_LIVE_PORT,
    LiveViewError,
    check_live_port,
)

LiveOption = Annotated[
    int | None,
    typer.Option(
        "--live",
        metavar="[PORT]",
        help=f"Serve the run live to Foxglove (WebSocket on {DEFAULT_LIVE_HOST}:PORT, default "
        f"{DEFAULT_LIVE_PORT}).",
    ),
]
NoImagesOption = Annotated[
    bool,
    typer.Option(
        "--no-images", help="Leave the robots' camera frames out of run.mcap and the live view."
    ),
]


def checked_live_port(port: int | None) -> int | None:
    """None, or a valid port that is free now; otherwise one clear error (exit code 2)."""
    if port is None:
        return None
    try:
        return check_live_port(port)
    except LiveViewError as error:
        raise fail(str(error)) from None
