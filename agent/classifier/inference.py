"""Onboard inference: image -> p(z_i | O^i), the m-vector (+ "none") of the paper's section 3.1."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from agent.classifier.dataset import NONE_CLASS_NAME, class_names_for
from agent.classifier.model import LandmarkCnn, images_to_tensor, load_model
from world.city_map import CityMap
from world.config import CameraConfig


def default_model_path() -> Path:
    """The shipped model for the default map (``agent/models/default.pt``)."""
    return Path(__file__).resolve().parent.parent / "models" / "default.pt"


def softmax_float64(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax in float64; non-finite logits -> ValueError (NaN never leaves)."""
    z = np.asarray(logits, dtype=np.float64)
    if not np.all(np.isfinite(z)):
        raise ValueError("classifier produced non-finite logits")
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


class LandmarkClassifier:
    """A trained CNN tied to one map (its ``map_id``)."""

    def __init__(self, model: LandmarkCnn, card: dict, torch_threads: int = 1) -> None:
        if torch_threads < 1:
            raise ValueError(f"torch_threads must be >= 1, got {torch_threads}")
        torch.set_num_threads(torch_threads)
        self._model = model.eval()
        self.card = card
        self.class_names: list[str] = list(card["class_names"])
        self.map_id: str = str(card["map_id"])
        self.image_shape = (model.arch.height_px, model.arch.width_px, 3)
        self.temperature = _card_temperature(card)
        if len(self.class_names) != model.arch.n_classes:
            raise ValueError(f"model card lists {len(self.class_names)} classes, "
                             f"weights have {model.arch.n_classes}")

    @classmethod
    def load(cls, model_path: str | Path, city: CityMap, torch_threads: int = 1,
             camera: CameraConfig | None = None) -> "LandmarkClassifier":
        """Load a model for ``city``; with ``camera``, also refuse a model trained with other camera
        settings (the map_id does not cover the camera, and a changed camera changes every image)."""
        model, card = load_model(model_path)
        for key in ("map_id", "class_names"):
            if key not in card:
                raise ValueError(f"model card of {model_path} lacks {key!r}")
        if card["map_id"] != city.map_id:
            raise ValueError(f"model {model_path} was trained for map_id {card['map_id']} "
                             f"({card.get('map_name', '?')}), but the map {city.name!r} has map_id "
                             f"{city.map_id}")
        expected = class_names_for(city)
        if list(card["class_names"]) not in (expected, expected[:-1]):
            raise ValueError(f"model {model_path} class names {card['class_names']} do not match "
                             f"the map's landmarks {city.landmark_names}")
        if camera is not None and "camera" in card:
            _check_camera(model_path, card["camera"], camera)
        return cls(model, card, torch_threads)

    @property
    def n_classes(self) -> int:
        return len(self.class_names)

    @property
    def has_none_class(self) -> bool:
        return self.class_names[-1] == NONE_CLASS_NAME

    def _check(self, images: np.ndarray, batched: bool) -> np.ndarray:
        if not isinstance(images, np.ndarray):
            raise ValueError(f"image must be a numpy array, got {type(images).__name__}")
        if images.size == 0:
            raise ValueError(f"image is empty (shape {images.shape})")
        if images.dtype != np.uint8:
            raise ValueError(f"image must be uint8, got {images.dtype}")
        expected = ((-1,) if batched else ()) + self.image_shape
        if images.ndim != len(expected) or images.shape[-3:] != self.image_shape:
            what = "images" if batched else "image"
            raise ValueError(f"{what} must have shape {'(N, ' if batched else '('}"
                             f"{', '.join(map(str, self.image_shape))}), got {images.shape}")
        return images

    def logits_batch(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, C) float64 raw logits (before the temperature)."""
        self._check(images, batched=True)
        with torch.inference_mode():
            return self._model(images_to_tensor(images)).numpy().astype(np.float64)

    def predict_batch(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, C) float64 probability vectors softmax(logits / T), T from the card."""
        return softmax_float64(self.logits_batch(images) / self.temperature)

    def predict(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (C,) float64 probability vector p(z_i | O^i)."""
        self._check(image, batched=False)
        return self.predict_batch(image[None])[0]


def _card_temperature(card: dict) -> float:
    """The card's "calibration.temperature" (temperature scaling; 1 = uncalibrated softmax)."""
    calibration = card.get("calibration")
    if calibration is None:
        return 1.0
    try:
        temperature = float(calibration["temperature"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"model card calibration must hold a number 'temperature', got {calibration!r}") from None
    if not (np.isfinite(temperature) and temperature > 0):
        raise ValueError(f"model card calibration temperature must be finite and > 0, got {temperature}")
    return temperature


def _check_camera(model_path: str | Path, trained: dict, camera: CameraConfig) -> None:
    current = json.loads(json.dumps(dataclasses.asdict(camera)))    # tuples -> lists, as in the card
    differing = sorted(k for k in set(trained) | set(current) if trained.get(k) != current.get(k))
    if differing:
        detail = ", ".join(f"{k}: model {trained.get(k)!r} vs now {current.get(k)!r}" for k in differing)
        raise ValueError(f"model {model_path} was trained with other camera settings ({detail}); "
                         f"retrain it (agent/models/README.md) or use the camera it was trained for")
