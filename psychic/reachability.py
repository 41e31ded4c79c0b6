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

Calibration (DESIGN §3) is the share of true future positions that fall inside the q-credible
region at their horizon; :func:`coverage` measures it for any model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real
from typing import Any, NamedTuple

import numpy as np
from scipy.special import logsumexp

from ._validation import as_array, as_choice, as_int, as_positive
from .density import log_mixture
from .exceptions import ValidationError
from .operator import FORMS

__all__ = ["Coverage", "ReachSet", "Slice", "coverage", "reachability", "reachability_naive"]


class Slice(NamedTuple):
    """A (D-1)-dimensional cut of a :class:`ReachSet` at one grid index of one axis.

    ``values`` is the log score on the cut, ``axes`` the grids (m) of the remaining axes in order,
    ``axis`` the cut axis, ``index`` its grid index nearest to the requested value and ``value``
    the grid coordinate (m) actually used.
    """

    values: np.ndarray
    axes: tuple[np.ndarray, ...]
    axis: int
    index: int
    value: float


class Coverage(NamedTuple):
    """Calibration of credible regions: ``rate = hits / n`` true futures inside the region."""

    rate: float
    hits: int
    n: int
    level: float
    horizon: float
    form: str
    inside: np.ndarray


def _cell_widths(axis: np.ndarray) -> np.ndarray:
    """Width (m) of the cell around each grid point: half-way to each neighbour, one spacing at edges."""
    if axis.size == 1:
        return np.ones(1)
    edges = np.concatenate([[axis[0]], 0.5 * (axis[1:] + axis[:-1]), [axis[-1]]])
    w = np.diff(edges)
    w[0] *= 2.0
    w[-1] *= 2.0
    return w


