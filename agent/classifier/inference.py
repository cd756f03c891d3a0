"""Onboard inference: image -> p(z_i | O^i), the m-vector (+ "none") of the paper's section 3.1.

No torch at run time: training (agent/classifier/model.py) exports the CNN to ONNX beside its
weights (``X.onnx`` beside ``X.pt``, its sha256 in the card ``X.json``), and agents run that file
with OpenCV's dnn module (cv2 is already a dependency). Measured against torch and onnxruntime on
this machine (deploy/bench/classifier.py): per image on one thread torch 0.42 ms, onnxruntime 0.105
ms, cv2.dnn 0.18 ms; RSS added to a numpy process: torch +198 MiB, onnxruntime +33 MiB, cv2.dnn +25
MiB; both runtimes have aarch64 wheels. cv2.dnn: smallest memory, no new dependency, far below a
step's budget. The per-image normalisation runs in float64 before the network (in float32 inside the
graph it moved logits by 1e-4); probabilities then equal torch's within 1e-5 on rendered images
(tests/test_classifier.py). `LandmarkClassifier.from_torch` (training and evaluation only) runs the
torch module itself.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from agent.classifier.calibration import ViewCalibration, softmax_float64
from agent.classifier.card import card_path, file_sha256, onnx_path, read_card
from agent.classifier.dataset import NONE_CLASS_NAME, class_names_for
from world.city_map import CityMap
from world.config import CameraConfig

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"  # the shipped models (agent/models)


def default_model_path() -> Path:
    """The shipped model for the default map (``agent/models/default.pt``, its ONNX export and card
    beside it): the paper's network trained on the robots' own route views (issue 19)."""
    return MODELS_DIR / "default.pt"


def paper_model_path() -> Path:
    """The same network trained as the paper trains it, on facade images of every landmark
    (``agent/models/paper.pt``): the paper's setting, kept to reproduce and compare."""
    return MODELS_DIR / "paper.pt"


