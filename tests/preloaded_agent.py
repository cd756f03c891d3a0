"""Helper for tests/test_rejoin.py: a `swarm agent` process that imports everything first, then
waits for a go-file before it starts, so a "restart" in a test takes about one second instead of
the ~10 s that importing torch and friends takes on a loaded machine.

    python tests/preloaded_agent.py GO_FILE -- <swarm agent arguments...>
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch  # noqa: F401  (the slow imports, done before the go)

import agent.robot  # noqa: F401
import deploy.runtime.agent_process
import deploy.sim.in_process  # noqa: F401
from deploy.cli.app import app

if __name__ == "__main__":
    go_file = Path(sys.argv[1])
    args = sys.argv[3:]
    print("PRELOADED", flush=True)
    while not go_file.exists():
        time.sleep(0.02)
    app(args=args, prog_name="swarm")
