"""The one seam to OSQP: set up once, then update values, warm start and solve.

OSQP facts this adapter handles so nothing else has to:

- Statuses are compared as ``osqp.SolverStatus`` members, never as integers.
- An infeasible problem returns ``x`` of ~2.1e9 (not NaN): the caller's gate must check values,
  and this adapter never reports such a status as solved.
- NaN in ``q`` or ``l`` is not validated by OSQP, and ``update()`` with ``l > u`` prints an
  error, raises nothing and keeps the previous bounds. :meth:`OSQPSolver.update` therefore
  checks finiteness and ``l <= u`` itself and refuses the data (returns False) instead.
- ``time_limit`` is the deadline; OSQP reads 0 as "no limit", so the config requires > 0.
- An ``osqp.OSQP`` object cannot be pickled: build one per process.
- OSQP's default adapts rho at an interval set from the measured setup time, so the iterates
  depend on the machine's load; a fixed interval (25) keeps solves reproducible.
- OSQP 1.x's Python ``OSQP.update`` clips the bounds to ±OSQP_INFTY and caches every vector for
  its derivatives, and ``solve`` builds a namespace of every info field: together several tens
  of microseconds per step. Our data are finite (checked in :meth:`OSQPSolver.update`) and no
  derivatives are taken, so the per-step calls go to the compiled solver underneath
  (``OSQP._solver``) when it is there, and through the public methods otherwise.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import osqp

from psychic.exceptions import SolverError

from .config import MPCConfig
from .qp import QPData, QPStructure

__all__ = ["OSQPSolver", "SolveResult"]


class SolveResult(NamedTuple):
    """``z`` the primal solution (a copy), ``status`` OSQP's status string, ``acceptable``
    (SOLVED, or SOLVED_INACCURATE when allowed), ``inaccurate``, ``run_time`` OSQP's own (s)."""

    z: np.ndarray
    y: np.ndarray
    status: str
    acceptable: bool
    inaccurate: bool
    run_time: float


def _vectors_valid(data: QPData) -> bool:
    """``q`` finite (its sum of squares: NaN and inf propagate) and ``l <= u`` everywhere (NaN
    fails the comparison)."""
    return math.isfinite(np.vdot(data.q, data.q)) and np.count_nonzero(data.l <= data.u) == data.l.size


class OSQPSolver:
    """OSQP set up once on a :class:`~psychic.control.qp.QPStructure`; values updated per step."""

    def __init__(self, qp: QPStructure, config: MPCConfig) -> None:
        self.qp = qp
        self.config = config
        self.accept_inaccurate = config.accept_inaccurate
        solved, inaccurate = osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE
        # per status value: (name, solved, inaccurate), formed once instead of an enum per solve
        self._status = {
            int(st): (st.name.removeprefix("OSQP_").lower(), st == solved, st == inaccurate)
            for st in osqp.SolverStatus
        }
        self._zeros_x, self._zeros_y = np.zeros(qp.P.shape[0]), np.zeros(qp.A.shape[0])
        self._time_limit = config.deadline_s
        self._setup()

    def _setup(self) -> None:
        qp, config = self.qp, self.config
        self._solver = osqp.OSQP()
        # copies: OSQP's Python wrapper keeps the matrices it was set up with and writes each
        # later Px into them (its derivative cache), which would change the shared structure
        self._solver.setup(
            qp.P.copy(), np.zeros(qp.P.shape[0]), qp.A.copy(), qp.l, qp.u,
            eps_abs=config.eps_abs, eps_rel=config.eps_rel, max_iter=config.max_iter,
            time_limit=self._time_limit, polishing=config.polish, warm_starting=True, verbose=False,
            adaptive_rho_interval=25,
        )  # fmt: skip
        self._Px = self._Px_setup = qp.P.data.copy()
        self._Px_kept: np.ndarray | None = None
        ext = getattr(self._solver, "_solver", None)
        needed = ("update_data_vec", "warm_start", "solve", "info", "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, a) for a in needed) else None
        self._rho0 = self.rho

    @property
    def rho(self) -> float:
        """OSQP's current ADMM step size (it adapts during solves)."""
        solver = self._solver._solver if self._ext is None else self._ext
        return float(solver.get_settings().rho)

    def reset(self) -> None:
        """Back to a fresh setup, so that a reset controller repeats a fresh one's solves bit for
        bit: OSQP keeps the rho it adapted and, after new values of ``P``, the scaling and
        factorisation they gave, from one problem to the next. Set up again only when either
        happened (the problem vectors and the warm start are loaded before every solve)."""
        if self.rho != self._rho0 or self._Px is not self._Px_setup:
            self._setup()

    @staticmethod
    def valid(data: QPData) -> bool:
        """Finite ``Px`` and ``q`` (``q``'s sum of squares finite: beyond 1e154 is not), ``l <= u``
        (a NaN bound fails the comparison): what OSQP does not check, or checks and then
        ignores; :meth:`update` refuses the same data."""
        return bool(np.isfinite(data.Px).all()) and _vectors_valid(data)

    def update(self, data: QPData) -> bool:
        """Load ``data``; False (nothing loaded) when it is not :meth:`valid`."""
        # the loaded P is finite: no need to check it again; a read-only array that was loaded
        # (or found equal) before holds the same values still
        same_p = data.Px is self._Px_kept or (
            data.Px.shape == self._Px.shape and bool((data.Px == self._Px).all())
        )
        finite = _vectors_valid(data)
        if not (finite and (same_p or np.isfinite(data.Px).all())):
            return False
        if same_p and self._ext is not None:
            self._ext.update_data_vec(q=data.q, l=data.l, u=data.u)
        elif same_p:
            self._solver.update(q=data.q, l=data.l, u=data.u)
        else:
            self._solver.update(q=data.q, l=data.l, u=data.u, Px=data.Px)
            self._Px = data.Px.copy()
        self._Px_kept = data.Px if not data.Px.flags.writeable else None
        return True

    def warm_start(self, z: np.ndarray | None, y: np.ndarray | None = None) -> None:
        """Start the next solve at ``z`` (and duals ``y``); zeros when None."""
        x = self._zeros_x if z is None else z
        y = self._zeros_y if y is None else y
        (self._solver if self._ext is None else self._ext).warm_start(x=x, y=y)

    def set_time_limit(self, seconds: float) -> None:
        """Change the deadline (s, > 0); kept over :meth:`reset`."""
        self._time_limit = float(seconds)
        self._solver.update_settings(time_limit=self._time_limit)

    def solve(self) -> SolveResult:
        if self._ext is not None:
            self._ext.solve()
            info, sol = self._ext.info, self._ext.solution
            # each read of the compiled solution's x and y is a fresh float64 copy: ours to keep
            x, y, status_val, run_time = sol.x, sol.y, info.status_val, info.run_time
            fresh = (type(x) is np.ndarray and type(y) is np.ndarray and x.dtype == y.dtype == np.float64
                     and x.flags.owndata and y.flags.owndata)  # fmt: skip
        else:
            res = self._solver.solve(raise_error=False)
            x, y, status_val, run_time = res.x, res.y, res.info.status_val, res.info.run_time
            fresh = False
        try:
            name, solved, inaccurate = self._status[status_val]
        except KeyError:
            raise SolverError(f"OSQP returned the status value {status_val!r}, not a SolverStatus") from None
        acceptable = solved or (inaccurate and self.accept_inaccurate)
        if not fresh:
            x, y = np.array(x, dtype=float), np.array(y, dtype=float)
        return SolveResult(x, y, name, acceptable, inaccurate, float(run_time))
