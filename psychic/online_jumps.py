"""The streaming jump test of :class:`psychic.OnlineInference`: constant cost per sample.

The residual of each step is its increment less the local drift (the mean velocity of the last
``detrend_steps`` non-jump steps; a jump step enters that mean as the mean itself, so a jump does not
leak into the next steps' drift), as the offline :class:`psychic.JumpDetector` detrends by
windowed means. Per axis it is standardised by the median and MAD of a sorted window of the last
``window_steps`` residuals. In place of refitting ECOD on the window, the window's empirical CDF
(a bisection in the sorted window) gives the residual's tail rank; a jump is a residual beyond
``threshold`` robust standard deviations whose rank is within the expected-jump budget of the
window (the offline detector's rule, :func:`psychic.jumps.jump_budget`). Synchronous jumps: the
joint chi-square test with every axis beyond ``sync_z``. The budget's jump rate (1/s) is
``(jumps seen + prior_jump_rate prior_time) / (elapsed + prior_time)``.

A jump changes one step; a drift change (the start of a reach, a goal switch) changes every step
from it on. A causal test sees the second side one step late: when a flagged step is followed
by another outlier of the same sign on the same axis, the drift has changed. That step is not
flagged, and the local drift restarts from the mean velocity of the two steps, so the detrend
catches up at once instead of holding the old drift (and flagging the whole reach).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np
from scipy.special import chdtri

from .jumps import jump_budget
from .settle import SortedWindow, sum_like_numpy, sum_sequential

__all__ = ["JumpStep", "StreamingJumpTest"]


class JumpStep(NamedTuple):
    """One step's verdict: ``residual`` (D,) the increment less the local drift (m), ``jump``
    (D,) bool per axis, ``synchronous`` on all axes at once."""

    residual: np.ndarray
    jump: np.ndarray
    synchronous: bool


class StreamingJumpTest:
    """Per-step jump flags from bounded windows (module docstring); parameters as
    :class:`psychic.OnlineInference`'s. ``n_jumps`` (D,), ``calm_time`` (D,) seconds without a
    jump, and ``elapsed`` (s) count the stream so far."""

    def __init__(
        self,
        n_axes: int,
        *,
        window_steps: int,
        threshold: float,
        budget_z: float,
        sync_alpha: float,
        sync_z: float,
        prior_jump_rate: float,
        prior_time: float,
        min_window_steps: int,
        detrend_steps: int,
    ) -> None:
        self.n_axes = n_axes
        self.window_steps, self.threshold, self.budget_z = window_steps, threshold, budget_z
        self.sync_z, self.prior_jump_rate, self.prior_time = sync_z, prior_jump_rate, prior_time
        self.min_window_steps, self.detrend_steps = min_window_steps, detrend_steps
        self._chi = float(chdtri(n_axes, sync_alpha)) if n_axes >= 2 else np.inf
        self.reset()

    def reset(self) -> None:
        d = self.n_axes
        self._windows = [SortedWindow(self.window_steps) for _ in range(d)]
        # Per-axis state in Python floats (each operation the IEEE one numpy would do; at D = 3
        # numpy's per-call overhead is most of the cost). Velocities (m/s) of recent steps, a
        # column per axis:
        self._recent = [deque(maxlen=self.detrend_steps) for _ in range(d)]
        # the last step's flags, residual signs and velocity, when it flagged any axis
        self._flagged: tuple[list[bool], list[float], list[float]] | None = None
        self._n_jumps = [0.0] * d
        self._calm_time = [0.0] * d
        self.elapsed = 0.0

    @property
    def n_jumps(self) -> np.ndarray:
        """Jumps flagged so far per axis (D,)."""
        return np.array(self._n_jumps)

    @property
    def calm_time(self) -> np.ndarray:
        """Seconds without a jump so far per axis (D,)."""
        return np.array(self._calm_time)

    def counts(self) -> tuple[list[float], list[float], float]:
        """``(n_jumps, calm_time, elapsed)`` as Python floats (per-axis lists, seconds)."""
        return list(self._n_jumps), list(self._calm_time), self.elapsed

    def update(self, d: np.ndarray, dt: float) -> JumpStep:
        """Test the step with increment ``d`` (D,) (m) over ``dt`` seconds."""
        e, jump, sync = self.update_floats(d.tolist(), dt)
        return JumpStep(np.array(e), np.array(jump), sync)

    def update_floats(self, ds: list[float], dt: float) -> tuple[list[float], list[bool], bool]:
        """:meth:`update` with the increment and the verdict as Python lists (residual, jump
        flags, synchronous), for a caller that works in floats."""
        vel = [a / dt for a in ds]
        recent = self._recent
        n = len(recent[0])
        if n >= 3 and self.n_axes == 1:  # numpy sums one column pairwise from 8 rows
            local = np.mean([[v] for v in recent[0]], axis=0).tolist()
        elif n >= 3:  # the mean of the rows, summed in order as numpy's mean over axis 0
            local = [sum_sequential(column) / n for column in recent]
        else:
            local = [0.0] * self.n_axes
        # enumerate rather than zip: zip's strict keyword costs more than the arithmetic at D = 3
        e = [a - local[i] * dt for i, a in enumerate(ds)]
        jump, sync, z = self._flags(e, dt)
        sign = None  # the residuals' signs matter only on and after a flagged step
        if self._flagged is not None or True in jump:
            sign = [_sign(v) for v in z]
        if self._flagged is not None:
            flagged, old_sign, velocity = self._flagged
            kink = [
                f and (j or abs(v) > self.threshold) and s == o
                for f, j, v, s, o in zip(flagged, jump, z, sign, old_sign, strict=True)
            ]
            if any(kink):  # a drift change, not two jumps: the local drift restarts from both steps
                for column, c, a, b in zip(recent, kink, velocity, vel, strict=True):
                    if c:  # every kept step of the axis replaced
                        kept = len(column)
                        column.clear()
                        column.extend([0.5 * (a + b)] * kept)
                jump = [j and not c for j, c in zip(jump, kink, strict=True)]
                sync = sync and all(jump)
        jumped = True in jump
        self._flagged = (jump, sign, vel) if jumped else None
        for i, column in enumerate(recent):
            column.append(local[i] if jump[i] else vel[i])
        self.elapsed += dt
        self._calm_time = [c if jump[i] else c + dt for i, c in enumerate(self._calm_time)]
        if jumped:
            self._n_jumps = [n + 1.0 if jump[i] else n for i, n in enumerate(self._n_jumps)]
        return e, jump, sync

    def _flags(self, e: list[float], dt: float) -> tuple[list[bool], bool, list[float]]:
        root_dt = math.sqrt(dt)
        dim = len(e)
        z = [0.0] * dim
        jump = [False] * dim
        prior = self.prior_jump_rate * self.prior_time
        span = self.elapsed + self.prior_time
        for a, w in enumerate(self._windows):
            u = e[a] / root_dt
            w.push(u)
            n = len(w.srt)
            if n < self.min_window_steps:
                continue
            med, mad = w.median_mad()
            low = 1e-12 * (abs(med) + 1.0)  # max(mad, low, 1e-300) written out, as Python's max
            mad = low if low > mad else mad
            z[a] = za = (u - med) / (1e-300 if 1e-300 > mad else mad)
            if abs(za) > self.threshold:  # an outlier: is its rank within the window's jump budget?
                expected = (self._n_jumps[a] + prior) / span * dt * n
                jump[a] = 2 * w.tail_count(u) - 1 <= jump_budget(expected, self.budget_z)
        sync = False
        if dim >= 2:
            # (the cheaper test of the two first, the same verdict; z has no NaN, so its smallest
            # |z| decides as all(|z| >= sync_z) would)
            sync = all(jump) or (
                min(map(abs, z)) >= self.sync_z and sum_like_numpy([v * v for v in z]) > self._chi
            )
            if sync:
                jump = [True] * dim
        return jump, sync, z


def _sign(v: float) -> float:
    """``np.sign`` of a float."""
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
