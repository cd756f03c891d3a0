"""Deployment: the `swarm` CLI, the world and agent processes over Zenoh, launchers, recording."""