def normalise_images(images: np.ndarray) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float32, the input of the exported network: x = RGB / 255,
    (x - mean) / max(std, 1e-3) per image (std with N - 1), computed in float64. Twin of the first
    lines of LandmarkCnn.forward (tests hold them equal)."""
    x = images.astype(np.float64).transpose(0, 3, 1, 2) * (1.0 / 255.0)
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    std = np.maximum(x.std(axis=(1, 2, 3), ddof=1, keepdims=True), 1e-3)
    return np.ascontiguousarray((x - mean) / std, dtype=np.float32)


class OnnxCnn:
    """The exported CNN run by cv2.dnn: (N, H, W, 3) uint8 -> (N, C) float64 logits."""

    def __init__(self, path: Path, card: dict, threads: int = 1) -> None:
        import cv2

        self.path = Path(path)
        card_file = card_path(path)
        if not self.path.is_file():
            raise ValueError(
                f"model file {self.path} (the ONNX export beside the weights) does not exist; "
                f"export it with `swarm classifier export --model {self.path.with_suffix('.pt')}`"
            )
        recorded = (
            card.get("onnx", {}).get("sha256") if isinstance(card.get("onnx"), dict) else None
        )
        if recorded is None:
            raise ValueError(
                f"model card {card_file} has no 'onnx' record (sha256 of {self.path.name}): "
                f"export the model again"
            )
        if file_sha256(self.path) != recorded:
            raise ValueError(
                f"model file {self.path} does not match its card {card_file} (sha256 differs): "
                f"the ONNX export and the card disagree; export the model again"
            )
        cv2.setNumThreads(threads)
        try:
            self._net = cv2.dnn.readNetFromONNX(str(self.path))
        except cv2.error as error:
            raise ValueError(
                f"model file {self.path} is not a readable ONNX network "
                f"({str(error).strip().splitlines()[-1][:200]})"
            ) from None
        self._cv2 = cv2

    def __call__(self, images: np.ndarray) -> np.ndarray:
        self._net.setInput(normalise_images(images))
        try:
            out = self._net.forward()
        except self._cv2.error as error:
            raise ValueError(
                f"model file {self.path} failed on a {images.shape} batch "
                f"({str(error).strip().splitlines()[-1][:200]})"
            ) from None
        return np.asarray(out, dtype=np.float64).reshape(len(images), -1)


class LandmarkClassifier:
    """A trained CNN tied to one map (its ``map_id``); `logits` maps (N, H, W, 3) uint8 to (N, C)
    logits."""

    def __init__(
        self, logits, card: dict, image_shape: tuple[int, int, int], n_classes: int
    ) -> None:
        self._logits = logits
        self.card = card
        self.class_names: list[str] = list(card["class_names"])
        self.map_id: str = str(card["map_id"])
        self.image_shape = tuple(int(v) for v in image_shape)
        self.temperature = _card_temperature(card)
        if len(self.class_names) != n_classes:
            raise ValueError(
                f"model card lists {len(self.class_names)} classes, weights have {n_classes}"
            )
        # the card's view calibration (agent/classifier/calibration.py), or None
        record = card.get("view_calibration")
        self.view_calibration = (
            None if record is None else ViewCalibration.from_record(record, n_classes)
        )
        # the card's fusion calibration (agent.fusion.calibrated_fusion), or None
        self.fusion_calibration = _card_fusion_calibration(card)

    @classmethod
    def from_torch(cls, model, card: dict, threads: int = 1) -> LandmarkClassifier:
        """Run a torch LandmarkCnn directly (training and evaluation code only: imports torch)."""
        import torch

        from agent.classifier.model import images_to_tensor  # lazy: imports torch

        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)
        model = model.eval()

        def logits(images: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return model(images_to_tensor(images)).numpy().astype(np.float64)

        arch = model.arch
        return cls(logits, card, (arch.height_px, arch.width_px, 3), arch.n_classes)

    @classmethod
    def load(
        cls,
        model_path: str | Path,
        city: CityMap,
        threads: int = 1,
        camera: CameraConfig | None = None,
    ) -> LandmarkClassifier:
        """Load the ONNX export beside ``model_path`` (X.pt -> X.onnx, card X.json) for ``city``;
        with ``camera``, also refuse a model trained with other camera settings (the map_id does not
        cover the camera, and a changed camera changes every image). No torch."""
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        card = read_card(model_path)
        for key in ("map_id", "class_names", "architecture"):
            if key not in card:
                raise ValueError(f"model card {card_path(model_path)} lacks {key!r}")
        if card["map_id"] != city.map_id:
            raise ValueError(
                f"model {model_path} was trained for map_id {card['map_id']} "
                f"({card.get('map_name', '?')}), but the map {city.name!r} has map_id "
                f"{city.map_id}"
            )
        expected = class_names_for(city)
        if list(card["class_names"]) not in (expected, expected[:-1]):
            raise ValueError(
                f"model {model_path} class names {card['class_names']} do not match "
                f"the map's landmarks {city.landmark_names}"
            )
        if camera is not None and "camera" in card:
            _check_camera(model_path, card["camera"], camera)
        try:
            arch = card["architecture"]
            shape, n_classes = (
                (int(arch["height_px"]), int(arch["width_px"]), 3),
                int(arch["n_classes"]),
            )
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                f"model card {card_path(model_path)}: bad 'architecture' {card['architecture']!r}"
            ) from None
        net = OnnxCnn(onnx_path(model_path), card, threads)
        probe = net(np.zeros((1, *shape), dtype=np.uint8))
        if probe.shape != (1, n_classes):
            raise ValueError(
                f"model file {net.path} gives {probe.shape[1]} logits for a {shape} image, but its "
                f"card {card_path(model_path)} lists {n_classes} classes: they disagree"
            )
        return cls(net, card, shape, n_classes)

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
            raise ValueError(
                f"{what} must have shape {'(N, ' if batched else '('}"
                f"{', '.join(map(str, self.image_shape))}), got {images.shape}"
            )
        return images

    def logits_batch(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, C) float64 raw logits (before the temperature)."""
        self._check(images, batched=True)
        return self._logits(images)

    def predict_batch(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, C) float64 probability vectors softmax(logits / T), T from the
        card."""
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
        raise ValueError(
            f"model card calibration must hold a number 'temperature', got {calibration!r}"
        ) from None
    if not (np.isfinite(temperature) and temperature > 0):
        raise ValueError(
            f"model card calibration temperature must be finite and > 0, got {temperature}"
        )
    return temperature


def _card_fusion_calibration(card: dict) -> dict | None:
    """The card's "fusion_calibration" {neighbour_exponent, fused_exponent} in (0, 1], or None."""
    record = card.get("fusion_calibration")
    if record is None:
        return None
    try:
        values = {k: float(record[k]) for k in ("neighbour_exponent", "fused_exponent")}
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            "model card fusion_calibration must hold numbers 'neighbour_exponent' and "
            f"'fused_exponent', got {record!r}"
        ) from None
    for name, value in values.items():
        if not 0.0 < value <= 1.0:
            raise ValueError(f"model card fusion_calibration {name} must be in (0, 1], got {value}")
    return values


def _check_camera(model_path: str | Path, trained: dict, camera: CameraConfig) -> None:
    current = json.loads(json.dumps(dataclasses.asdict(camera)))  # tuples -> lists, as in the card
    differing = sorted(k for k in set(trained) | set(current) if trained.get(k) != current.get(k))
    if differing:
        detail = ", ".join(
            f"{k}: model {trained.get(k)!r} vs now {current.get(k)!r}" for k in differing
        )
        raise ValueError(
            f"model {model_path} was trained with other camera settings ({detail}); "
            f"retrain it (agent/models/README.md) or use the camera it was trained for"
        )
