"""Causal windowed Kramers–Moyal moments for :class:`psychic.OnlineInference` (``Belief.km``)."""

from __future__ import annotations

from collections import deque

import numpy as np

from .jump_law import jump_parameters
from .kramers_moyal import KMSummary

__all__ = ["StreamingKM", "km_summary", "noise_terms"]

_EVEN_POWERS = np.array([[4.0], [6.0]])  # numpy's pow, as d**4 and d**6 call it


class StreamingKM:
    """Causal windowed raw moments ``M1, M2, M4, M6`` of the increments over the last ``window_s``
    seconds (at least three steps) and their eq 8–9 parameters, at a constant cost per step:
    the streaming form of :class:`KramersMoyal`'s raw moments (``window_kind="causal"``)."""

    def __init__(self, n_axes: int, window_s: float) -> None:
        self.n_axes, self.window_s = n_axes, window_s
        self._steps: deque[tuple[float, np.ndarray, float]] = deque()
        self._sum = np.zeros((4, n_axes))
        self._time = 0.0

    def update(self, t: float, d: np.ndarray, dt: float) -> None:
        """Add the step ending at ``t`` (s) with increment ``d`` (D,) (m) over ``dt`` seconds."""
        powers = np.empty((4, d.shape[0]))  # d, d * d (numpy's d**2), d**4, d**6
        powers[0] = d
        np.multiply(d, d, out=powers[1])
        np.power(d, _EVEN_POWERS, out=powers[2:])
        self._steps.append((t, powers, dt))
        self._sum += powers
        self._time += dt
        while len(self._steps) > 3 and self._steps[0][0] <= t - self.window_s + 1e-9:
            _, old, old_dt = self._steps.popleft()
            self._sum -= old
            self._time -= old_dt

    def moments(self) -> np.ndarray | None:
        """The window's raw moments ``M1, M2, M4, M6`` (4, D), a new read-only array (a belief's km
        is computed from it when read); None before the first step."""
        if not self._steps:
            return None
        moments = self._sum / (1e-300 if 1e-300 > self._time else self._time)  # max(time, 1e-300)
        moments.setflags(write=False)
        return moments

    def summary(self) -> KMSummary:
        """The window's moments and eq 8–9 parameters (zeros before the first step)."""
        return km_summary(self.moments(), self.n_axes)


def km_summary(moments: np.ndarray | None, n_axes: int) -> KMSummary:
    """``Belief.km`` from the raw moments ``M1, M2, M4, M6`` (..., 4, D), each field (..., D);
    all zeros for None (no step yet). Elementwise, so rows stacked from many beliefs give each
    belief's own values."""
    if moments is None:
        return KMSummary(*(np.zeros(n_axes) for _ in range(7)))
    m1, m2, m4, m6 = (moments[..., i, :].copy() for i in range(4))  # the caller's to keep or change
    jv, lam, s2 = jump_parameters(m2, m4, m6)
    return KMSummary(m1=m1, m2=m2, m4=m4, m6=m6, jump_var=jv, jump_rate=lam, diffusion=s2)


def noise_terms(
    calm: list[float], jumps: list[float], n_jumps: list[float], calm_time: list[float], elapsed: float,
    n_steps: int,
) -> tuple[list[float], list[float], list[float]]:  # fmt: skip
    """sigma² (m²/s), sigma_b² (m²) and lambda (1/s), D floats each, of a stream of ``n_steps`` steps
    over ``elapsed`` seconds: ``calm`` and ``jumps`` (D,) the residual power sum(e²) (m²) of its
    calm and of its jump steps, ``n_jumps`` the jumps and ``calm_time`` the seconds without a jump
    per axis.

    sigma²: the calm residual power per second. sigma_b²: the mean squared residual of the jump
    steps less one step's diffusion. lambda: jumps per second. Per axis in Python floats
    (numpy's operations, a fraction of its overhead).
    """
    # max(a, b) written out (Python's max keeps a unless b > a), and enumerate rather than zip:
    # the calls and zip's strict keyword would cost more than the arithmetic
    mean_dt = elapsed / (1 if 1 > n_steps else n_steps)
    span = 1e-300 if 1e-300 > elapsed else elapsed
    s2, jv, lam = [], [], []
    for i, c in enumerate(calm):
        j, nj, ct = jumps[i], n_jumps[i], calm_time[i]
        v = c / (1e-300 if 1e-300 > ct else ct)
        s2.append(v)
        if nj > 0:
            b = j / (1.0 if 1.0 > nj else nj) - v * mean_dt
            jv.append(0.0 if 0.0 > b else b)
        else:
            jv.append(0.0)
        lam.append(nj / span)
    return s2, jv, lam
