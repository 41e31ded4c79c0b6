"""The value a reachability computation returns: eq 14 on a grid, its credible regions and slices.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from numbers import Real
from typing import Any, NamedTuple

import numpy as np

from ._validation import as_array, as_int, as_positive
from .exceptions import SolverError, ValidationError

__all__ = ["ReachSet", "Slice", "check_level", "frozen"]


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


def _cell_widths(axis: np.ndarray) -> np.ndarray:
    """Width (m) of the cell around each grid point: half-way to each neighbour, one spacing at edges."""
    if axis.size == 1:
        return np.ones(1)
    edges = np.concatenate([[axis[0]], 0.5 * (axis[1:] + axis[:-1]), [axis[-1]]])
    w = np.diff(edges)
    w[0] *= 2.0
    w[-1] *= 2.0
    return w


def check_level(level: Any) -> float:
    if isinstance(level, bool) or not isinstance(level, Real) or not 0.0 < float(level) < 1.0:
        raise ValidationError(f"level: expected a number in (0, 1), e.g. 0.9, got {level!r}")
    return float(level)


def frozen(a: np.ndarray) -> np.ndarray:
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
        """Volume (m^D) of each voxel, shape (N_1, ..., N_D) (read-only)."""
        return self._volume

    @cached_property
    def _volume(self) -> np.ndarray:
        # Formed once per set: every density and credible region of its horizons uses it.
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
        return self._mass(self._field(horizon))

    def _mass(self, lp: np.ndarray) -> np.ndarray:
        """:meth:`density` of the score field ``lp``."""
        top = float(lp.max())
        if not np.isfinite(top):  # a grid of -inf (or NaN) scores has no mass to normalise
            raise SolverError(f"horizon: the grid's highest log density is {top}; it holds no probability")
        mass = np.exp(lp - top) * self.voxel_volume()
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
        level = check_level(level)
        lp = self._field(horizon)
        mass = self._mass(lp).ravel()
        key = -lp.ravel()
        # The region is a prefix of the stable sort by key. The voxels scoring at least the k-th
        # highest are such a prefix (ties included), and a stable sort of them keeps their index
        # order, so their order and running mass are the full sort's, bit for bit. Regions are
        # usually a small share of the grid: sort that share first, everything only if the level
        # lies beyond it.
        k = max(key.size // 8, 1)
        top = np.flatnonzero(key <= np.partition(key, k - 1)[k - 1])
        order = top[np.argsort(key[top], kind="stable")]
        cum = np.cumsum(mass[order])
        n = int(np.searchsorted(cum, level, side="left")) + 1
        if n > cum.size:  # not reached within the share (or a share of the whole grid): the full sort
            order = np.argsort(key, kind="stable")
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
        level = check_level(level)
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
            field = self._field(horizon)
            lp, mass = field.ravel(), self._mass(field).ravel()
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
