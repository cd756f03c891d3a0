"""The `swarm` command line: the typer app and one module per sub-command area (thin: they call
library functions)."""
