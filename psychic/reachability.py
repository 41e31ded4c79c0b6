"""Probabilistic reachability sets (paper eq 14), credible regions, slices and calibration.

Eq 14 scores a position ``X`` (D,) by

    P(X | X_s) = max_t log prod_n sum_k P_n(X_t^n | X_s^n, g_k),

the per-axis transition mixtures ``P_n`` of an :class:`~psychic.operator.OperatorModel` (eq 3 for
``form="paper"``, the drift-propagated mixture for ``form="propagated"``) summed over the goals
``g_k`` *inside* the product over axes, then maximised over the horizons ``t``. Because the sum
over goals is per axis, the log density at every horizon is an outer sum of D one-dimensional
tables ``log sum_k P_n`` (one per axis, N_n values each): the fast path builds those tables
(H × N_n per axis) and broadcast-adds them, which costs O(H · prod_n N_n) additions instead of
O(H · K · D · prod_n N_n) mixture evaluations. :func:`reachability_naive` is the per-voxel
reference the tests hold it to (1e-10).

Note that eq 14's separable form is not the joint mixture ``sum_k prod_n P_n(. | g_k)``: it mixes
the goals axis by axis. It is what the paper uses and what makes the fast path exact.

Calibration is the share of true future positions that fall inside the q-credible
region at their horizon; :func:`coverage` measures it for any model.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from scipy.special import logsumexp

from ._validation import as_array, as_choice, as_int, as_positive, check_memory, check_positions
from .density import log_mixture
from .exceptions import ValidationError
from .operator import FORMS, OperatorModel, Transition
from .reach_set import ReachSet, check_level, frozen

__all__ = ["Coverage", "coverage", "reachability", "reachability_batch", "reachability_naive"]


class Coverage(NamedTuple):
    """Calibration of credible regions: ``rate = hits / n`` true futures inside the region."""

    rate: float
    hits: int
    n: int
    level: float
    horizon: float
    form: str
    inside: np.ndarray


def _check_model(model: Any, d: int, name: str) -> None:
    if not callable(getattr(model, "transition", None)):
        raise ValidationError(
            "model: expected an OperatorModel (with transition(x_s, g, tau, form)), "
            f"got {type(model).__name__}"
        )
    d_model = getattr(model, "n_features_in_", None)
    if d_model is not None and d_model != d:
        raise ValidationError(f"{name}: the model has {d_model} axes, got {d} coordinates")


def _check_inputs(
    model: Any, x_s: Any, goals: Any, horizons: Any, grid: Any, form: str, goal_weights: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...], str, np.ndarray]:
    form = as_choice("form", form, FORMS)
    x_s = check_positions("x_s", as_array("x_s", x_s, ndim=1))
    d = x_s.shape[0]
    _check_model(model, d, "x_s")
    goals = check_positions("goals", as_array("goals", goals, ndim=(1, 2)))
    goals = goals.reshape(1, -1) if goals.ndim == 1 else goals
    if goals.shape[1] != d or goals.shape[0] == 0:
        raise ValidationError(
            f"goals: expected shape (K, {d}) with K >= 1 (D = {d} from x_s), got {goals.shape}"
        )
    h = as_array("horizons", horizons, ndim=(0, 1)).reshape(-1)
    if h.size == 0 or np.any(h <= 0):
        raise ValidationError(
            f"horizons: expected one or more positive horizons in seconds, got {h.tolist()}"
        )
    ragged_ok = isinstance(grid, Sequence) and not isinstance(grid, (str, bytes))
    if not (ragged_ok or (isinstance(grid, np.ndarray) and grid.ndim == 2)):
        raise ValidationError(
            f"grid: expected a sequence of {d} 1-D arrays (one per axis), got {type(grid).__name__}"
        )
    if len(grid) != d:
        raise ValidationError(f"grid: expected {d} 1-D arrays (one per axis, D from x_s), got {len(grid)}")
    axes = []
    for n, a in enumerate(grid):
        a = check_positions(f"grid[{n}]", as_array(f"grid[{n}]", a, ndim=1))
        if a.size == 0 or np.any(np.diff(a) <= 0):
            raise ValidationError(
                f"grid[{n}]: expected a non-empty, strictly increasing array of coordinates (m)"
            )
        axes.append(frozen(a.copy()))
    if goal_weights is None:
        log_w = np.zeros(goals.shape[0])  # eq 14's plain sum over goals
    else:
        w = as_array("goal_weights", goal_weights, shape=(goals.shape[0],))
        if np.any(w < 0) or not w.sum() > 0:
            raise ValidationError(
                f"goal_weights: expected non-negative weights with a positive sum, got {w.tolist()}"
            )
        with np.errstate(divide="ignore"):
            log_w = np.log(w / w.sum())
    return x_s, goals, h, tuple(axes), form, log_w


def _grid_label(axes: tuple[np.ndarray, ...], h: np.ndarray) -> str:
    return f"grid: {' x '.join(str(a.size) for a in axes)} points at {h.size} horizon(s)"


def _finish(
    logp: np.ndarray, per: np.ndarray | None, axes: tuple[np.ndarray, ...], h: np.ndarray, form: str
) -> ReachSet:
    return ReachSet(frozen(logp), None if per is None else frozen(per), axes, frozen(h.copy()), form)


def _reach_fast(
    cases: list[tuple[list[Any], tuple[np.ndarray, ...]]],
    h: np.ndarray,
    form: str,
    log_w: np.ndarray,
    keep_per_horizon: bool,
) -> list[ReachSet]:
    """The separable fast path on validated cases (one transition, K rows, per horizon; the axes).

    All per-axis mixtures go through one log_mixture call, each (case, horizon) with its own series
    window (over all its axes, as the naive reference has it), and one log-sum-exp over the goals.
    """
    xs, params, labels, sizes = [], [], [], []
    for c, (transitions, axes) in enumerate(cases):
        xcat, which = np.concatenate(axes), np.repeat(np.arange(len(axes)), [a.size for a in axes])
        for i, tr in enumerate(transitions):
            xs.append(xcat)
            params.append([p[:, which] for p in tr])  # each (K, sum N_n)
            labels.append(np.full(xcat.size, c * h.size + i))
            sizes.append(xcat.size)
    lm = log_mixture(
        np.concatenate(xs)[None, :],
        *(np.concatenate(ps, axis=1) for ps in zip(*params, strict=True)),
        groups=np.concatenate(labels),
    )  # (K, sum of the blocks' sizes)
    lm += log_w[:, None]
    ends = np.cumsum(sizes)[:-1]
    if min(sizes) > 1:  # one reduction for all (over one column numpy would sum pairwise, not in order)
        tables = np.split(logsumexp(lm, axis=0), ends)
    else:
        tables = [logsumexp(b, axis=0) for b in np.split(lm, ends, axis=1)]
    out = []
    for c, (_, axes) in enumerate(cases):
        d = len(axes)
        shape = tuple(a.size for a in axes)
        splits = np.cumsum([a.size for a in axes])[:-1]
        per = np.empty((h.size, *shape)) if keep_per_horizon else None
        logp = np.full(shape, -np.inf)
        buf = np.empty(shape) if per is None else None
        for i in range(h.size):
            axis_tables = np.split(tables[c * h.size + i], splits)
            dest = per[i] if per is not None else buf
            partial = axis_tables[0]
            for t in axis_tables[1:-1]:
                partial = partial[..., None] + t
            if d == 1:
                dest[...] = partial
            else:
                np.add(partial[..., None], axis_tables[-1], out=dest)
            np.maximum(logp, dest, out=logp)
        out.append(_finish(logp, per, axes, h, form))
    return out


def reachability(
    model: Any,
    x_s: Any,
    goals: Any,
    horizons: Any,
    grid: Sequence[Any],
    form: str = "paper",
    *,
    goal_weights: Any = None,
    keep_per_horizon: bool = True,
    max_memory_bytes: int | None = None,
) -> ReachSet:
    """Probabilistic reachability set on a grid (eq 14), by the separable fast path.

    For each horizon one ``model.transition`` call (K rows) gives the per-axis mixtures; the
    per-axis tables ``log sum_k w_k P_n(x^n | x_s^n, g_k)`` (H × N_n) are broadcast-added into the
    D-dim log density (log m^-D), and ``logp`` is its maximum over horizons.

    Parameters
    ----------
    model : OperatorModel
        Any fitted model with ``transition(x_s, g, tau, form)`` (e.g. ``LinearOperator``).
    x_s : (D,)
        Current hand position (m).
    goals : (K, D)
        Goals g_k (m) summed over in eq 14.
    horizons : sequence of H floats
        Positive horizons t (s).
    grid : sequence of D 1-D arrays
        Strictly increasing coordinates (m) of each axis; the voxels are their Cartesian product.
    form : {"paper", "propagated"}
        ``"paper"``: eq 3, drift held at x_s. ``"propagated"``: mean and variance integrated
        along the drift, jumps attenuated (see :meth:`OperatorModel.transition`).
    goal_weights : (K,), optional
        None (default) is eq 14's plain sum over goals, which integrates to K per axis (K^D in
        total). Given weights (e.g. a goal posterior) are normalised to sum to 1, so each axis
        factor is a proper mixture density; equal weights give the default minus D log K.
    keep_per_horizon : bool
        Store ``logp_per_horizon`` (H × prod N_n floats); False keeps only the running maximum.
    max_memory_bytes : int, optional
        The grid's arrays (about ``(H + 3) prod N_n`` floats with ``keep_per_horizon``, 3 without)
        are estimated first and refused above this limit: by default 2 GiB, or the
        ``PSYCHIC_MAX_MEMORY_BYTES`` environment variable.

    Returns
    -------
    ReachSet
    """
    return reachability_batch(
        [model], [x_s], goals, horizons, [grid], form, goal_weights=goal_weights,
        keep_per_horizon=keep_per_horizon, max_memory_bytes=max_memory_bytes,
    )[0]  # fmt: skip


def reachability_batch(
    models: Sequence[Any],
    starts: Sequence[Any],
    goals: Any,
    horizons: Any,
    grids: Sequence[Sequence[Any]],
    form: str = "paper",
    *,
    goal_weights: Any = None,
    keep_per_horizon: bool = True,
    max_memory_bytes: int | None = None,
) -> list[ReachSet]:
    """:func:`reachability` for several cases (model, start, grid) that share the goals, horizons
    and form: bit for bit ``[reachability(m, x_s, goals, horizons, grid, form, ...) for ...]``,
    with one density pass over all of them (each case and horizon keeps its own series window).

    ``models``, ``starts`` (each (D,), m) and ``grids`` (each D 1-D arrays, m) give one case each;
    the other parameters are :func:`reachability`'s (the memory limit applies to each grid).
    Returns one :class:`ReachSet` per case.
    """
    if not len(models) == len(starts) == len(grids):
        raise ValidationError(
            f"models, starts, grids: one of each per case, got {len(models)}, {len(starts)}, {len(grids)}"
        )
    cases = []
    for model, x_s, grid in zip(models, starts, grids, strict=True):
        x_s, g, h, axes, form_used, log_w = _check_inputs(
            model, x_s, goals, horizons, grid, form, goal_weights
        )
        arrays = (h.size if keep_per_horizon else 0) + 3  # per horizon, the maximum, a buffer, a partial sum
        check_memory(8.0 * arrays * math.prod(a.size for a in axes), _grid_label(axes, h), max_memory_bytes)
        cases.append((_transitions(model, x_s, g, h, form_used), axes))
    return _reach_fast(cases, h, form_used, log_w, keep_per_horizon) if cases else []


def _transitions(model: Any, x_s: np.ndarray, goals: np.ndarray, h: np.ndarray, form: str) -> list[Any]:
    """One transition (K rows) per horizon.

    An :class:`OperatorModel` with the base class's ``transition`` takes every horizon in one
    call, the K goals repeated per horizon with one ``tau`` per row: its transitions are row by
    row, so each horizon's rows are those of its own call, while the propagated form's
    integration loop runs once instead of H times. Other models (and subclasses with their own
    ``transition``, which may take a scalar ``tau`` only) are asked one horizon at a time.
    """
    batched = isinstance(model, OperatorModel) and type(model).transition is OperatorModel.transition
    if not batched or h.size == 1:
        return [model.transition(x_s, goals, float(tau), form) for tau in h]
    k = goals.shape[0]
    rows = np.broadcast_to(x_s, (h.size * k, x_s.shape[0]))
    tr = model.transition(rows, np.tile(goals, (h.size, 1)), np.repeat(h, k), form)
    return [Transition(*(p[i * k : (i + 1) * k] for p in tr)) for i in range(h.size)]


def reachability_naive(
    model: Any,
    x_s: Any,
    goals: Any,
    horizons: Any,
    grid: Sequence[Any],
    form: str = "paper",
    *,
    goal_weights: Any = None,
    keep_per_horizon: bool = True,
    chunk: int = 4096,
    max_memory_bytes: int | None = None,
) -> ReachSet:
    """Per-voxel reference for :func:`reachability` (eq 14 evaluated directly; slow).

    For every horizon and every voxel (in chunks of ``chunk`` voxels), ``sum_n log sum_k w_k P_n``
    is evaluated from :func:`~psychic.density.log_mixture` at the voxel's coordinates, with no
    reuse of per-axis tables. Same parameters and result as :func:`reachability`, plus ``chunk``.
    """
    x_s, goals, h, axes, form, log_w = _check_inputs(model, x_s, goals, horizons, grid, form, goal_weights)
    chunk = as_int("chunk", chunk, minimum=1)
    n_voxels = math.prod(a.size for a in axes)
    per_chunk = min(chunk, n_voxels) * goals.shape[0] * len(axes) * 12  # log_mixture's temporaries
    check_memory(8.0 * ((h.size + 1) * n_voxels + per_chunk), _grid_label(axes, h), max_memory_bytes)
    shape = tuple(a.size for a in axes)
    size = int(np.prod(shape))
    per = np.empty((h.size, size))
    for i, tau in enumerate(h):
        tr = model.transition(x_s, goals, float(tau), form)  # each (K, D)
        for start in range(0, size, chunk):
            idx = np.unravel_index(np.arange(start, min(start + chunk, size)), shape)
            x = np.stack([a[j] for a, j in zip(axes, idx, strict=True)], axis=1)  # (M, D) voxel centres
            lm = log_mixture(x[:, None, :], *(p[None] for p in tr))  # (M, K, D)
            per[i, start : start + x.shape[0]] = logsumexp(lm + log_w[None, :, None], axis=1).sum(axis=1)
    per = per.reshape((h.size, *shape))
    return _finish(per.max(axis=0), per if keep_per_horizon else None, axes, h, form)


# --------------------------------------------------------------------------- calibration
def coverage(
    model: Any,
    starts: Any,
    goals: Any,
    futures: Any,
    horizon: float,
    level: float = 0.9,
    form: str = "paper",
    grid_points: int = 40,
    *,
    span: float = 5.0,
    max_memory_bytes: int | None = None,
) -> Coverage:
    """Calibration of the ``level`` credible region at one horizon over n trials.

    Trial i builds a grid of ``grid_points`` per axis spanning ``span`` standard deviations of the
    transition (its full mixture moments, over all of the trial's goals) around its mean, computes
    ``reachability(model, starts[i], goals[i], [horizon], grid, form)`` and checks whether
    ``futures[i]`` lies in the region (:meth:`ReachSet.contains`). A calibrated model gives
    ``rate ≈ level``.

    Parameters
    ----------
    model : OperatorModel
    starts : (n, D)
        Start positions x_s (m).
    goals : (n, D) or (n, K, D)
        The goal(s) each trial's region is conditioned on (m).
    futures : (n, D)
        True positions (m) ``horizon`` seconds after each start.
    horizon : float
        Horizon (s).
    level : float in (0, 1)
        Credible level.
    form : {"paper", "propagated"}
    grid_points : int
        Grid points per axis (>= 2).
    span : float
        Half-width of the grid in transition standard deviations.
    max_memory_bytes : int, optional
        Memory limit of each trial's grid (as :func:`reachability`).

    Returns
    -------
    Coverage
        ``rate``, ``hits``, ``n``, the settings, and ``inside`` (n,) bool per trial.
    """
    form = as_choice("form", form, FORMS)
    level = check_level(level)
    horizon = as_positive("horizon", horizon)
    grid_points = as_int("grid_points", grid_points, minimum=2)
    span = as_positive("span", span)
    starts = check_positions("starts", as_array("starts", starts, ndim=2))
    n, d = starts.shape
    if n == 0:
        raise ValidationError("starts: expected at least one trial (row), got shape (0, D)")
    _check_model(model, d, "starts")
    futures = check_positions("futures", as_array("futures", futures, shape=(n, d)))
    goals = check_positions("goals", as_array("goals", goals, ndim=(2, 3)))
    goals = goals[:, None, :] if goals.ndim == 2 else goals
    if goals.shape[0] != n or goals.shape[2] != d:
        raise ValidationError(f"goals: expected shape ({n}, {d}) or ({n}, K, {d}), got {goals.shape}")
    check_memory(8.0 * 6 * grid_points**d, f"coverage grids of {grid_points}^{d} points", max_memory_bytes)
    inside = np.zeros(n, dtype=bool)
    for i in range(n):
        tr = model.transition(starts[i], goals[i], horizon, form)
        mean = tr.mean + tr.n_jumps * tr.jump_mean
        sd = np.sqrt(tr.var + tr.n_jumps * (tr.jump_var + tr.jump_mean**2))
        lo, hi = (mean - span * sd).min(axis=0), (mean + span * sd).max(axis=0)
        grid = tuple(frozen(np.linspace(lo[k], hi[k], grid_points)) for k in range(d))
        rs = _reach_fast([([tr], grid)], np.array([horizon]), form, np.zeros(goals.shape[1]), False)[0]
        inside[i] = rs.contains(futures[i], level)
    hits = int(inside.sum())
    return Coverage(hits / n, hits, n, level, horizon, form, inside)
