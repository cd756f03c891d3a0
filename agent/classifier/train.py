"""Seeded, deterministic training of the landmark CNN with early stopping."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from agent.classifier.dataset import LandmarkDataset, validation_split
from agent.classifier.model import CnnArchitecture, LandmarkCnn, images_to_tensor


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    epochs: int = 60
    patience: int = 10  # epochs without validation-loss improvement before stopping
    batch_size: int = 32
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    validation_fraction: float = 0.15  # carved per class from the train split
    augment: bool = True  # gain jitter + horizontal shift, from the seeded generator
    max_shift_px: int = 4
    gain_jitter: float = 0.15
    channels: tuple[int, int, int] = (8, 16, 32)
    hidden: int = 64
    torch_threads: int = 1
    max_steps: int | None = None  # stop after this many optimiser steps (tests)


@dataclass
class TrainResult:
    model: LandmarkCnn
    best_epoch: int
    best_val_loss: float
    best_val_accuracy: float
    train_time_s: float
    n_train: int
    n_val: int
    history: list[dict] = field(default_factory=list)


def augment_batch(images: np.ndarray, rng: np.random.Generator, config: TrainConfig) -> np.ndarray:
    """Exposure gain and horizontal shift (edge pixels repeated), vectorised over the batch."""
    n, _, width, _ = images.shape
    shift = rng.integers(-config.max_shift_px, config.max_shift_px + 1, n)
    cols = np.clip(np.arange(width)[None, :] + shift[:, None], 0, width - 1)  # (N, W)
    shifted = images[np.arange(n)[:, None], :, cols].transpose(0, 2, 1, 3)  # (N, H, W, 3)
    gain = rng.uniform(1.0 - config.gain_jitter, 1.0 + config.gain_jitter, (n, 1, 1, 1))
    return np.clip(shifted * gain, 0, 255).astype(np.uint8)


def _evaluate(model: LandmarkCnn, images: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    model.eval()
    with torch.inference_mode():
        logits = model(images_to_tensor(images))
        loss = nn.functional.cross_entropy(logits, torch.from_numpy(labels)).item()
        accuracy = float((logits.argmax(1).numpy() == labels).mean())
    return loss, accuracy


def train_classifier(
    data: LandmarkDataset,
    config: TrainConfig = TrainConfig(),
    on_epoch: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Train on ``data`` (validation carved from it); returns the best-validation-loss model.

    Seeds torch (``torch.manual_seed``) and sets its thread count; deterministic algorithms are
    switched on for the run and restored afterwards.
    """
    if len(data.labels) < 2:
        raise ValueError("need at least two training images")
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.torch_threads)
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        return _train(data, config, on_epoch)
    finally:
        torch.use_deterministic_algorithms(was_deterministic)


def _train(
    data: LandmarkDataset, config: TrainConfig, on_epoch: Callable[[dict], None] | None
) -> TrainResult:
    rng = np.random.default_rng(np.random.SeedSequence((config.seed, 7)))
    train_idx, val_idx = validation_split(data.labels, data.groups, config.validation_fraction, rng)
    if len(val_idx) == 0:
        val_idx = train_idx
    x_train, y_train = data.images[train_idx], data.labels[train_idx]
    x_val, y_val = data.images[val_idx], data.labels[val_idx]
    height, width = data.images.shape[1:3]
    model = LandmarkCnn(
        CnnArchitecture(
            n_classes=data.n_classes,
            height_px=height,
            width_px=width,
            channels=config.channels,
            hidden=config.hidden,
        )
    )
    optimiser = torch.optim.Adam(
        model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    best_loss, best_acc, best_epoch, since_best, steps = np.inf, 0.0, 0, 0, 0
    history: list[dict] = []
    start = time.perf_counter()
    for epoch in range(1, config.epochs + 1):
        model.train()
        order = rng.permutation(len(y_train))
        epoch_loss, seen = 0.0, 0
        for begin in range(0, len(order), config.batch_size):
            batch = order[begin : begin + config.batch_size]
            images = (
                augment_batch(x_train[batch], rng, config) if config.augment else x_train[batch]
            )
            logits = model(images_to_tensor(images))
            loss = nn.functional.cross_entropy(logits, torch.from_numpy(y_train[batch]))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            epoch_loss += loss.item() * len(batch)
            seen += len(batch)
            steps += 1
            if config.max_steps is not None and steps >= config.max_steps:
                break
        val_loss, val_acc = _evaluate(model, x_val, y_val)
        record = {
            "epoch": epoch,
            "train_loss": epoch_loss / max(seen, 1),
            "val_loss": val_loss,
            "val_accuracy": val_acc,
        }
        history.append(record)
        if on_epoch is not None:
            on_epoch(record)
        if val_loss < best_loss:
            best_loss, best_acc, best_epoch, since_best = val_loss, val_acc, epoch, 0
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
        else:
            since_best += 1
        if since_best >= config.patience or (
            config.max_steps is not None and steps >= config.max_steps
        ):
            break
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(
        model,
        best_epoch,
        float(best_loss),
        best_acc,
        time.perf_counter() - start,
        len(train_idx),
        len(val_idx),
        history,
    )
