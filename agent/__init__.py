"""What runs on one robot: classifier, gossip state, WNBC fusion and particle filter.

Pure numpy/torch: nothing here imports zenoh or typer, so the in-process reference swarm and the
distributed agent process execute the same functions.
"""
