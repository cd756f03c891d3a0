"""``python -m deploy ARGS`` == ``swarm ARGS`` (how the launcher starts its child processes).

``agent`` goes straight to deploy.runtime.agent_cli, without loading typer (an agent's memory,
issue 9)."""

import sys

if sys.argv[1:2] == ["agent"]:
    from deploy.runtime.agent_cli import main as agent_main

    sys.exit(agent_main(sys.argv[2:]))

from deploy.cli.app import main

main()
