"""``python -m deploy ARGS`` == ``swarm ARGS`` (how the launcher starts its child processes)."""
from deploy.cli import main

main()
