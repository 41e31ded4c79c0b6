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

from collections import deque
from typing import NamedTuple

import numpy as np
from scipy.special import chdtri

from .jumps import jump_budget
from .settle import SortedWindow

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
        self._recent: deque[np.ndarray] = deque(maxlen=self.detrend_steps)
        # the last step's flags, residual signs and velocity, when it flagged any axis
        self._flagged: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.n_jumps = np.zeros(d)
        self.calm_time = np.zeros(d)
        self.elapsed = 0.0

    def update(self, d: np.ndarray, dt: float) -> JumpStep:
        """Test the step with increment ``d`` (D,) (m) over ``dt`` seconds."""
        local = np.mean(self._recent, axis=0) if len(self._recent) >= 3 else np.zeros_like(d)
        e = d - local * dt
        jump, sync, z = self._flags(e, dt)
        if self._flagged is not None:
            flagged, sign, velocity = self._flagged
            kink = flagged & (jump | (np.abs(z) > self.threshold)) & (np.sign(z) == sign)
            if kink.any():  # a drift change, not two jumps: the local drift restarts from both steps
                restart = 0.5 * (velocity + d / dt)
                for k, v in enumerate(self._recent):
                    self._recent[k] = np.where(kink, restart, v)
                jump = jump & ~kink
                sync = sync and bool(jump.all())
        self._flagged = (jump, np.sign(z), d / dt) if jump.any() else None
        self._recent.append(np.where(jump, local, d / dt))
        self.elapsed += dt
        self.calm_time += np.where(jump, 0.0, dt)
        self.n_jumps += jump
        return JumpStep(e, jump, sync)

    def _flags(self, e: np.ndarray, dt: float) -> tuple[np.ndarray, bool, np.ndarray]:
        u = e / np.sqrt(dt)
        dim = u.shape[0]
        z = np.zeros(dim)
        in_budget = np.zeros(dim, dtype=bool)
        rate = (self.n_jumps + self.prior_jump_rate * self.prior_time) / (self.elapsed + self.prior_time)
        for a, w in enumerate(self._windows):
            w.push(float(u[a]))
            n = len(w)
            if n < self.min_window_steps:
                continue
            med, mad = w.median_mad()
            z[a] = (u[a] - med) / max(mad, 1e-12 * (abs(med) + 1.0), 1e-300)
            expected = rate[a] * dt * n
            in_budget[a] = 2 * w.tail_count(float(u[a])) - 1 <= jump_budget(expected, self.budget_z)
        jump = in_budget & (np.abs(z) > self.threshold)
        sync = False
        if dim >= 2:
            sync = bool(jump.all() or (np.sum(z**2) > self._chi and np.all(np.abs(z) >= self.sync_z)))
            if sync:
                jump = np.ones(dim, dtype=bool)
        return jump, sync, z
