"""The in-process run (`swarm sim`) and experiments built on it."""
