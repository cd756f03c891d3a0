"""Temperature scaling (Guo et al. 2017) of the CNN's logits, and the expected calibration error.

p(z_i | O^i) = softmax(logits / T): one scalar T > 0 fitted by minimising the negative
log-likelihood on a held-out validation split; argmax (accuracy) is unchanged. T > 1 softens an
overconfident network, which matters here because the vectors are multiplied (NBC/WNBC, eq 12)
and then weight particles (eq 20).
"""

from __future__ import annotations

import numpy as np

from agent.classifier.dataset import NONE_CLASS_NAME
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


# ---- view calibration: the CNN's vector as a likelihood on the robots' own views ----------------
#
# The network is trained and temperature-scaled on a data set with (about) equal class shares, so
# p(z | O = l) is proportional to its output p_l only if its mistakes on the robots' views are the
# mistakes it makes on that data set. They are not: along the routes most views show no landmark
# (~60 %), and the CNN reads 17 % of those as a landmark (lime_gym, navy_police, pink_cafe most
# often) against 2 % of landmark views read as "none". Eq (20) then takes a hallucinated landmark as
# strong evidence for the places where that landmark is on the optical axis.
#
# The correction is the label-shift-aware form of vector scaling: fit per-class offsets b by NLL of
# softmax(log p + b) on captured views (labels known offline: the world's camera), so that it
# estimates the operational posterior p_op(l | z); the likelihood is that posterior over the
# operational class shares pi_l:
#     p(z | O = l)  ~  p_op(l | z) / pi_l  ~  p_l * exp(b_l - log pi_l) = p_l * w_l.
# The per-class log w (zero mean) goes to the model card ("view_calibration") and the measurement
# model multiplies the vector by w before eq (20) (agent/measurement_model.py).


def fit_view_log_weights(
    probs: np.ndarray, labels: np.ndarray, prior_strength: float = 1.0, iterations: int = 50
) -> tuple[np.ndarray, dict]:
    """Per-class log w (C,), zero mean, and a report, from (N, C) vectors and (N,) true labels.

    b minimises mean NLL of softmax(log p + b) + prior_strength * |b|^2 / (2 N) (a N(0, 1) prior on
    each offset, so a class never seen keeps b near 0) by damped Newton steps (the objective is
    convex); pi_l = (n_l + 1) / (N + C)."""
    probs, labels = _check(probs, labels)
    if np.any(probs < 0) or not np.allclose(probs.sum(axis=1), 1.0, atol=1e-6):
        raise ValueError("probs must be probability vectors (rows >= 0 summing to 1)")
    if not prior_strength > 0:
        raise ValueError(f"prior_strength must be > 0, got {prior_strength}")
    n, c = probs.shape
    log_p = np.log(np.maximum(probs, 1e-300))
    target = np.bincount(labels, minlength=c) / n
    lam = prior_strength / n

    def objective(b: np.ndarray) -> tuple[float, np.ndarray]:
        s = log_p + b
        top = s.max(axis=1, keepdims=True)
        log_norm = top[:, 0] + np.log(np.exp(s - top).sum(axis=1))
        value = float(np.mean(log_norm - s[np.arange(n), labels]) + 0.5 * lam * b @ b)
        return value, np.exp(s - log_norm[:, None])

    b = np.zeros(c)
    value, q = objective(b)
    before = value
    for _ in range(iterations):
        gradient = q.mean(axis=0) - target + lam * b
        hessian = np.diag(q.mean(axis=0)) - (q.T @ q) / n + lam * np.eye(c)
        step = np.linalg.solve(hessian, gradient)
        scale = 1.0
        while True:
            candidate = b - scale * step
            new_value, new_q = objective(candidate)
            if new_value <= value or scale < 1e-6:
                break
            scale *= 0.5
        converged = value - new_value < 1e-12
        b, value, q = candidate, new_value, new_q
        if converged:
            break
    shares = (np.bincount(labels, minlength=c) + 1.0) / (n + c)
    log_w = b - np.log(shares)
    log_w = log_w - log_w.mean()
    report = {
        "n": int(n),
        "nll_before": before,
        "nll_after": value,
        "class_shares": [float(v) for v in shares],
    }
    return log_w, report


def view_calibration_record(probs: np.ndarray, labels: np.ndarray, class_names: list[str]) -> dict:
    """The model card's "view_calibration" from (N, C) captured vectors and (N,) true labels (a
    landmark index, or < 0 = no landmark in view: the "none" class when the model has one, else
    those views are left out)."""
    probs = np.asarray(probs, dtype=np.float64)
    labels = np.asarray(labels)
    n_classes = len(class_names)
    if probs.ndim != 2 or probs.shape[1] != n_classes:
        raise ValueError(f"need (N, {n_classes}) vectors, got {probs.shape}")
    has_none = class_names[-1] == NONE_CLASS_NAME
    if has_none:
        labels = np.where(labels < 0, n_classes - 1, labels)
    else:
        keep = labels >= 0
        probs, labels = probs[keep], labels[keep]
    log_w, report = fit_view_log_weights(probs, labels.astype(np.int64))
    read = probs.argmax(axis=1)
    empty = labels == n_classes - 1 if has_none else np.zeros(len(labels), dtype=bool)

    def share(mask: np.ndarray, hits: np.ndarray) -> float:
        return float(np.mean(hits[mask])) if mask.any() else 0.0

    return {
        "method": "per-class offsets b by NLL of softmax(log p + b) on captured views; "
        "log w = b - log(class share), zero mean (agent/classifier/calibration.py)",
        "class_log_weights": [float(v) for v in log_w],
        **report,
        "none_read_as_landmark": share(empty, read != n_classes - 1),
        "landmark_read_as_none": share(~empty, read == n_classes - 1) if has_none else 0.0,
        "landmark_accuracy": share(~empty, read == labels),
    }
