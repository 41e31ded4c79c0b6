"""Calibration of goal probabilities: reliability tables and the expected calibration error.

A belief is calibrated when, of all the times it gives a goal probability p, that goal is the
intended one a share p of the time. :func:`reliability` bins the probabilities in ``n_bins``
equal bins of [0, 1] and compares each bin's mean probability with the frequency of the goal
being right; the expected calibration error is the count-weighted mean absolute gap,
``ECE = sum_b (n_b / n) |freq_b - mean_b|``. ``kind="all"`` scores every goal's probability on
every sample (what a controller thresholding any goal's probability needs); ``kind="top"``
scores only the most probable goal's (the usual classifier form).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ._validation import as_array, as_choice, as_int
from .exceptions import InsufficientDataError, ValidationError

__all__ = ["Reliability", "reliability"]


class Reliability(NamedTuple):
    """A reliability table: per bin ``lower`` and ``upper`` edges, ``count`` of probabilities,
    their ``mean`` and the ``frequency`` of the goal being right (NaN for an empty bin, which
    carries no weight); ``ece`` the expected calibration error; ``n`` the probabilities scored."""

    lower: np.ndarray
    upper: np.ndarray
    count: np.ndarray
    mean: np.ndarray
    frequency: np.ndarray
    ece: float
    n: int

    def to_frame(self) -> Any:
        """The table as a pandas DataFrame (one row per bin)."""
        import pandas as pd

        return pd.DataFrame(
            {
                "bin": [
                    f"[{a:.1f}, {b:.1f}{']' if b >= 1 else ')'}"
                    for a, b in zip(self.lower, self.upper, strict=True)
                ],
                "count": self.count,
                "mean_probability": self.mean,
                "frequency_right": self.frequency,
            }
        )


def reliability(probs: Any, truth: Any, *, n_bins: int = 10, kind: str = "all") -> Reliability:
    """Reliability table and expected calibration error of goal probabilities.

    Parameters
    ----------
    probs : (n, K)
        Goal probabilities per sample (rows sum to 1), e.g. ``GoalTracker().fit(traj).goal_probs_``
        or the stacked ``Belief.goal_probs``; pool records by concatenating them.
    truth : (n,)
        The intended goal's index per sample.
    n_bins : int
        Equal bins over [0, 1] (the last one closed).
    kind : {"all", "top"}
        Score every goal's probability, or only the most probable goal's.
    """
    p = as_array("probs", probs, ndim=2)
    true = as_array("truth", truth, ndim=1)
    if p.shape[0] != true.shape[0]:
        raise ValidationError(
            f"truth: expected {p.shape[0]} goal indices (one per row of probs), got {true.shape[0]}"
        )
    if p.shape[0] == 0 or p.shape[1] == 0:
        raise InsufficientDataError(f"probs: nothing to score, shape {p.shape}")
    if np.any(p < 0) or np.any(np.abs(p.sum(axis=1) - 1.0) > 1e-6):
        raise ValidationError("probs: expected non-negative rows that sum to 1")
    if np.any(true != np.round(true)) or np.any((true < 0) | (true >= p.shape[1])):
        raise ValidationError(
            f"truth: expected integer goal indices in [0, {p.shape[1]}), got {np.unique(true)}"
        )
    n_bins = as_int("n_bins", n_bins, minimum=1)
    kind = as_choice("kind", kind, ("all", "top"))
    true = true.astype(int)
    if kind == "all":
        value = p.ravel()
        right = (np.arange(p.shape[1])[None, :] == true[:, None]).ravel()
    else:
        best = np.argmax(p, axis=1)
        value, right = p[np.arange(p.shape[0]), best], best == true
    b = np.minimum((value * n_bins).astype(int), n_bins - 1)
    count = np.bincount(b, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(b, weights=value, minlength=n_bins) / count
        freq = np.bincount(b, weights=right.astype(float), minlength=n_bins) / count
    full = count > 0
    ece = float(np.sum(count[full] * np.abs(freq[full] - mean[full])) / value.size)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    return Reliability(edges[:-1], edges[1:], count, mean, freq, ece, int(value.size))
