"""Settledness (paper eq 11–12), offline and streaming.

Over a causal window of ``window_s`` seconds the drift signal-to-noise ratio
``R = |mean(v)| / std(v)`` of the hand velocity ``v`` is large while the hand travels and small
while it lingers. With a robust centre and spread (median and MAD, the MAD floored) of the steps
that look settled, ``S_settled = (1 + erf((c - R) / (sqrt(2) MAD))) / 2`` where ``c`` is the
pure-diffusion null's 95th percentile of ``R`` plus two MADs; ``S_move = 1 - S_settled``.

:func:`settledness` scores a whole record (the robust statistics of the whole record);
:class:`SettledScore` is its causal, constant-cost streaming form (the robust statistics of a
bounded history), the per-sample core of :class:`psychic.OnlineInference`.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right, insort
from collections import deque
from collections.abc import Sequence
from functools import reduce
from operator import add, mul, sub
from typing import Any, NamedTuple

import numpy as np
from scipy.special import chdtri, erf

from ._windows import window_bounds, window_sum
from .trajectory import Trajectory

__all__ = ["MAD_FLOOR", "SETTLE_WINDOW_S", "Settled", "SettledScore", "SortedWindow", "settledness"]

#: The settledness window (s) and the MAD floor relative to the median: the defaults of
#: settledness, SettledScore and the goal trackers built on them.
SETTLE_WINDOW_S = 0.5
MAD_FLOOR = 0.05

_MAD = 1.482602218505602
_NULL95_1D = float(np.sqrt(chdtri(1, 0.05)))
_SQRT2 = math.sqrt(2.0)


def _snr(mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drift signal-to-noise ratios: combined over axes (...,) and per axis (..., D)."""
    speed = np.linalg.norm(mean, axis=-1)
    spread = np.sqrt(var.sum(axis=-1) / var.shape[-1])
    tiny = 1e-12 + 1e-9 * np.max(spread, initial=0.0)
    per_axis = np.abs(mean) / (np.sqrt(var) + tiny)
    return speed / (spread + tiny), per_axis


def _robust(ref: np.ndarray, mad_floor: float) -> tuple[float, float]:
    med = float(np.median(ref))
    mad = _MAD * float(np.median(np.abs(ref - med)))
    return med, max(mad, mad_floor * max(med, 1e-12), 1e-12)


def _s_settled(r: Any, null95: Any, mad: Any) -> np.ndarray:
    """Eq 12 with its centre at the null's 95th percentile plus two MADs (module docstring)."""
    centre = np.asarray(null95) + 2.0 * np.asarray(mad)
    return 0.5 * (1.0 + erf((centre - np.asarray(r)) / (np.sqrt(2.0) * np.asarray(mad))))


def settledness(
    traj: Trajectory, window_s: float = SETTLE_WINDOW_S, mad_floor: float = MAD_FLOOR
) -> np.ndarray:
    """``S_settled`` (T,) in [0, 1] from the windowed drift SNR (eq 11–12).

    The robust centre and spread are those of the steps that look settled under a
    pure-diffusion null (``R`` below its null 95th percentile ``sqrt(chi2_D(0.95) / n_window)``)
    over the whole record, so a record that is mostly dwelling does not put half of its
    dwelling below ``S_settled = 0.5``; with fewer than five such steps, of all steps.
    """
    v = traj.increments / traj.dt[:, None]
    a, b = window_bounds(traj.t[1:], window_s, "causal", min_count=3)
    n_w = (b - a)[:, None].astype(float)
    mean = window_sum(v, a, b) / n_w
    var = np.maximum(window_sum(v**2, a, b) / n_w - mean**2, 0.0)
    r, _ = _snr(mean, var)
    null95 = np.sqrt(chdtri(traj.n_axes, 0.05) / n_w[:, 0])
    calm = r <= null95
    _, mad = _robust(r[calm] if calm.sum() >= 5 else r, mad_floor)
    s = _s_settled(r, float(np.median(null95)), mad)
    return np.concatenate([[s[0]], s])  # sample 0 inherits the first step's value


