"""Test-set metrics of a landmark classifier and its confusion-matrix figure."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.classifier.dataset import LandmarkDataset
from agent.classifier.inference import LandmarkClassifier


@dataclass(frozen=True)
class EvaluationResult:
    class_names: list[str]
    confusion: np.ndarray  # (C, C) counts, rows = true class, columns = predicted
    accuracy: float  # all test images, argmax over all classes
    accuracy_landmarks_only: float  # landmark images, argmax over the landmark classes only
    accuracy_landmark_images: float  # landmark images, argmax over all classes (none may win)
    n: int

    @property
    def per_class(self) -> dict[str, float]:
        totals = self.confusion.sum(axis=1)
        hits = np.diag(self.confusion)
        return {
            name: (float(hits[i] / totals[i]) if totals[i] else float("nan"))
            for i, name in enumerate(self.class_names)
        }

    def to_dict(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "accuracy_landmarks_only": self.accuracy_landmarks_only,
            "accuracy_landmark_images": self.accuracy_landmark_images,
            "n": self.n,
            "per_class": {k: v for k, v in self.per_class.items() if np.isfinite(v)},
            "class_names": self.class_names,
            "confusion": self.confusion.tolist(),
        }


def evaluate_probabilities(
    probs: np.ndarray, labels: np.ndarray, class_names: list[str], has_none_class: bool
) -> EvaluationResult:
    """Metrics from (N, C) probability vectors and (N,) true class indices."""
    probs, labels = np.asarray(probs, dtype=float), np.asarray(labels, dtype=np.int64)
    n_classes = len(class_names)
    if probs.ndim != 2 or probs.shape != (len(labels), n_classes):
        raise ValueError(
            f"probabilities {probs.shape} do not match {len(labels)} labels x {n_classes} classes"
        )
    if len(labels) == 0:
        raise ValueError("empty test set")
    if labels.min() < 0 or labels.max() >= n_classes:
        raise ValueError(f"labels outside 0..{n_classes - 1}")
    predicted = probs.argmax(axis=1)
    confusion = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(confusion, (labels, predicted), 1)
    n_landmarks = n_classes - 1 if has_none_class else n_classes
    landmark = labels < n_landmarks
    if landmark.any():
        restricted = probs[landmark, :n_landmarks].argmax(axis=1)
        acc_landmarks = float((restricted == labels[landmark]).mean())
        acc_landmark_images = float((predicted[landmark] == labels[landmark]).mean())
    else:
        acc_landmarks = acc_landmark_images = float("nan")
    return EvaluationResult(
        list(class_names),
        confusion,
        float((predicted == labels).mean()),
        acc_landmarks,
        acc_landmark_images,
        int(len(labels)),
    )


def evaluate_classifier(
    classifier: LandmarkClassifier, data: LandmarkDataset, batch_size: int = 512
) -> EvaluationResult:
    if data.metadata.get("map_id") != classifier.map_id:
        raise ValueError(
            f"dataset map_id {data.metadata.get('map_id')} differs from the model's "
            f"map_id {classifier.map_id}"
        )
    if data.class_names != classifier.class_names:
        raise ValueError(
            f"dataset classes {data.class_names} differ from the model's {classifier.class_names}"
        )
    probs = np.concatenate(
        [
            classifier.predict_batch(data.images[i : i + batch_size])
            for i in range(0, len(data.labels), batch_size)
        ]
    )
    return evaluate_probabilities(
        probs, data.labels, classifier.class_names, classifier.has_none_class
    )


def plot_confusion(result: EvaluationResult, path: str | Path, title: str = "") -> Path:
    """Row-normalised confusion matrix with class names on both axes (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    totals = result.confusion.sum(axis=1, keepdims=True)
    rates = result.confusion / np.maximum(totals, 1)
    n = len(result.class_names)
    fig, ax = plt.subplots(figsize=(0.5 * n + 3, 0.5 * n + 2.5))
    image = ax.imshow(rates, cmap="Blues", vmin=0.0, vmax=1.0)
    ax.set_xticks(range(n), result.class_names, rotation=70, ha="right", fontsize=8)
    ax.set_yticks(range(n), result.class_names, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for i, j in zip(*np.nonzero(result.confusion)):
        ax.text(
            j,
            i,
            str(result.confusion[i, j]),
            ha="center",
            va="center",
            fontsize=6,
            color="white" if rates[i, j] > 0.5 else "black",
        )
    ax.set_title(
        title
        or f"accuracy {result.accuracy:.3f} (landmarks only "
        f"{result.accuracy_landmarks_only:.3f}), n={result.n}"
    )
    fig.colorbar(image, ax=ax, fraction=0.04)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
