"""Time windows over per-step quantities, computed with cumulative sums in O(T)."""

from __future__ import annotations

import numpy as np


def window_bounds(
    times: np.ndarray, width: float, mode: str, *, min_count: int = 1, exclude_self: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Index bounds ``[a_i, b_i)`` of the steps inside each step's window.

    ``times`` are the steps' end times (seconds). ``mode="centred"`` takes steps within
    ``width/2`` either side; ``"causal"`` takes steps within ``width`` before and including
    step i. Windows are widened to hold at least ``min_count`` steps (besides step i itself when
    ``exclude_self``), as far as the record allows.
    """
    n = times.shape[0]
    idx = np.arange(n)
    extra = 1 if exclude_self else 0
    # Steps exactly on a window edge (regular sampling makes many) are included whatever the
    # rounding of the time stamps, so shifting the clock does not change any window.
    eps = 1e-6 * float(np.median(np.diff(times))) if n > 1 else 0.0
    if mode == "centred":
        a = np.searchsorted(times, times - 0.5 * width - eps, side="left")
        b = np.searchsorted(times, times + 0.5 * width + eps, side="right")
        need = min_count + extra
        short = (b - a) < need
        if np.any(short):
            half_lo = (need - 1) // 2
            a_min = np.clip(idx - half_lo, 0, None)
            b_min = np.clip(a_min + need, None, n)
            a_min = np.clip(b_min - need, 0, None)
            a = np.where(short, np.minimum(a, a_min), a)
            b = np.where(short, np.maximum(b, b_min), b)
    elif mode == "causal":
        a = np.searchsorted(times, times - width + eps, side="right")
        b = idx + 1 if not exclude_self else idx
        if exclude_self:
            # Past-only window; step i is not in it.
            a = np.minimum(a, np.clip(idx - min_count, 0, None))
            return a, b
        a = np.minimum(a, np.clip(b - min_count, 0, None))
    else:  # pragma: no cover - validated by callers
        raise ValueError(mode)
    return a, b


def window_sum(values: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum(values[a_i:b_i])`` for every i; values (n,) or (n, D)."""
    c = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(values, axis=0)])
    return c[b] - c[a]
