"""Temperature scaling (Guo et al. 2017) of the CNN's logits, and the expected calibration error.

p(z_i | O^i) = softmax(logits / T): one scalar T > 0 fitted by minimising the negative
log-likelihood on a held-out validation split; argmax (accuracy) is unchanged. T > 1 softens an
overconfident network, which matters here because the vectors are multiplied (NBC/WNBC, eq 12)
and then weight particles (eq 20).
"""

from __future__ import annotations

import numpy as np

from agent.classifier.inference import softmax_float64

_LOG_T_RANGE = (np.log(0.05), np.log(20.0))


def _check(logits: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    logits = np.asarray(logits, dtype=np.float64)
    labels = np.asarray(labels)
    if logits.ndim != 2 or labels.shape != (logits.shape[0],) or logits.shape[0] == 0:
        raise ValueError(
            f"need (N, C) logits and (N,) labels with N > 0, got {logits.shape} and {labels.shape}"
        )
    if (
        not np.issubdtype(labels.dtype, np.integer)
        or labels.min() < 0
        or labels.max() >= logits.shape[1]
    ):
        raise ValueError(f"labels must be integers in [0, {logits.shape[1] - 1}]")
    if not np.all(np.isfinite(logits)):
        raise ValueError("logits must be finite")
    return logits, labels.astype(np.int64)


def negative_log_likelihood(logits: np.ndarray, labels: np.ndarray, temperature: float) -> float:
    """Mean -log softmax(logits / T)[label]."""
    logits, labels = _check(logits, labels)
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    z = logits / temperature
    z = z - z.max(axis=1, keepdims=True)
    log_norm = np.log(np.exp(z).sum(axis=1))
    return float(np.mean(log_norm - z[np.arange(len(labels)), labels]))


def fit_temperature(logits: np.ndarray, labels: np.ndarray, iterations: int = 80) -> float:
    """T minimising the validation NLL, by golden-section search on log T in [0.05, 20] (NLL is
    unimodal in T for fixed logits)."""
    logits, labels = _check(logits, labels)
    lo, hi = _LOG_T_RANGE
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa = negative_log_likelihood(logits, labels, float(np.exp(a)))
    fb = negative_log_likelihood(logits, labels, float(np.exp(b)))
    for _ in range(iterations):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = negative_log_likelihood(logits, labels, float(np.exp(a)))
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = negative_log_likelihood(logits, labels, float(np.exp(b)))
    return float(np.exp((lo + hi) / 2.0))


def expected_calibration_error(probs: np.ndarray, labels: np.ndarray, n_bins: int = 15) -> float:
    """ECE: sum over equal-width confidence bins of (bin share) * |accuracy - mean confidence|."""
    probs, labels = _check(probs, labels)
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    confidence = probs.max(axis=1)
    correct = (probs.argmax(axis=1) == labels).astype(np.float64)
    bins = np.clip(np.ceil(confidence * n_bins).astype(np.int64) - 1, 0, n_bins - 1)
    gap = np.bincount(bins, weights=correct - confidence, minlength=n_bins)
    return float(np.abs(gap).sum() / len(labels))


def calibration_report(logits: np.ndarray, labels: np.ndarray, temperature: float) -> dict:
    """NLL and ECE at T = 1 and at `temperature` (for the model card)."""
    before = softmax_float64(np.asarray(logits, dtype=np.float64))
    after = softmax_float64(np.asarray(logits, dtype=np.float64) / temperature)
    return {
        "n": int(len(labels)),
        "nll_before": negative_log_likelihood(logits, labels, 1.0),
        "nll_after": negative_log_likelihood(logits, labels, temperature),
        "ece_before": expected_calibration_error(before, labels),
        "ece_after": expected_calibration_error(after, labels),
    }


def training_validation_indices(labels: np.ndarray, card: dict) -> np.ndarray:
    """Indices of the validation split that `train_classifier` carved from the train set of this
    card.

    Same generator and call as `agent.classifier.train._train` (seed from the card's train_config,
    SeedSequence((seed, 7)), first draw = the stratified split), so the temperature is fitted on
    images the weights were not trained on.
    """
    from agent.classifier.train import stratified_split  # lazy: train imports torch

    try:
        seed = int(card["train_config"]["seed"])
        fraction = float(card["train_config"]["validation_fraction"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            "model card lacks train_config.seed / train_config.validation_fraction"
        ) from None
    rng = np.random.default_rng(np.random.SeedSequence((seed, 7)))
    _, val_idx = stratified_split(np.asarray(labels), fraction, rng)
    expected = card.get("dataset_sizes", {}).get("validation")
    if expected is not None and len(val_idx) != int(expected):
        raise ValueError(
            f"rebuilt validation split has {len(val_idx)} images, the card says {expected}: "
            f"not the train set this model was trained on"
        )
    return val_idx
