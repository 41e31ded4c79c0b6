""":func:`~psychic.control.limits.clip_command` as a compiled CasADi function, for the gate.

The clip runs on every command of every controller. Written in Python floats it is a few dozen
interpreted operations per axis; :class:`CompiledClip` forms the same interval intersections
symbolically once per configuration (``if_else``, ``fmin``, ``fmax`` in place of the branches)
and evaluates them through a CasADi function buffer. ``clip_command`` stays the reference; the
tests compare the two.
"""

from __future__ import annotations

import functools
from typing import Any

import casadi as ca
import numpy as np

from .config import MPCConfig
from .limits import limit_intervals

__all__ = ["CompiledClip"]


def _intersect(lo: Any, hi: Any, lo2: Any, hi2: Any) -> tuple[Any, Any]:
    """[lo, hi] ∩ [lo2, hi2]; an empty intersection collapses to the edge of [lo, hi] nearest it."""
    below, above = hi2 < lo, lo2 > hi
    new_lo = ca.if_else(below, lo, ca.if_else(above, hi, ca.fmax(lo2, lo)))
    new_hi = ca.if_else(below, lo, ca.if_else(above, hi, ca.fmin(hi2, hi)))
    return new_lo, new_hi


def _clip_function(config: MPCConfig) -> Any:
    """The compiled clip for ``config``: built once per configuration (the function is
    immutable; each :class:`CompiledClip` evaluates it in its own buffer)."""
    try:
        return _cached_clip_function(config)
    except TypeError:  # a config that cannot be hashed: built for it alone
        return _build_clip_function(config)


def _build_clip_function(config: MPCConfig) -> Any:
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


_cached_clip_function = functools.lru_cache(maxsize=32)(_build_clip_function)


class CompiledClip:
    """``clip(u, p, v, u_prev) -> u`` (D,) within the limits of ``config``, as ``clip_command``.

    Inputs must be finite (the gate's are).
    """

    def __init__(self, config: MPCConfig) -> None:
        d = config.n_axes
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
