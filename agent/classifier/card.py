"""A model's files: the weights ``X.pt``, the ONNX export ``X.onnx`` beside it and the model card
``X.json`` (architecture, classes, camera, the export's sha256, calibration).

Its own module so that training (agent/classifier/model.py, which imports torch) and inference
(agent/classifier/inference.py, which must not) both use it without importing each other.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path


def card_path(model_path: str | Path) -> Path:
    return Path(model_path).with_suffix(".json")


def onnx_path(model_path: str | Path) -> Path:
    return Path(model_path).with_suffix(".onnx")


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_card(model_path: str | Path) -> dict:
    """The model card beside ``model_path``; missing / not JSON / not an object -> ValueError naming
    it."""
    card_file = card_path(model_path)
    if not card_file.is_file():
        raise ValueError(f"model card {card_file} (beside {Path(model_path).name}) does not exist")
    try:
        card = json.loads(card_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"model card {card_file} is not valid JSON: {error}") from None
    if not isinstance(card, dict):
        raise ValueError(f"model card {card_file} must hold a JSON object")
    return card