def _check_level(level: Any) -> float:
    if isinstance(level, bool) or not isinstance(level, Real) or not 0.0 < float(level) < 1.0:
        raise ValidationError(f"level: expected a number in (0, 1), e.g. 0.9, got {level!r}")
    return float(level)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ReachSet:
    """The result of :func:`reachability` on a D-dimensional grid.

    Attributes
    ----------
    logp : (N_1, ..., N_D)
        Eq 14: the maximum over horizons of the log density (log m^-D) at each voxel centre.
    logp_per_horizon : (H, N_1, ..., N_D) or None
        The log density at each horizon (None with ``keep_per_horizon=False``).
    axes : tuple of D 1-D arrays
        The grid, one increasing array of coordinates (m) per axis.
    horizons : (H,)
        The horizons in seconds.
    form : {"paper", "propagated"}
        The transition form used.

    Notes
    -----
    Probabilities and credible regions are computed on the grid: the score is exponentiated,
    multiplied by the voxel volume (m^D; cells extend half-way to each neighbour) and normalised
    to sum to one over the grid. Mass outside the grid is ignored, so the grid should cover the
    reachable set (say ±5 standard deviations of the transition). For a single horizon that is
    the transition density's mass. The eq-14 maximum over horizons is the upper envelope of H
    densities, not a density itself: its "mass" is only defined after this normalisation.
    """

    logp: np.ndarray
    logp_per_horizon: np.ndarray | None
    axes: tuple[np.ndarray, ...]
    horizons: np.ndarray
    form: str

    @property
    def ndim(self) -> int:
        """Number of axes D."""
        return len(self.axes)

    def _field(self, horizon: float | None) -> np.ndarray:
        if horizon is None:
            return self.logp
        h = as_positive("horizon", horizon)
        hit = np.flatnonzero(np.isclose(self.horizons, h, rtol=1e-9, atol=0.0))
        if hit.size == 0:
            raise ValidationError(
                f"horizon: expected one of the computed horizons {self.horizons.tolist()} s, got {horizon!r}"
            )
        if self.logp_per_horizon is None:
            if self.horizons.size == 1:
                return self.logp
            raise ValidationError(
                "horizon: per-horizon scores were not kept (keep_per_horizon=False); "
                "pass horizon=None for the eq-14 maximum or recompute with keep_per_horizon=True"
            )
        return self.logp_per_horizon[int(hit[0])]

    def voxel_volume(self) -> np.ndarray:
        """Volume (m^D) of each voxel, shape (N_1, ..., N_D)."""
        vol = np.ones(())
        for n, a in enumerate(self.axes):
            vol = vol * _cell_widths(a).reshape((1,) * n + (-1,) + (1,) * (self.ndim - n - 1))
        return np.broadcast_to(vol, self.logp.shape)

    def density(self, horizon: float | None = None) -> np.ndarray:
        """Probability of each voxel, normalised over the grid (sums to 1).

        Parameters
        ----------
        horizon : float, optional
            A computed horizon (s); None for the eq-14 maximum over horizons (see Notes of
            :class:`ReachSet`).
        """
        lp = self._field(horizon)
        mass = np.exp(lp - lp.max()) * self.voxel_volume()
        return mass / mass.sum()

    def credible(self, level: float, horizon: float | None = None) -> np.ndarray:
        """Boolean mask (N_1, ..., N_D) of the highest-density region holding ``level`` of the mass.

        Voxels are sorted by density (descending, ties by flat index) and accumulated until their
        normalised mass reaches ``level``: the smallest such set, a highest-posterior-density region.

        Parameters
        ----------
        level : float in (0, 1)
            Probability mass to hold, e.g. 0.9.
        horizon : float, optional
            A computed horizon (s); None for the eq-14 maximum (mass after normalising over the grid).
        """
        level = _check_level(level)
        lp = self._field(horizon)
        mass = self.density(horizon).ravel()
        order = np.argsort(-lp.ravel(), kind="stable")
        cum = np.cumsum(mass[order])
        n = min(int(np.searchsorted(cum, level, side="left")) + 1, cum.size)
        mask = np.zeros(lp.size, dtype=bool)
        mask[order[:n]] = True
        return mask.reshape(lp.shape)

    def _voxel_index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest voxel (flat index) of each point, and whether the point lies inside the grid's cells."""
        idx = []
        inside = np.ones(points.shape[0], dtype=bool)
        for n, a in enumerate(self.axes):
            idx.append(np.searchsorted(0.5 * (a[1:] + a[:-1]), points[:, n]))
            w = _cell_widths(a)
            inside &= (points[:, n] >= a[0] - 0.5 * w[0]) & (points[:, n] <= a[-1] + 0.5 * w[-1])
        return np.ravel_multi_index(tuple(idx), self.logp.shape), inside

    def contains(self, point: Any, level: float, horizon: float | None = None) -> bool | np.ndarray:
        """Whether ``point`` (D,) or each row of ``points`` (n, D) lies in the ``level`` credible region.

        A point counts when its nearest voxel is in :meth:`credible`'s mask; points outside the
        grid's cells are outside the region. Used for calibration (:func:`coverage`).
        """
        level = _check_level(level)
        p = as_array("point", point, ndim=(1, 2))
        single = p.ndim == 1
        p = p.reshape(1, -1) if single else p
        if p.shape[1] != self.ndim:
            raise ValidationError(
                f"point: expected {self.ndim} coordinates (one per axis), got shape {p.shape}"
            )
        flat, inside = self._voxel_index(p)
        if p.shape[0] <= 8:
            # A voxel is in the region iff the mass of the voxels sorted before it is below the
            # level: O(N) per point, no sort (the calibration loop's hot path).
            lp = self._field(horizon).ravel()
            mass = self.density(horizon).ravel()
            rank = np.arange(lp.size)
            hit = np.array(
                [mass[(lp > lp[f]) | ((lp == lp[f]) & (rank < f))].sum() < level for f in flat], dtype=bool
            )
        else:
            hit = self.credible(level, horizon).ravel()[flat]
        hit &= inside
        return bool(hit[0]) if single else hit

    def slice(self, axis: int, value: float, horizon: float | None = None) -> Slice:
        """The score on the plane (D = 3; a (D-1)-D cut in general) through the grid index nearest ``value``.

        Parameters
        ----------
        axis : int
            Axis to cut, 0 <= axis < D.
        value : float
            Coordinate (m) along ``axis``; the nearest grid point is used.
        horizon : float, optional
            A computed horizon (s); None for eq 14's maximum.
        """
        if self.ndim < 2:
            raise ValidationError("slice: needs a grid of at least 2 axes; this ReachSet has 1")
        axis = as_int("axis", axis, minimum=0)
        if axis >= self.ndim:
            raise ValidationError(f"axis: expected 0 <= axis < {self.ndim}, got {axis}")
        value = float(as_array("value", value, ndim=0))
        a = self.axes[axis]
        i = int(np.argmin(np.abs(a - value)))
        values = np.take(self._field(horizon), i, axis=axis)
        rest = tuple(g for n, g in enumerate(self.axes) if n != axis)
        return Slice(values, rest, axis, i, float(a[i]))


# --------------------------------------------------------------------------- validation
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
    x_s = as_array("x_s", x_s, ndim=1)
    d = x_s.shape[0]
    _check_model(model, d, "x_s")
    goals = as_array("goals", goals, ndim=(1, 2))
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
        a = as_array(f"grid[{n}]", a, ndim=1)
        if a.size == 0 or np.any(np.diff(a) <= 0):
            raise ValidationError(
                f"grid[{n}]: expected a non-empty, strictly increasing array of coordinates (m)"
            )
        axes.append(_frozen(a.copy()))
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


