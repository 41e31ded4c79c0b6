""":func:`~psychic.control.limits.clip_command` as a compiled CasADi function, for the gate.

The clip runs on every command of every controller. Written in Python floats it is a few dozen
interpreted operations per axis; :class:`CompiledClip` forms the same interval intersections
symbolically once per configuration (``if_else``, ``fmin``, ``fmax`` in place of the branches)
and evaluates them through a CasADi function buffer. ``clip_command`` stays the reference; the
tests compare the two.

:meth:`CompiledClip.hold` also gives the plan of the clipped command held over the horizon,
``p + t v + (t²/2) u`` (what :func:`~psychic.control.limits.constant_accel` computes with
numpy's broadcasting, the same operations in the same order), in the same evaluation: the plan
of every policy's command, which otherwise costs several numpy calls per step.
"""

from __future__ import annotations

import functools
from typing import Any

import casadi as ca
import numpy as np

from .config import MPCConfig
from .limits import constant_accel_columns, limit_intervals

__all__ = ["CompiledClip"]


def _intersect(lo: Any, hi: Any, lo2: Any, hi2: Any) -> tuple[Any, Any]:
    """[lo, hi] ∩ [lo2, hi2]; an empty intersection collapses to the edge of [lo, hi] nearest it."""
    below, above = hi2 < lo, lo2 > hi
    new_lo = ca.if_else(below, lo, ca.if_else(above, hi, ca.fmax(lo2, lo)))
    new_hi = ca.if_else(below, lo, ca.if_else(above, hi, ca.fmin(hi2, hi)))
    return new_lo, new_hi


def _per_config(build: Any) -> Any:
    """``build(config)`` kept per configuration (the functions are immutable; each
    :class:`CompiledClip` evaluates them in its own buffers); a config that cannot be hashed
    gets a function built for it alone."""
    cached = functools.lru_cache(maxsize=32)(build)

    @functools.wraps(build)
    def get(config: MPCConfig) -> Any:
        try:
            return cached(config)
        except TypeError:
            return build(config)

    return get


@_per_config
def _clip_function(config: MPCConfig) -> Any:
    """The compiled clip for ``config``."""
    d, a = config.n_axes, config.max_accel
    lo_box, hi_box = config.workspace
    u, p, v, w = (ca.SX.sym(n, d) for n in ("u", "p", "v", "u_prev"))
    out = []
    for i in range(d):
        lo, hi = ca.SX(-a), ca.SX(a)
        for lo2, hi2 in limit_intervals(p[i], v[i], w[i], lo_box[i], hi_box[i], config):
            lo, hi = _intersect(lo, hi, lo2, hi2)
        out.append(ca.fmin(ca.fmax(u[i], lo), hi))
    return ca.Function("clip_command", [u, p, v, w], [ca.vertcat(*out)])


@_per_config
def _hold_function(config: MPCConfig) -> Any:
    """``clip_and_hold(u, p, v, u_prev, t, half_t2) -> (u_clipped, plan)``: the clip, then the
    positions (N+1, D) under the clipped command held, row k ``(p + t_k v) + half_t2_k u``. The
    time columns are inputs, not constants, so that no term is simplified away (at t = 0 numpy
    still adds ``0 * v``)."""
    d, n = config.n_axes, config.horizon
    u, p, v, w = (ca.SX.sym(name, d) for name in ("u", "p", "v", "u_prev"))
    t, half_t2 = ca.SX.sym("t", n + 1), ca.SX.sym("half_t2", n + 1)
    held = _clip_function(config)(u, p, v, w)
    # column-major (D, N+1): the C-ordered (N+1, D) plan
    plan = ca.horzcat(*[(p + t[k] * v) + half_t2[k] * held for k in range(n + 1)])
    return ca.Function("clip_and_hold", [u, p, v, w, t, half_t2], [held, plan])


class CompiledClip:
    """``clip(u, p, v, u_prev) -> u`` (D,) within the limits of ``config``, as ``clip_command``.

    Inputs must be finite (the gate's are).
    """

    def __init__(self, config: MPCConfig) -> None:
        d = config.n_axes
        self._config = config
        self._hold = None  # the clip-and-hold buffer, bound on first use
        self._in = [np.zeros(d) for _ in range(4)]
        self._out = np.zeros(d)
        self._buffer, self._eval = _clip_function(config).buffer()
        for i, arr in enumerate(self._in):
            self._buffer.set_arg(i, memoryview(arr))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, u: np.ndarray, p: np.ndarray, v: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        x = self._in
        x[0][:], x[1][:], x[2][:], x[3][:] = u, p, v, u_prev
        self._eval()
        return self._out.copy()

    def hold(
        self, u: np.ndarray, p: np.ndarray, v: np.ndarray, u_prev: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(clip(u, p, v, u_prev), constant_accel(p, v, clipped, N, dt))``: the clipped command
        and the positions (N+1, D) it leads to when held, in one evaluation (fresh arrays)."""
        if self._hold is None:
            self._bind_hold()
        x = self._hold_in
        x[0][:], x[1][:], x[2][:], x[3][:] = u, p, v, u_prev
        self._hold_eval()
        return self._hold_u.copy(), self._hold_plan.copy()

    def _bind_hold(self) -> None:
        cfg = self._config
        d, n = cfg.n_axes, cfg.horizon
        t, half_t2 = constant_accel_columns(n, cfg.dt)
        self._hold_in = [np.zeros(d) for _ in range(4)] + [t.ravel().copy(), half_t2.ravel().copy()]
        self._hold_u, self._hold_plan = np.zeros(d), np.zeros((n + 1, d))
        self._hold, self._hold_eval = _hold_function(cfg).buffer()
        for i, arr in enumerate(self._hold_in):
            self._hold.set_arg(i, memoryview(arr))
        self._hold.set_res(0, memoryview(self._hold_u))
        self._hold.set_res(1, memoryview(self._hold_plan))
