"""The `swarm` command line: one sub-app per area, each in its own small module."""

from __future__ import annotations

import typer

from deploy.cli import build as cli_build
from deploy.cli import camera as cli_camera
from deploy.cli import certs as cli_certs
from deploy.cli import classifier as cli_classifier
from deploy.cli import link as cli_link
from deploy.cli import map as cli_map
from deploy.cli import sim as cli_sim
from deploy.cli import swarm as cli_swarm
from deploy.cli.usage_errors import OneLineErrorGroup
from deploy.viewer.live import expand_live_flag

app = typer.Typer(
    name="swarm",
    cls=OneLineErrorGroup,
    help="Swarm localization through cooperative landmark identification.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[m]", "[s]" are units, not rich markup
)
app.add_typer(cli_map.app, name="map", help="Show or import city maps.")
app.add_typer(
    cli_classifier.app, name="classifier", help="Landmark classifier: dataset, train, eval."
)
app.add_typer(cli_link.app, name="link", help="Inject link failures into a running swarm.")
app.add_typer(cli_certs.app, name="certs", help="Certificates and access control (--secure DIR).")
cli_camera.register(app)
cli_sim.register(app)
cli_swarm.register(app)
cli_build.register(app)  # last in --help: the install runs it, a user rarely does


def main() -> None:
    import sys

    app(args=expand_live_flag(sys.argv[1:]))


if __name__ == "__main__":
    main()
