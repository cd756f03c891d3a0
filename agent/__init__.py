"""What runs on one robot: classifier, gossip state, WNBC fusion and particle filter.

Pure numpy (and OpenCV's dnn module for the CNN's ONNX export, agent/classifier/inference.py):
nothing a robot runs imports torch, zenoh or typer, so the in-process reference swarm and the
distributed agent process execute the same functions. torch is for training only
(agent/classifier/model.py, train.py).
"""
