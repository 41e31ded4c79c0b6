"""Jumps that are not drift kinks: the one-sided residual test of :class:`psychic.JumpDetector`.

A jump moves the hand in one step: the drift before it and the drift after it agree, and the step
is an outlier against both. A drift kink (a goal switched on abruptly, a hesitation that starts
or ends) changes the drift from one step on: the step agrees with one side and is an outlier only
against the other; a centred detrend that mixes both sides makes several steps around the kink
look like jumps. So each step's increment is also compared with the mean velocity of the
``side_steps`` steps before it and, separately, of the ``side_steps`` steps after it
(neighbours weighted by their probability of holding no jump); a step stays a jump candidate only
when both one-sided residuals are at least ``side_z`` robust standard deviations out, with the
sign of the centred residual. At a record's edge, where one side is missing, the other decides.
Only the first steps of an abrupt drift change, which agree with neither side, can still be
flagged.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SideResiduals", "robust_z", "side_residuals", "side_support"]

_MAD = 1.482602218505602


class SideResiduals(NamedTuple):
    """One-sided residuals (n, D): the increment less the mean velocity of the steps before it
    (``left``) or after it (``right``) times its own dt (m), each with its variance per unit
    diffusion (s) and whether that side exists (bool)."""

    left: np.ndarray
    left_weight: np.ndarray
    has_left: np.ndarray
    right: np.ndarray
    right_weight: np.ndarray
    has_right: np.ndarray


def _past(d: np.ndarray, dt: np.ndarray, w: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual against the weighted mean velocity of the ``k`` previous steps, its variance
    weight ``dt (1 + dt sum(w^2 dt) / sum(w dt)^2)`` and whether any previous step exists."""
    n = d.shape[0]
    zero = np.zeros((1, d.shape[1]))
    cum = [np.concatenate([zero, np.cumsum(v, axis=0)]) for v in (w * d, w * dt[:, None], w**2 * dt[:, None])]
    hi = np.arange(n)
    lo = np.maximum(hi - k, 0)
    s_d, s_t, s_tt = (c[hi] - c[lo] for c in cum)
    has = (hi > 0)[:, None] & (s_t > 0)
    safe = np.where(has, s_t, 1.0)
    dtc = dt[:, None]
    resid = np.where(has, d - dtc * s_d / safe, 0.0)
    weight = dtc * (1.0 + np.where(has, dtc * s_tt / safe**2, 0.0))
    return resid, weight, has


def side_residuals(d: np.ndarray, dt: np.ndarray, no_jump: np.ndarray, side_steps: int) -> SideResiduals:
    """Residuals of each step (increments ``d`` (n, D) over ``dt`` (n,) s) against each side's
    drift, neighbours weighted by ``no_jump`` (n, D), their probability of holding no jump."""
    w = np.maximum(no_jump, 1e-3)  # a floor keeps a side estimable when it all looks like jumps
    left = _past(d, dt, w, side_steps)
    right = _past(d[::-1], dt[::-1], w[::-1], side_steps)
    return SideResiduals(*left, *(a[::-1] for a in right))


def robust_z(u: np.ndarray, blocks: list[tuple[int, int]], floor: np.ndarray) -> np.ndarray:
    """``(u - median) / (1.4826 MAD)`` per block of rows and column; the MAD floored at ``floor`` (D,)."""
    z = np.zeros_like(u)
    for lo, hi in blocks:
        med = np.median(u[lo:hi], axis=0)
        mad = np.maximum(_MAD * np.median(np.abs(u[lo:hi] - med), axis=0), floor)
        z[lo:hi] = (u[lo:hi] - med) / mad
    return z


def side_support(
    z: np.ndarray, sides: SideResiduals, blocks: list[tuple[int, int]], floor: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """How far out each step is against the side that explains it best, per axis and jointly.

    ``per_axis`` (n, D): the smaller of the two one-sided robust z magnitudes when both share the
    sign of the centred ``z``, 0 when they disagree, the one side's magnitude at an edge.
    ``joint`` (n,): the smaller of the two sides' sums of squared z over the axes (the one side's
    at an edge), for synchronous jumps. ``blocks`` and ``floor`` as :func:`robust_z`.
    """
    zl = robust_z(sides.left / np.sqrt(sides.left_weight), blocks, floor)
    zr = robust_z(sides.right / np.sqrt(sides.right_weight), blocks, floor)
    hl, hr = sides.has_left, sides.has_right
    sign = np.sign(z)
    agree = np.where(hl, np.sign(zl) == sign, True) & np.where(hr, np.sign(zr) == sign, True)
    mag = np.minimum(np.where(hl, np.abs(zl), np.inf), np.where(hr, np.abs(zr), np.inf))
    per_axis = np.where(agree & (hl | hr), mag, 0.0)
    jl = np.where(hl.all(axis=1), np.sum(zl**2, axis=1), np.inf)
    jr = np.where(hr.all(axis=1), np.sum(zr**2, axis=1), np.inf)
    joint = np.minimum(jl, jr)
    return per_axis, np.where(np.isfinite(joint), joint, 0.0)
