"""The distributed run: the world and agent processes over Zenoh, their launcher, link control,
certificates.

Importing this package loads nothing: ``python -m deploy agent`` must stay free of typer/torch."""
