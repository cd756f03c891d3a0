"""The paper's shallow 5-layer CNN (3 conv + 2 fully connected) and its model file format.

A model file ``X.pt`` holds ``{"format", "arch", "state_dict"}`` (tensors and plain types only,
so it loads with ``torch.load(weights_only=True)``); its model card is ``X.json`` beside it, and its
ONNX export ``X.onnx`` (what agents run, without torch: agent/classifier/inference.py) too, the
card's "onnx" record holding its sha256. Training code only: this module imports torch.
"""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from agent.classifier.card import card_path, file_sha256, onnx_path, read_card

MODEL_FORMAT = "swarm-landmark-cnn/1"
ONNX_OPSET = 17


@dataclass(frozen=True)
class CnnArchitecture:
    n_classes: int
    height_px: int = 48
    width_px: int = 64
    channels: tuple[int, int, int] = (8, 16, 32)
    hidden: int = 64

    @classmethod
    def from_dict(cls, data: dict) -> CnnArchitecture:
        try:
            return cls(
                n_classes=int(data["n_classes"]),
                height_px=int(data["height_px"]),
                width_px=int(data["width_px"]),
                channels=tuple(int(c) for c in data["channels"]),
                hidden=int(data["hidden"]),
            )
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"bad CNN architecture record {data!r}: {error}") from None


class LandmarkCnn(nn.Module):
    """conv-pool x3 -> fc -> fc. Input (N, H, W, 3) uint8 as float; output logits (N, C)."""

    def __init__(self, arch: CnnArchitecture) -> None:
        super().__init__()
        if arch.height_px % 8 or arch.width_px % 8:
            raise ValueError(
                f"image size must be a multiple of 8, got {arch.width_px}x{arch.height_px}"
            )
        c1, c2, c3 = arch.channels
        self.arch = arch
        self.features = nn.Sequential(
            nn.Conv2d(3, c1, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(c1, c2, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(c2, c3, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
        )
        flat = c3 * (arch.height_px // 8) * (arch.width_px // 8)
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(flat, arch.hidden),
            nn.ReLU(),
            nn.Linear(arch.hidden, arch.n_classes),
        )

    def forward(self, images_hwc: torch.Tensor) -> torch.Tensor:
        x = images_hwc.permute(0, 3, 1, 2).to(torch.float32) * (1.0 / 255.0)
        # Per-image brightness normalisation: removes exposure gain so the net sees structure
        # (agents run its float64 twin, agent.classifier.inference.normalise_images).
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        std = x.std(dim=(1, 2, 3), keepdim=True).clamp_min(1e-3)
        return self.head(self.features((x - mean) / std))


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) uint8 numpy -> tensor (the model permutes); read-only inputs (e.g. an
    Observation's image) are copied, since torch cannot wrap a non-writable array."""
    array = np.ascontiguousarray(images)
    return torch.from_numpy(array if array.flags.writeable else array.copy())


class _ConvolutionalCore(nn.Module):
    """features + head: what the ONNX export holds (the input normalisation runs in float64 in
    numpy, agent.classifier.inference.normalise_images: in float32 inside the graph it alone moved
    the logits by up to 1e-4 against torch)."""

    def __init__(self, model: LandmarkCnn) -> None:
        super().__init__()
        self.model = model

    def forward(self, normalised_nchw: torch.Tensor) -> torch.Tensor:
        return self.model.head(self.model.features(normalised_nchw))


def export_onnx(model: LandmarkCnn, path: str | Path) -> dict:
    """Write conv layers + head as ONNX: input "images" float32 (N, 3, H, W) normalised by
    normalise_images, output "logits" (N, C). Returns the card's "onnx" record."""
    path = Path(path)
    core = _ConvolutionalCore(model.eval()).eval()
    example = torch.zeros((1, 3, model.arch.height_px, model.arch.width_px), dtype=torch.float32)
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            core,
            (example,),
            buffer,
            input_names=["images"],
            output_names=["logits"],
            dynamic_axes={"images": {0: "n"}, "logits": {0: "n"}},
            opset_version=ONNX_OPSET,
            dynamo=False,
        )
    path.write_bytes(buffer.getvalue())
    return {
        "file": path.name,
        "sha256": file_sha256(path),
        "opset": ONNX_OPSET,
        "input": "images float32 (N, 3, H, W): RGB / 255, minus the per-image mean, over the "
        "per-image "
        "std (agent.classifier.inference.normalise_images)",
        "output": "logits (N, C)",
    }


def save_model(model: LandmarkCnn, card: dict, model_path: str | Path) -> tuple[Path, Path]:
    """Write weights (``.pt``), their ONNX export (``.onnx``) and model card (``.json``); returns
    the weights and card paths."""
    model_path = Path(model_path)
    model_path.parent.mkdir(parents=True, exist_ok=True)
    arch = asdict(model.arch)
    arch["channels"] = list(arch["channels"])
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    torch.save({"format": MODEL_FORMAT, "arch": arch, "state_dict": state}, model_path)
    record = export_onnx(model, onnx_path(model_path))
    card_file = card_path(model_path)
    card_file.write_text(
        json.dumps({**card, "architecture": arch, "onnx": record}, indent=2, sort_keys=True) + "\n"
    )
    return model_path, card_file


def export_saved_model(model_path: str | Path) -> Path:
    """(Re-)export the ONNX beside an existing ``.pt`` and record it in the card; returns its
    path."""
    model, card = load_model(model_path)
    record = export_onnx(model, onnx_path(model_path))
    card_path(model_path).write_text(
        json.dumps({**card, "onnx": record}, indent=2, sort_keys=True) + "\n"
    )
    return onnx_path(model_path)


def load_model(model_path: str | Path) -> tuple[LandmarkCnn, dict]:
    """Load weights (weights_only) and card; any corruption -> ValueError naming the file."""
    model_path = Path(model_path)
    if not model_path.is_file():
        raise ValueError(f"model file {model_path} does not exist")
    card = read_card(model_path)
    try:
        blob = torch.load(model_path, map_location="cpu", weights_only=True)
    except (
        Exception
    ) as error:  # torch raises RuntimeError/UnpicklingError/EOFError/... on corruption
        raise ValueError(
            f"model file {model_path} is corrupt or truncated "
            f"({type(error).__name__}: {str(error).splitlines()[0][:200] if str(error) else ''})"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != MODEL_FORMAT:
        raise ValueError(f"model file {model_path} is not a {MODEL_FORMAT} file")
    model = LandmarkCnn(CnnArchitecture.from_dict(blob.get("arch", {})))
    try:
        model.load_state_dict(blob["state_dict"])
    except (KeyError, RuntimeError, TypeError) as error:
        raise ValueError(
            f"model file {model_path}: weights do not fit the architecture "
            f"({str(error).splitlines()[0][:200]})"
        ) from None
    if any(not torch.isfinite(p).all() for p in model.parameters()):
        raise ValueError(f"model file {model_path} has non-finite weights")
    model.eval()
    return model, card
