"""Temperature scaling (Guo et al. 2017) of the CNN's logits, and the expected calibration error.

p(z_i | O^i) = softmax(logits / T): one scalar T > 0 fitted by minimising the negative
log-likelihood on a held-out validation split; argmax (accuracy) is unchanged. T > 1 softens an
overconfident network, which matters here because the vectors are multiplied (NBC/WNBC, eq 12)
and then weight particles (eq 20).
"""

from __future__ import annotations

import numpy as np

from agent.classifier.dataset import NONE_CLASS_NAME, validation_split

_LOG_T_RANGE = (np.log(0.05), np.log(20.0))


def softmax_float64(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax in float64; non-finite logits -> ValueError (NaN never leaves)."""
    z = np.asarray(logits, dtype=np.float64)
    if not np.all(np.isfinite(z)):
        raise ValueError("classifier produced non-finite logits")
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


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


def negative_log_likelihood(
    logits: np.ndarray, labels: np.ndarray, temperature: float, weights: np.ndarray | None = None
) -> float:
    """Mean -log softmax(logits / T)[label] (weighted by optional importance weights)."""
    logits, labels = _check(logits, labels)
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    w = _weights(weights, len(labels))
    z = logits / temperature
    z = z - z.max(axis=1, keepdims=True)
    log_norm = np.log(np.exp(z).sum(axis=1))
    return float(np.mean(w * (log_norm - z[np.arange(len(labels)), labels])))


def fit_temperature(
    logits: np.ndarray,
    labels: np.ndarray,
    iterations: int = 80,
    weights: np.ndarray | None = None,
) -> float:
    """T minimising the (weighted) validation NLL, by golden-section search on log T in [0.05, 20]
    (NLL is unimodal in T for fixed logits)."""
    logits, labels = _check(logits, labels)
    lo, hi = _LOG_T_RANGE
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa = negative_log_likelihood(logits, labels, float(np.exp(a)), weights)
    fb = negative_log_likelihood(logits, labels, float(np.exp(b)), weights)
    for _ in range(iterations):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = negative_log_likelihood(logits, labels, float(np.exp(a)), weights)
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = negative_log_likelihood(logits, labels, float(np.exp(b)), weights)
    return float(np.exp((lo + hi) / 2.0))


def expected_calibration_error(
    probs: np.ndarray, labels: np.ndarray, n_bins: int = 15, weights: np.ndarray | None = None
) -> float:
    """ECE: sum over equal-width confidence bins of (bin share) * |accuracy - mean confidence|
    (shares and means weighted by optional importance weights)."""
    probs, labels = _check(probs, labels)
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    w = _weights(weights, len(labels))
    confidence = probs.max(axis=1)
    correct = (probs.argmax(axis=1) == labels).astype(np.float64)
    bins = np.clip(np.ceil(confidence * n_bins).astype(np.int64) - 1, 0, n_bins - 1)
    gap = np.bincount(bins, weights=w * (correct - confidence), minlength=n_bins)
    return float(np.abs(gap).sum() / w.sum())


def calibration_report(
    logits: np.ndarray, labels: np.ndarray, temperature: float, weights: np.ndarray | None = None
) -> dict:
    """NLL and ECE at T = 1 and at `temperature` (for the model card; weighted by optional
    importance weights)."""
    before = softmax_float64(np.asarray(logits, dtype=np.float64))
    after = softmax_float64(np.asarray(logits, dtype=np.float64) / temperature)
    return {
        "n": int(len(labels)),
        "nll_before": negative_log_likelihood(logits, labels, 1.0, weights),
        "nll_after": negative_log_likelihood(logits, labels, temperature, weights),
        "ece_before": expected_calibration_error(before, labels, weights=weights),
        "ece_after": expected_calibration_error(after, labels, weights=weights),
    }


def training_validation_indices(
    labels: np.ndarray, card: dict, groups: np.ndarray | None = None
) -> np.ndarray:
    """Indices of the validation split that `train_classifier` carved from the train set of this
    card.

    Same generator and call as `agent.classifier.train._train` (seed from the card's train_config,
    SeedSequence((seed, 7)), first draw = the validation split), so the temperature is fitted on
    images the weights were not trained on.
    """
    try:
        seed = int(card["train_config"]["seed"])
        fraction = float(card["train_config"]["validation_fraction"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            "model card lacks train_config.seed / train_config.validation_fraction"
        ) from None
    rng = np.random.default_rng(np.random.SeedSequence((seed, 7)))
    _, val_idx = validation_split(np.asarray(labels), groups, fraction, rng)
    expected = card.get("dataset_sizes", {}).get("validation")
    if expected is not None and len(val_idx) != int(expected):
        raise ValueError(
            f"rebuilt validation split has {len(val_idx)} images, the card says {expected}: "
            f"not the train set this model was trained on"
        )
    return val_idx


# ---- view calibration: the CNN's vector on the robots' own views -------------------------------
#
# A network trained and temperature-scaled on one distribution of views gives p(O = l | z) under
# that distribution's class shares and mistakes. On the robots' routes most views show no landmark,
# and a CNN trained on balanced facade views reads many of them as one; even a CNN trained on route
# views sees them in other shares than the robots do (the route dataset draws rare classes and
# views near facade edges more often). The view calibration fits per-class offsets b by NLL of
# softmax(log p + b) on views distributed as the robots' own (captured runs, or route views with
# their importance weights), so that
#     q = softmax(log p + b)   estimates the operational posterior p_op(O = l | z),
# and the likelihood the filter needs (eq 20) is that posterior over the operational class shares:
#     p(z | O = l)  ~  q_l / pi_l.
# The card's "view_calibration" holds b ("offsets") and pi ("class_shares"); RobotPipeline turns
# the CNN's vector into q, the gossip carries q, the fusion (agent/fusion.py) multiplies
# likelihoods q / pi, and the measurement model divides the fused posterior by pi before eq (20).
# "class_log_weights" = b - log pi (zero mean) is p's weight in one step (the record of cards made
# before issue 19, which applied it to the vector at the measurement update).


def _weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    if weights is None:
        return np.ones(n)
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (n,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
        raise ValueError(f"weights must be ({n},) finite and > 0, got shape {weights.shape}")
    return weights * (n / weights.sum())


def fit_view_offsets(
    probs: np.ndarray,
    labels: np.ndarray,
    weights: np.ndarray | None = None,
    prior_strength: float = 1.0,
    iterations: int = 50,
) -> tuple[np.ndarray, dict]:
    """Per-class offsets b (C,), zero mean, and a report, from (N, C) vectors, (N,) true labels
    and optional (N,) importance weights (mean-normalised).

    b minimises the weighted mean NLL of softmax(log p + b) + prior_strength * |b|^2 / (2 N) (a
    N(0, 1) prior on each offset, so a class never seen keeps b near 0) by damped Newton steps
    (the objective is convex). The report's class shares pi_l = (weighted n_l + 1) / (N + C)."""
    probs, labels = _check(probs, labels)
    if np.any(probs < 0) or not np.allclose(probs.sum(axis=1), 1.0, atol=1e-6):
        raise ValueError("probs must be probability vectors (rows >= 0 summing to 1)")
    if not prior_strength > 0:
        raise ValueError(f"prior_strength must be > 0, got {prior_strength}")
    n, c = probs.shape
    w = _weights(weights, n)
    log_p = np.log(np.maximum(probs, 1e-300))
    target = np.bincount(labels, weights=w, minlength=c) / n
    lam = prior_strength / n

    def objective(b: np.ndarray) -> tuple[float, np.ndarray]:
        s = log_p + b
        top = s.max(axis=1, keepdims=True)
        log_norm = top[:, 0] + np.log(np.exp(s - top).sum(axis=1))
        value = float(np.mean(w * (log_norm - s[np.arange(n), labels])) + 0.5 * lam * b @ b)
        return value, np.exp(s - log_norm[:, None])

    b = np.zeros(c)
    value, q = objective(b)
    before = value
    for _ in range(iterations):
        wq = q * w[:, None]
        gradient = wq.mean(axis=0) - target + lam * b
        hessian = np.diag(wq.mean(axis=0)) - (wq.T @ q) / n + lam * np.eye(c)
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
    shares = (np.bincount(labels, weights=w, minlength=c) + 1.0) / (n + c)
    report = {
        "n": int(n),
        "nll_before": before,
        "nll_after": value,
        "class_shares": [float(v) for v in shares],
    }
    return b - b.mean(), report


def fit_view_log_weights(
    probs: np.ndarray,
    labels: np.ndarray,
    prior_strength: float = 1.0,
    iterations: int = 50,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """log w = b - log pi (C,), zero mean: the vector's weight toward the likelihood in one step
    (fit_view_offsets), and the report."""
    b, report = fit_view_offsets(probs, labels, weights, prior_strength, iterations)
    log_w = b - np.log(report["class_shares"])
    return log_w - log_w.mean(), report


class ViewCalibration:
    """The card's view calibration: q = softmax(log p + b) (the operational posterior) and the
    class shares pi the likelihood q / pi divides by."""

    def __init__(self, offsets: np.ndarray, class_shares: np.ndarray) -> None:
        self.offsets = np.asarray(offsets, dtype=np.float64)
        self.class_shares = np.asarray(class_shares, dtype=np.float64)
        if (
            self.offsets.ndim != 1
            or self.class_shares.shape != self.offsets.shape
            or not np.all(np.isfinite(self.offsets))
            or not np.all(np.isfinite(self.class_shares))
            or np.any(self.class_shares <= 0)
        ):
            raise ValueError(
                "view calibration needs finite offsets and positive class shares of one length, "
                f"got shapes {self.offsets.shape} and {self.class_shares.shape}"
            )
        self.class_shares = self.class_shares / self.class_shares.sum()
        self._factor = np.exp(self.offsets - self.offsets.max())

    @property
    def log_prior(self) -> np.ndarray:
        """log pi (C,): the operational class shares."""
        return np.log(self.class_shares)

    def posterior(self, probs: np.ndarray) -> np.ndarray:
        """(..., C) q = softmax(log p + b) of classifier vectors p."""
        weighted = np.asarray(probs, dtype=np.float64) * self._factor
        return weighted / weighted.sum(axis=-1, keepdims=True)

    @classmethod
    def from_record(cls, record: dict, n_classes: int) -> ViewCalibration:
        """From a card's "view_calibration" (`offsets` and `class_shares`; a card made before issue
        19 has `class_log_weights` = b - log pi and `class_shares`, from which b follows)."""
        try:
            shares = np.asarray(record["class_shares"], dtype=np.float64)
            if "offsets" in record:
                offsets = np.asarray(record["offsets"], dtype=np.float64)
            else:
                offsets = np.asarray(record["class_log_weights"], dtype=np.float64) + np.log(
                    np.maximum(shares, 1e-300)
                )
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                "model card view_calibration must hold lists 'offsets' (or 'class_log_weights') "
                "and 'class_shares' of numbers"
            ) from None
        if offsets.shape != (n_classes,) or shares.shape != (n_classes,):
            raise ValueError(
                f"model card view_calibration must hold {n_classes} offsets and class shares, got "
                f"{offsets.shape} and {shares.shape}"
            )
        if not (
            np.all(np.isfinite(offsets)) and np.all(np.isfinite(shares)) and np.all(shares > 0)
        ):
            raise ValueError(
                "model card view_calibration: offsets must be finite and class shares > 0"
            )
        if np.ptp(offsets) > 20.0:
            raise ValueError(
                f"model card view_calibration offsets span {np.ptp(offsets):.1f} > 20 "
                f"(a factor e^20 between classes): not a calibration"
            )
        return cls(offsets, shares)


def view_calibration_record(
    probs: np.ndarray,
    labels: np.ndarray,
    class_names: list[str],
    weights: np.ndarray | None = None,
) -> dict:
    """The model card's "view_calibration" from (N, C) vectors of views like the robots' own and
    (N,) true labels (a landmark index, or < 0 = no landmark in view: the "none" class when the
    model has one, else those views are left out), with optional importance weights."""
    probs = np.asarray(probs, dtype=np.float64)
    labels = np.asarray(labels)
    n_classes = len(class_names)
    if probs.ndim != 2 or probs.shape[1] != n_classes:
        raise ValueError(f"need (N, {n_classes}) vectors, got {probs.shape}")
    w = _weights(weights, len(labels))
    has_none = class_names[-1] == NONE_CLASS_NAME
    if has_none:
        labels = np.where(labels < 0, n_classes - 1, labels)
    else:
        keep = labels >= 0
        probs, labels, w = probs[keep], labels[keep], w[keep]
    labels = labels.astype(np.int64)
    offsets, report = fit_view_offsets(probs, labels, w)
    log_w = offsets - np.log(report["class_shares"])
    read = probs.argmax(axis=1)
    empty = labels == n_classes - 1 if has_none else np.zeros(len(labels), dtype=bool)

    def share(mask: np.ndarray, hits: np.ndarray) -> float:
        return float(np.sum(w[mask] * hits[mask]) / np.sum(w[mask])) if mask.any() else 0.0

    return {
        "method": "per-class offsets b by NLL of softmax(log p + b) on views like the robots' own; "
        "likelihood q / class share (agent/classifier/calibration.py)",
        "offsets": [float(v) for v in offsets],
        "class_log_weights": [float(v) for v in log_w - log_w.mean()],
        **report,
        "none_read_as_landmark": share(empty, read != n_classes - 1),
        "landmark_read_as_none": share(~empty, read == n_classes - 1) if has_none else 0.0,
        "landmark_accuracy": share(~empty, read == labels),
    }


def route_calibration(
    logits: np.ndarray, labels: np.ndarray, weights: np.ndarray, class_names: list[str]
) -> tuple[dict, dict]:
    """The card's "calibration" (temperature) and "view_calibration", both fitted on route views
    held out from training (their logits, class labels with none last, importance weights): the
    importance weights make the fits those of the robots' own views."""
    temperature = fit_temperature(logits, labels, weights=weights)
    calibration = {
        "temperature": temperature,
        "method": "temperature scaling, importance-weighted NLL on the validation split (route "
        "views of held-out dataset seeds)",
        "validation": calibration_report(logits, labels, temperature, weights),
    }
    probs = softmax_float64(np.asarray(logits, dtype=np.float64) / temperature)
    view = view_calibration_record(probs, labels, class_names, weights)
    view["source"] = "validation split of the route dataset (held-out dataset seeds), weighted"
    return calibration, view
