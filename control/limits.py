"""The robot's limits applied to one command, and the commands every controller can fall back on.

:func:`clip_command` is the last thing a command passes before it leaves a controller. Per
axis it intersects the intervals of acceleration the limits allow, in order of priority:

1. the actuator, ``|u| <= max_accel``;
2. the speed after the step, ``|v + u dt| <= max_speed``;
3. the workspace after the step, ``lo <= p + v dt + u dt²/2 <= hi``;
4. the jerk, ``|u - u_prev| <= max_jerk dt``.

A limit that cannot be met together with the ones above it (a robot already too fast, or
outside the box) is met as nearly as they allow: the interval collapses to its end nearest
the unreachable one. So ``|u| <= max_accel`` always holds, and the speed bound holds whenever
it can be reached within one step.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from .config import MPCConfig

__all__ = [
    "SANE_MAGNITUDE", "brake_command", "clip_command", "constant_accel", "constant_accel_columns",
    "integrate", "limit_intervals", "operator_command", "sane",
]  # fmt: skip

#: Largest magnitude accepted from a sensor or a solver (metres, m/s, m/s²): of an array's
#: Euclidean norm over all its entries. OSQP's infeasibility certificates come back as ~2.1e9;
#: nothing near that is a real state.
SANE_MAGNITUDE = 1e6
_SANE_SQUARED = SANE_MAGNITUDE**2


def sane(x: np.ndarray | None) -> bool:
    """Finite, with the Euclidean norm of all entries within :data:`SANE_MAGNITUDE` (so is every
    entry); empty arrays are sane.

    One reduction: the sum of squares is NaN when an entry is NaN and inf when one is infinite
    or the sum overflows (its terms are never negative), and NaN fails the comparison.
    """
    if x is None:
        return False
    if type(x) is not np.ndarray or x.dtype != np.float64:
        x = np.asarray(x)
        if x.dtype.kind not in "biuf":  # complex, object, strings: not a real quantity
            return False
        x = x.astype(float)
    return bool(np.vdot(x, x) <= _SANE_SQUARED)


def limit_intervals(p: Any, v: Any, u_prev: Any, lo_box: float, hi_box: float, config: MPCConfig) -> tuple:
    """The intervals of acceleration one axis may take after the actuator bound, in order of
    priority: the speed, the workspace and the jerk after the step, as ``((lo, hi), ...)``.

    Plain arithmetic on the axis's position ``p``, velocity ``v`` and previous command
    ``u_prev``: Python floats for :func:`clip_command`, CasADi symbols for its compiled twin.
    """
    dt, vmax, j = config.dt, config.max_speed, config.max_jerk * config.dt
    k = 2.0 / dt**2
    reach = p + v * dt  # where the step starts to carry the robot
    return (
        ((-vmax - v) / dt, (vmax - v) / dt),  # the speed after the step
        ((lo_box - reach) * k, (hi_box - reach) * k),  # the workspace after the step
        (u_prev - j, u_prev + j),  # the jerk
    )


def clip_command(
    u: np.ndarray, p: np.ndarray, v: np.ndarray, u_prev: np.ndarray, config: MPCConfig
) -> np.ndarray:
    """``u`` (D,) clipped to the limits from state ``p``, ``v`` and the previous command ``u_prev``.

    ``u`` must be finite; ``p``, ``v`` and ``u_prev`` finite and sane.
    """
    a = config.max_accel
    lo_box, hi_box = config.workspace
    out = []
    # per axis in Python floats: D is 3, and a dozen float operations beat as many ufunc calls
    for ui, pi, vi, wi, b_lo, b_hi in zip(
        u.tolist(), p.tolist(), v.tolist(), u_prev.tolist(), lo_box, hi_box, strict=True
    ):
        lo, hi = -a, a
        # intersect, in order of priority; an empty intersection collapses to an edge
        for lo2, hi2 in limit_intervals(pi, vi, wi, b_lo, b_hi, config):
            if hi2 < lo:
                hi = lo
            elif lo2 > hi:
                lo = hi
            else:
                lo, hi = (lo2 if lo2 > lo else lo), (hi2 if hi2 < hi else hi)
        out.append(min(max(ui, lo), hi))
    return np.array(out)


def operator_command(p: np.ndarray, v: np.ndarray, hand: np.ndarray, config: MPCConfig) -> np.ndarray:
    """The operator's command: a PD acceleration toward the hand, ``kp (h - p) - kd v`` (m/s²)."""
    return config.track_kp * (hand - p) - config.track_kd * v


def brake_command(v: np.ndarray, config: MPCConfig) -> np.ndarray:
    """Stop as fast as the limits allow: ``-v / dt``, which :func:`clip_command` then bounds."""
    return -v / config.dt


def integrate(p0: np.ndarray, v0: np.ndarray, accels: np.ndarray, dt: float) -> np.ndarray:
    """Positions (K+1, D) of the double integrator from ``p0``, ``v0`` under ``accels`` (K, D).

    ``p_{k+1} = p_k + v_k dt + a_k dt²/2`` and ``v_{k+1} = v_k + a_k dt``, summed in closed form
    (cumulative sums instead of a Python loop over the steps).
    """
    k = accels.shape[0]
    out = np.empty((k + 1, p0.shape[0]))
    out[0] = p0
    if k:
        dv = np.cumsum(accels * dt, axis=0)  # v_{k+1} - v_0
        v_before = np.empty_like(dv)  # v_k at the start of each step
        v_before[0] = v0
        v_before[1:] = v0 + dv[:-1]
        np.cumsum(v_before * dt + (0.5 * dt * dt) * accels, axis=0, out=out[1:])
        out[1:] += p0
    return out


def constant_accel(p0: np.ndarray, v0: np.ndarray, u: np.ndarray, n_steps: int, dt: float) -> np.ndarray:
    """Positions (K+1, D) under the acceleration ``u`` held for ``n_steps`` steps of ``dt``:
    ``p0 + t v0 + t² u / 2`` at ``t = k dt`` (what :func:`integrate` gives for constant input)."""
    t, half_t2 = constant_accel_columns(int(n_steps), float(dt))
    return p0 + t * v0 + half_t2 * u


@functools.lru_cache(maxsize=16)
def constant_accel_columns(n_steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``t = k dt`` and ``t²/2`` as read-only (K+1, 1) columns (formed once per horizon and dt)."""
    t = np.arange(n_steps + 1)[:, None] * dt
    half_t2 = 0.5 * t * t
    t.flags.writeable = half_t2.flags.writeable = False
    return t, half_t2