def _finish(
    logp: np.ndarray, per: np.ndarray | None, axes: tuple[np.ndarray, ...], h: np.ndarray, form: str
) -> ReachSet:
    return ReachSet(_frozen(logp), None if per is None else _frozen(per), axes, _frozen(h.copy()), form)


def _reach_fast(
    transitions: list[Any],
    axes: tuple[np.ndarray, ...],
    h: np.ndarray,
    form: str,
    log_w: np.ndarray,
    keep_per_horizon: bool,
) -> ReachSet:
    """The separable fast path on validated inputs, from one transition (K rows) per horizon."""
    d = len(axes)
    shape = tuple(a.size for a in axes)
    xcat = np.concatenate(axes)
    which = np.repeat(np.arange(d), [a.size for a in axes])  # axis of each entry of xcat
    splits = np.cumsum([a.size for a in axes])[:-1]
    per = np.empty((h.size, *shape)) if keep_per_horizon else None
    logp = np.full(shape, -np.inf)
    buf = np.empty(shape) if per is None else None
    for i, tr in enumerate(transitions):
        # All axes in one log_mixture call: its series truncation then matches the naive reference's.
        lm = log_mixture(xcat[None, :], *(p[:, which] for p in tr))  # (K, sum N_n)
        tables = np.split(logsumexp(lm + log_w[:, None], axis=0), splits)
        out = per[i] if per is not None else buf
        partial = tables[0]
        for t in tables[1:-1]:
            partial = partial[..., None] + t
        if d == 1:
            out[...] = partial
        else:
            np.add(partial[..., None], tables[-1], out=out)
        np.maximum(logp, out, out=logp)
    return _finish(logp, per, axes, h, form)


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

    Returns
    -------
    ReachSet
    """
    x_s, goals, h, axes, form, log_w = _check_inputs(model, x_s, goals, horizons, grid, form, goal_weights)
    transitions = [model.transition(x_s, goals, float(tau), form) for tau in h]
    return _reach_fast(transitions, axes, h, form, log_w, keep_per_horizon)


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
) -> ReachSet:
    """Per-voxel reference for :func:`reachability` (eq 14 evaluated directly; slow).

    For every horizon and every voxel (in chunks of ``chunk`` voxels), ``sum_n log sum_k w_k P_n``
    is evaluated from :func:`~psychic.density.log_mixture` at the voxel's coordinates, with no
    reuse of per-axis tables. Same parameters and result as :func:`reachability`, plus ``chunk``.
    """
    x_s, goals, h, axes, form, log_w = _check_inputs(model, x_s, goals, horizons, grid, form, goal_weights)
    chunk = as_int("chunk", chunk, minimum=1)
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

    Returns
    -------
    Coverage
        ``rate``, ``hits``, ``n``, the settings, and ``inside`` (n,) bool per trial.
    """
    form = as_choice("form", form, FORMS)
    level = _check_level(level)
    horizon = as_positive("horizon", horizon)
    grid_points = as_int("grid_points", grid_points, minimum=2)
    span = as_positive("span", span)
    starts = as_array("starts", starts, ndim=2)
    n, d = starts.shape
    if n == 0:
        raise ValidationError("starts: expected at least one trial (row), got shape (0, D)")
    _check_model(model, d, "starts")
    futures = as_array("futures", futures, shape=(n, d))
    goals = as_array("goals", goals, ndim=(2, 3))
    goals = goals[:, None, :] if goals.ndim == 2 else goals
    if goals.shape[0] != n or goals.shape[2] != d:
        raise ValidationError(f"goals: expected shape ({n}, {d}) or ({n}, K, {d}), got {goals.shape}")
    inside = np.zeros(n, dtype=bool)
    for i in range(n):
        tr = model.transition(starts[i], goals[i], horizon, form)
        mean = tr.mean + tr.n_jumps * tr.jump_mean
        sd = np.sqrt(tr.var + tr.n_jumps * (tr.jump_var + tr.jump_mean**2))
        lo, hi = (mean - span * sd).min(axis=0), (mean + span * sd).max(axis=0)
        grid = tuple(_frozen(np.linspace(lo[k], hi[k], grid_points)) for k in range(d))
        rs = _reach_fast([tr], grid, np.array([horizon]), form, np.zeros(goals.shape[1]), False)
        inside[i] = rs.contains(futures[i], level)
    hits = int(inside.sum())
    return Coverage(hits / n, hits, n, level, horizon, form, inside)
