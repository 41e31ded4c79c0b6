"""One sample of the dynamic goal (paper eq 13): the per-sample core of :class:`psychic.GoalTracker`
and :class:`psychic.OnlineInference` (:mod:`psychic.goals` describes the goal strategies).

The dynamic goal, integrated at the sample rate from ``g_0 = X_0``::

    g' = xi1 S_settled (X - g) + xi2 S_move v_dir + xi3 S_jump sigma_b v_dir δ(t - t_jump)
         + xi4 S_move sum_k w_k (g_k - g),        w = softmax(-|g - g_k| / proximity)

:func:`goal_step` runs in Python floats: with a few axes and goals numpy's per-call overhead is
most of the cost, and each elementwise operation is the same IEEE one, while the matrix products
(``ndarray.dot``: the BLAS calls of ``@`` without the matmul ufunc's overhead) and ``expm1`` stay
numpy calls on the same operands (a square root is correctly rounded in either). So it returns the
same bits as :func:`goal_step_reference`, the same step written with numpy arrays throughout
(tests/test_goals.py compares them).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import math
from functools import reduce
from operator import add, mul, sub
from typing import Any

import numpy as np

from .settle import sum_like_numpy

__all__ = ["PROXIMITY", "goal_features", "goal_step", "goal_step_reference", "goal_weights"]

#: The length scale (m) of eq 13's proximity weights, the default of every goal tracker.
PROXIMITY = 0.1


def goal_weights(g: np.ndarray | list[float], goals: np.ndarray, proximity: float) -> np.ndarray:
    """Eq 13's proximity weights (K,) of the point ``g`` (D,) (an array or a list of floats):
    ``softmax(-|g - g_k| / proximity)``.

    As ``np.linalg.norm(g - goals, axis=1)``, then the softmax, in Python floats (numpy's ``exp``
    once): the same bits."""
    gl = g if type(g) is list else g.tolist()
    if len(gl) < 8:  # numpy sums fewer than eight values left to right
        dist = []
        for row in goals.tolist():
            acc = 0.0
            for i, b in enumerate(row):  # (enumerate: zip's strict keyword costs more here)
                diff = gl[i] - b
                acc += diff * diff
            dist.append(math.sqrt(acc))
    else:
        dist = [
            math.sqrt(sum_like_numpy([(a - b) * (a - b) for a, b in zip(gl, row, strict=True)]))
            for row in goals.tolist()
        ]
    low = min(dist)
    w = np.exp([-(d - low) / proximity for d in dist])  # (the list as np.array would make it)
    return w / sum_like_numpy(w.tolist())


def goal_features(
    g: np.ndarray, x: np.ndarray, v_dir: np.ndarray, s_set: float, leap: float, goals: Any, proximity: float
) -> np.ndarray:
    """The four eq-13 terms (D, 4) at the dynamic goal ``g``: the rate is ``features @ xi``.

    Columns: ``S_settled (X - g)``, ``S_move v_dir``, ``S_jump sigma_b v_dir`` (``leap`` is
    ``S_jump sigma_b``, m) and ``S_move sum_k w_k (g_k - g)``.
    """
    s_move = 1.0 - s_set
    pull = np.zeros_like(g)
    if goals is not None:
        w = goal_weights(g, goals, proximity)
        pull = w @ goals - g
    return np.column_stack([s_set * (x - g), s_move * v_dir, leap * v_dir, s_move * pull])


def goal_step(
    g: np.ndarray | list[float],
    x: np.ndarray,
    v_dir: np.ndarray,
    s_set: float,
    leap: float,
    goals: np.ndarray | None,
    xi: np.ndarray,
    proximity: float,
    dt: float,
    reach: float = np.inf,
    workspace: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """One sample of eq 13: the dynamic goal after ``dt`` seconds.

    ``leap`` is ``S_jump sigma_b`` (m): the estimated jump size on a step with a jump, else 0.
    The linear pulls toward the hand (``a = xi1 S_settled``) and toward the weighted known goals
    (``b = xi4 S_move``) are integrated exactly with the rest held over the step:
    ``g + phi(k dt) (a (X - g) + b (gbar - g) + (xi2 S_move + xi3 S_jump sigma_b) v_dir)`` with
    ``k = a + b`` and ``phi = (1 - exp(-k dt)) / k``. The result is then held within ``reach``
    (m) of the hand ``x`` and inside the ``workspace`` box (2, D) when given. ``weights``, if
    given, are :func:`goal_weights` of ``g`` (a caller that has them saves computing them again).
    ``g`` may be a list of floats (a caller that keeps the dynamic goal as floats).
    """
    gl, xl, vl = g if type(g) is list else g.tolist(), x.tolist(), v_dir.tolist()
    s_move = 1.0 - s_set
    if goals is not None:
        w = goal_weights(g, goals, proximity) if weights is None else weights
        pull = [s_move * (a - gl[i]) for i, a in enumerate(w.dot(goals).tolist())]
    else:
        pull = [s_move * 0.0] * len(gl)
    # goal_features, row by row (enumerate and map: zip's strict keyword costs more than the
    # arithmetic here)
    rows = [[s_set * (a - gl[i]), s_move * vl[i], leap * vl[i], pull[i]] for i, a in enumerate(xl)]
    rate = np.array(rows).dot(xi).tolist()
    xi0, _, _, xi3 = xi.tolist()
    k = xi0 * s_set + (xi3 * (1.0 - s_set) if goals is not None else 0.0)
    # numpy's expm1, as the reference, taken as a Python float: numpy scalars would cost more in
    # the list steps below (the same IEEE operations either way)
    phi = -float(np.expm1(-k * dt)) / k if k * dt > 1e-12 else dt
    out = [a + phi * rate[i] for i, a in enumerate(gl)]
    ahead = list(map(sub, out, xl))
    # numpy's distance (BLAS) decides only near the reach: a sum of squares in floats is within a
    # few ULPs of its square, far inside the 1e-9 margin, so well inside the reach it is not needed
    # (below 1e-100 m, where squares underflow, the exact test always)
    if reduce(add, map(mul, ahead, ahead)) > reach * reach * (1.0 - 1e-9) or reach < 1e-100:
        arr = np.array(ahead)
        dist = math.sqrt(arr.dot(arr))  # a square root is correctly rounded in either library
        if dist > reach:
            scale = reach / dist
            out = [a + ahead[i] * scale for i, a in enumerate(xl)]
    if workspace is not None:
        return np.clip(np.array(out), workspace[0], workspace[1])
    return np.array(out)


def goal_step_reference(
    g: np.ndarray,
    x: np.ndarray,
    v_dir: np.ndarray,
    s_set: float,
    leap: float,
    goals: np.ndarray | None,
    xi: np.ndarray,
    proximity: float,
    dt: float,
    reach: float = np.inf,
    workspace: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`goal_step` written with numpy arrays throughout (the reference it is tested against)."""
    s_move = 1.0 - s_set
    pull = np.zeros_like(g)
    if goals is not None:
        dist = np.linalg.norm(g - goals, axis=1)
        w = np.exp(-(dist - dist.min()) / proximity)
        pull = (w / w.sum()) @ goals - g
    f = np.column_stack([s_set * (x - g), s_move * v_dir, leap * v_dir, s_move * pull])
    k = xi[0] * s_set + (xi[3] * (1.0 - s_set) if goals is not None else 0.0)
    phi = -np.expm1(-k * dt) / k if k * dt > 1e-12 else dt
    out = g + phi * (f @ xi)
    ahead = out - x
    dist = float(np.sqrt(ahead @ ahead))
    if dist > reach:
        out = x + ahead * (reach / dist)
    if workspace is not None:
        out = np.clip(out, workspace[0], workspace[1])
    return out
