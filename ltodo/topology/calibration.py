"""Calibration of the over/under classifier: temperature scaling and expected calibration error.

The crossing correction (:mod:`ltodo.topology.correction`) multiplies the two visits' probabilities,
so it needs *calibrated* probabilities: among visits given ``p = 0.8``, 80 % should really be over.
A network trained with BCE is usually over-confident; temperature scaling fixes that with one
parameter fitted on held-out data: ``p = sigmoid(logit / T)``. The reference pipeline instead
thresholds the raw score at 0.275 and maps it linearly to a confidence in ``[0.5, 1]``, which is not a
probability; use :func:`fit_temperature` on the validation set instead.

Pure numpy (no torch needed): the trained model only has to export logits.
"""

from __future__ import annotations

import numpy as np


def _check(logits: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(logits, dtype=float).reshape(-1)
    y = np.asarray(labels).reshape(-1)
    if len(x) != len(y) or len(x) == 0:
        raise ValueError(f"need as many labels as scores, at least one: got {len(x)} and {len(y)}")
    if not np.all(np.isfinite(x)):
        raise ValueError("scores must be finite")
    if not np.all((y == 0) | (y == 1)):
        raise ValueError("labels must be 0 (under) or 1 (over)")
    return x, y.astype(float)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Numerically stable logistic function."""
    x = np.asarray(x, dtype=float)
    return np.where(x >= 0, 1 / (1 + np.exp(-np.abs(x))), np.exp(-np.abs(x)) / (1 + np.exp(-np.abs(x))))


def _nll(scale: float, x: np.ndarray, y: np.ndarray) -> float:
    z = scale * x
    # -log sigmoid(z) for y = 1, -log(1 - sigmoid(z)) for y = 0, stable
    return float(np.mean(np.logaddexp(0.0, -z) * y + np.logaddexp(0.0, z) * (1 - y)))


def fit_temperature(logits: np.ndarray, labels: np.ndarray, lo: float = 0.05, hi: float = 20.0) -> float:
    """The temperature ``T`` in ``[lo, hi]`` minimising the negative log-likelihood of
    ``sigmoid(logits / T)`` against ``labels`` (1 = over).

    The loss is convex in ``1 / T``, so a golden-section search on ``1 / T`` finds the optimum to
    ``1e-6`` relative precision.

    >>> rng = np.random.default_rng(0)
    >>> truth = rng.normal(0, 2, 4000)                      # true logits
    >>> y = (rng.random(4000) < sigmoid(truth)).astype(int)
    >>> round(fit_temperature(3 * truth, y), 1)              # a model 3x over-confident
    3.0
    """
    x, y = _check(logits, labels)
    if not 0 < lo < hi:
        raise ValueError(f"need 0 < lo < hi, got {lo}, {hi}")
    a, b = 1.0 / hi, 1.0 / lo
    g = (np.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = _nll(c, x, y), _nll(d, x, y)
    while b - a > 1e-6 * (a + b):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = _nll(c, x, y)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = _nll(d, x, y)
    return float(2.0 / (a + b))


def calibrated(logits: np.ndarray, temperature: float) -> np.ndarray:
    """``sigmoid(logits / temperature)``: the probabilities to hand to the crossing correction."""
    if not temperature > 0:
        raise ValueError(f"temperature must be positive, got {temperature}")
    return sigmoid(np.asarray(logits, dtype=float) / temperature)


def expected_calibration_error(probs: np.ndarray, labels: np.ndarray, bins: int = 15) -> float:
    """Top-label ECE: visits binned by confidence ``max(p, 1 - p)`` into ``bins`` equal-width bins
    of ``[0.5, 1]``; the bin-size-weighted mean of ``|accuracy - mean confidence|``.

    >>> expected_calibration_error(np.array([0.9, 0.9, 0.1, 0.1]), np.array([1, 1, 0, 0]))
    0.1
    """
    p = np.asarray(probs, dtype=float).reshape(-1)
    if not np.all((p >= 0) & (p <= 1)):
        raise ValueError("probabilities must lie in [0, 1]")
    _, y = _check(np.zeros_like(p), labels)
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    conf = np.maximum(p, 1 - p)
    correct = (p >= 0.5) == (y == 1)
    which = np.minimum(((conf - 0.5) / 0.5 * bins).astype(int), bins - 1)
    total = 0.0
    for b in range(bins):
        sel = which == b
        if np.any(sel):
            total += sel.mean() * abs(correct[sel].mean() - conf[sel].mean())
    return round(float(total), 12)