class SortedWindow:
    """The last ``size`` values kept sorted: median, MAD and tail counts by bisection.

    Each :meth:`push` is O(size) at most (a list insertion), independent of how many values
    have passed through; the streaming jump detector and :class:`SettledScore` use it.
    """

    __slots__ = ("_hint", "_robust", "order", "size", "srt")

    def __init__(self, size: int) -> None:
        self.size = size
        self.order: deque[float] = deque()
        self.srt: list[float] = []
        self._robust: tuple[float, float] | None = None
        self._hint = 0  # where the last MAD's run of nearest values started: where the next search starts

    def __len__(self) -> int:
        return len(self.srt)

    def push(self, v: float) -> None:
        self.order.append(v)
        insort(self.srt, v)
        if len(self.order) > self.size:
            self.srt.pop(bisect_left(self.srt, self.order.popleft()))
        self._robust = None

    def median(self) -> float:
        """Median of the window, O(1) from the sorted values."""
        n = len(self.srt)
        return 0.5 * (self.srt[(n - 1) // 2] + self.srt[n // 2])

    def median_mad(self) -> tuple[float, float]:
        """Median and normal-consistent MAD (``1.4826 median|v - median|``) of the window."""
        robust = self._robust
        if robust is None:  # computed once per window
            # The k + 1 values nearest the median (k = (n - 1) // 2) are a run srt[i : i + k + 1]
            # of the sorted values, one that a step to either side would not bring nearer: its
            # farther end is the deviations' k-th smallest, the nearer of its two neighbours the
            # next (the values np.partition would select). From one window to the next the run
            # moves by a step or two, so the search walks from the last one's start. A deviation
            # is med - v left of the median and v - med right of it (exactly abs(v - med): IEEE
            # subtraction is antisymmetric); where the run stops, each end and neighbour is on
            # the side its formula takes, or on the median itself (0 either way).
            srt = self.srt
            n = len(srt)
            k = (n - 1) // 2
            med = 0.5 * (srt[k] + srt[n // 2])
            top = n - 1 - k  # the last start of a run of k + 1
            i = self._hint
            i = 0 if i < 0 else (top if i > top else i)
            if i < top and srt[i + k + 1] - med < med - srt[i]:  # the next value right is nearer
                i += 1
                while i < top and srt[i + k + 1] - med < med - srt[i]:
                    i += 1
            else:
                while i > 0 and med - srt[i - 1] < srt[i + k] - med:  # the next value left is nearer
                    i -= 1
            self._hint = i
            left, right = med - srt[i], srt[i + k] - med
            kth = left if left > right else right
            if n & 1:  # odd: the middle deviation twice
                total = kth + kth
            else:
                nxt_left = med - srt[i - 1] if i > 0 else math.inf
                nxt_right = srt[i + k + 1] - med if i < top else math.inf
                total = kth + (nxt_left if nxt_left < nxt_right else nxt_right)
            self._robust = robust = (med, _MAD * 0.5 * total)
        return robust

    def tail_count(self, v: float) -> int:
        """Window values at least as extreme as ``v`` on its side (``v`` itself included)."""
        left = bisect_right(self.srt, v)
        right = len(self.srt) - bisect_left(self.srt, v)
        return min(left, right)


class Settled(NamedTuple):
    """One streaming settledness reading: ``score`` the combined ``S_settled`` (1 = at rest),
    ``axes`` (D,) the per-axis scores, ``direction`` (D,) the unit motion direction and
    ``velocity`` (D,) the window's mean velocity (m/s)."""

    score: float
    axes: np.ndarray
    direction: np.ndarray
    velocity: np.ndarray


class SettledScore:
    """Causal, constant-cost settledness: the streaming form of :func:`settledness`.

    The streaming protocol of :class:`psychic.OnlineInference`: ``reset()`` and
    ``update(t, x) -> Settled`` with the hand position ``x`` (D,) at time ``t`` (s). Keeps the
    velocity sums of the last ``window_s`` seconds and a sorted history of the last ``history``
    calm SNR values (their median and MAD), so each update costs O(history) at most,
    independent of the stream's length. The first sample reads as settled.
    """

    def __init__(
        self, n_axes: int, window_s: float = SETTLE_WINDOW_S, mad_floor: float = MAD_FLOOR, history: int = 400
    ):
        self.n_axes, self.window_s, self.mad_floor, self.history = n_axes, window_s, mad_floor, history
        self._null_d = float(np.sqrt(chdtri(n_axes, 0.05)))
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        d = self.n_axes
        # Per-axis state in Python floats: at D = 3 scalar arithmetic is several times faster
        # than numpy's per-call overhead, and each operation is the same IEEE one.
        self._steps: deque[tuple[float, list[float]]] = deque()
        self._sum = [0.0] * d
        self._sum2 = [0.0] * d
        self._calm = SortedWindow(self.history)  # calm SNR values, combined
        self._calm_axes = [SortedWindow(self.history) for _ in range(d)]
        self._last: tuple[float, list[float]] | None = None

    def _score(self, store: SortedWindow, r: float, null95: float) -> float:
        """:func:`_s_settled` of the SNR ``r`` in Python floats, with the robust spread of
        ``store``, its calm history (which ``r`` joins when at most the null's ``null95``)."""
        if r <= null95:
            store.push(r)
        # max(mad, mad_floor * max(med, 1e-12), 1e-12) written out (Python's max: a later value
        # replaces the current one only when it is larger), as _robust; with fewer than five
        # calm values, of r itself
        if len(store.srt) < 5:
            low = self.mad_floor * (1e-12 if 1e-12 > r else r)
            mad = 1e-12 if 1e-12 > low else low
        else:
            med, mad = store.median_mad()
            low = self.mad_floor * (1e-12 if 1e-12 > med else med)
            mad = low if low > mad else mad
            mad = 1e-12 if 1e-12 > mad else mad
        return 0.5 * (1.0 + math.erf((null95 + 2.0 * mad - r) / (_SQRT2 * mad)))

    def update(self, t: float, x: np.ndarray) -> Settled:
        """Add the hand position ``x`` (D,) (m) at time ``t`` (s), after the previous sample."""
        xs = x.tolist()
        last, self._last = self._last, (t, xs)
        if last is None:
            zero = np.zeros(self.n_axes)
            return Settled(1.0, np.ones(self.n_axes), zero, zero)
        t0, x0 = last
        step = t - t0
        # The per-axis steps with map (operator's functions) or enumerate: zip's strict keyword
        # would cost more than the arithmetic at D = 3.
        v = [(a - x0[i]) / step for i, a in enumerate(xs)]
        self._steps.append((t, v))
        s1 = list(map(add, self._sum, v))
        s2 = list(map(add, self._sum2, map(mul, v, v)))
        # Same window as window_bounds(..., "causal", min_count=3): within `window_s`, at least 3.
        while len(self._steps) > 3 and self._steps[0][0] <= t - self.window_s + 1e-9:
            _, old = self._steps.popleft()
            s1 = list(map(sub, s1, old))
            s2 = list(map(sub, s2, map(mul, old, old)))
        self._sum, self._sum2 = s1, s2
        n = len(self._steps)
        mean = [a / n for a in s1]
        var = [0.0 if 0.0 > (q := s2[i] / n - m * m) else q for i, m in enumerate(mean)]  # max(q, 0.0)
        r, r_axes = _snr_scalar(mean, var)
        root_n = math.sqrt(n)
        s = self._score(self._calm, r, self._null_d / root_n)
        null1 = _NULL95_1D / root_n
        s_axes = [self._score(store, r_axes[i], null1) for i, store in enumerate(self._calm_axes)]
        mean_arr = np.array(mean)
        speed = math.sqrt(mean_arr.dot(mean_arr))  # ndarray.dot: the BLAS call of @, cheaper
        v_dir = mean_arr / speed if speed > 0 else np.zeros_like(mean_arr)
        return Settled(s, np.array(s_axes), v_dir, mean_arr)


def _snr_scalar(mean: list[float], var: list[float]) -> tuple[float, list[float]]:
    """:func:`_snr` for one window, in Python floats (the same operations in the same order)."""
    speed = math.sqrt(sum_like_numpy(list(map(mul, mean, mean))))
    spread = math.sqrt(sum_like_numpy(var) / len(var))
    tiny = 1e-12 + 1e-9 * (0.0 if 0.0 > spread else spread)  # max(spread, 0.0), as Python's max
    per_axis = [abs(m) / (math.sqrt(var[i]) + tiny) for i, m in enumerate(mean)]
    return speed / (spread + tiny), per_axis


def sum_sequential(values: Sequence[float]) -> float:
    """``values[0] + values[1] + ...`` left to right, as numpy reduces the rows of a small 2-D
    array along axis 0 (Python 3.12's ``sum`` compensates the rounding, so it can differ in the
    last bit); ``reduce`` adds them in that order without a Python loop."""
    return reduce(add, values)


def sum_like_numpy(values: Sequence[float]) -> float:
    """``np.sum`` of the 1-D array of ``values``: left to right below eight values (cheaply in
    Python floats), numpy itself from eight on, where its pairwise summation starts."""
    if len(values) < 8:
        return sum_sequential(values)
    return float(np.sum(np.asarray(values, dtype=float)))
