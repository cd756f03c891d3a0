"""Landmark classifier: the paper's shallow CNN giving p(z_i | O^i) from one camera image.

Imports are lazy, so that agents (which only need `LandmarkClassifier`, run from ONNX) never load
torch.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "LandmarkDataset": "dataset",
    "NONE_CLASS_NAME": "dataset",
    "ViewpointConfig": "dataset",
    "make_dataset": "dataset",
    "LandmarkClassifier": "inference",
    "default_model_path": "inference",
    "paper_model_path": "inference",
    "CnnArchitecture": "model",
    "LandmarkCnn": "model",
}

__all__ = [
    "NONE_CLASS_NAME",
    "CnnArchitecture",
    "LandmarkClassifier",
    "LandmarkCnn",
    "LandmarkDataset",
    "ViewpointConfig",
    "default_model_path",
    "make_dataset",
    "paper_model_path",
]
assert sorted(__all__) == sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'agent.classifier' has no attribute {name!r}")
    return getattr(importlib.import_module(f"agent.classifier.{_EXPORTS[name]}"), name)
