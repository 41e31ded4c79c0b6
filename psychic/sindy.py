"""SINDy fits of the jump-drift-diffusion terms, the goal as control input (paper §III).

Per axis ``a`` (axes are independent) the pointwise drift samples ``d_a / dt`` are
regressed by pysindy's SSR on a polynomial library of ``(x_a, g_a)``, the goal entering as the
control input ``u``: ``SINDy(...).fit(x_a, t, x_dot=d_a/dt, u=g_a)``. This is a conditional-moment
estimator of ``M1(x, g)``. The goal-aware residuals ``r = d - mu(x, g) dt`` are then exact
drift-free increments (their start state does not depend on their own noise), so the
remaining terms are read off them:

- ``jump_method="mixture"`` (default): sigma², lambda and sigma_b² per axis by maximum likelihood
  of the residuals' Poisson–Gaussian law (the EM of :mod:`psychic.kramers_moyal`), constants in
  x and g.
- ``jump_method="moments"``: SINDy fits of the residuals' cumulant rates ``K2 = M2``,
  ``K4 = M4 - 3 M2² dt`` and ``K6`` (each with its own library, ``moment_library``), and eq 8–9
  applied pointwise with guards: ``sigma_b² = K6 / (5 K4)``, ``lambda = K4 / (3 sigma_b⁴)``,
  ``sigma² = K2 - lambda sigma_b²``.

The fitted terms are evaluated from the library's ``powers_`` and the coefficients, never by
parsing strings, in numpy and in CasADi (:meth:`SindyOperator.to_casadi`).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._mixture import fit_jump_mixture, no_jump_fit
from ._persist import write_model
from ._validation import as_array, as_choice, as_int, check_fitted
from .exceptions import InsufficientDataError, ValidationError
from .jump_law import jump_parameters
from .operator import OperatorModel, Terms
from .polynomial import PolynomialTerms, fit_polynomial
from .sindy_file import read_sindy
from .trajectory import Trajectory, check_trajectory

__all__ = ["SindyOperator"]

_CONST_POWERS = np.zeros((1, 2), dtype=int)  # a constant term: x^0 g^0
_SNAPSHOT_STRUCTURES: dict[tuple, tuple] = {}  # casadi_structure() of snapshots, per library


_TERM_LISTS = ("drift_", "diffusion_terms_", "jump_rate_terms_", "jump_var_terms_")


class _Snapshot(NamedTuple):
    """What :meth:`SindyOperator.from_coefficients` keeps: the library ``powers``, the axes'
    variable ``names``, every coefficient (read-only, the order of ``parameter_vector``), the
    structure, and the four term lists once they have been built from them (None before)."""

    powers: np.ndarray
    names: list
    flat: np.ndarray
    structure: tuple | None
    terms: tuple | None = None


class SindyOperator(OperatorModel):
    """SINDy operator model: drift (and optionally the jump terms) as sparse polynomials in x, g.

    Parameters
    ----------
    degree : int
        Degree of the drift library in ``(x_a, g_a)`` per axis. The default 1 (terms 1, x, g)
        holds the paper's drift ``theta (g - x)``; 2 adds x², x g, g², which on short
        pick-and-place records (each axis's goal takes two or three values) fits locally
        repelling drifts on about a quarter of the axes (measured: 7-8 of 30 axis fits on 15-60 s
        two-goal records, none at degree 1) and needs longer, richer records.
    jump_method : {"mixture", "moments"}
        How diffusion, jump rate and jump variance are fitted (module docstring).
    moment_degree : int
        Library degree for the cumulant fits with ``jump_method="moments"`` (0: constants).
    ssr : dict, optional
        Arguments of pysindy's SSR optimizer, updating the default ``{"alpha": 1e-6,
        "criteria": "coefficient_value", "normalize_columns": True}``. SSR removes the smallest
        (column-normalised) coefficient at a time and picks the sparsity at the error-history
        elbow; without normalisation a small-range axis (z on a table) trades ``z`` for
        collinear ``z²`` terms.
    min_samples : int
        Shortest trajectory accepted.

    Attributes
    ----------
    drift_ : list of PolynomialTerms, one per axis (m/s).
    diffusion_terms_, jump_rate_terms_, jump_var_terms_ : per-axis PolynomialTerms of sigma²,
        lambda and sigma_b² (constants with ``"mixture"``); with ``"moments"``, the fitted
        cumulant-rate polynomials ``k2_terms_``, ``k4_terms_``, ``k6_terms_`` instead.
    axes_ : tuple of axis names.
    """

    def __init__(
        self,
        degree: int = 1,
        *,
        jump_method: str = "mixture",
        moment_degree: int = 0,
        ssr: dict[str, Any] | None = None,
        min_samples: int = 20,
    ) -> None:
        self.degree = degree
        self.jump_method = jump_method
        self.moment_degree = moment_degree
        self.ssr = ssr
        self.min_samples = min_samples

    # ------------------------------------------------------------------ fit
    def fit(self, traj: Trajectory, goal_track: Any) -> SindyOperator:
        """Fit to ``traj`` conditioned on the goal track (T, D) in metres (the control input)."""
        degree = as_int("degree", self.degree, minimum=1)
        as_choice("jump_method", self.jump_method, ("mixture", "moments"))
        moment_degree = as_int("moment_degree", self.moment_degree, minimum=0)
        traj = check_trajectory(traj, min_samples=as_int("min_samples", self.min_samples, minimum=5))
        goal = as_array("goal_track", goal_track, ndim=(1, 2))
        if goal.ndim == 1:
            goal = np.broadcast_to(goal, traj.x.shape)
        if goal.shape != traj.x.shape:
            raise ValidationError(
                f"goal_track: expected shape {traj.x.shape} (one goal per sample), got {goal.shape}"
            )
        ssr = {"alpha": 1e-6, "criteria": "coefficient_value", "normalize_columns": True}
        if self.ssr is not None:
            if not isinstance(self.ssr, dict):
                raise ValidationError(f"ssr: expected a dict of SSR arguments, got {type(self.ssr).__name__}")
            ssr.update(self.ssr)
        x, g, d, dt, t = traj.x[:-1], goal[:-1], traj.increments, traj.dt, traj.t[:-1]
        dim = traj.n_axes
        drift, resid = [], np.empty_like(d)
        for k, ax in enumerate(traj.axes):
            names = (ax, f"g_{ax}")
            if np.ptp(x[:, k]) == 0 and np.ptp(g[:, k]) == 0:
                raise InsufficientDataError(
                    f"traj: axis {ax!r} and its goal never change; the drift is not identifiable"
                )
            terms = fit_polynomial(x[:, k], t, d[:, k] / dt, g[:, k], degree, ssr, names)
            drift.append(terms)
            resid[:, k] = d[:, k] - terms(x[:, k], g[:, k]) * dt
        self.drift_ = drift
        self.axes_ = traj.axes
        const = np.zeros((1, 2), dtype=int)
        if self.jump_method == "mixture":
            dif, lam, jv = [], [], []
            for k, ax in enumerate(traj.axes):
                names = (ax, f"g_{ax}")
                e = resid[:, k]
                if np.all(e == 0):
                    fit = no_jump_fit(e, dt)
                else:
                    fit = fit_jump_mixture(e, dt, dt, (float(np.mean(e**2 / dt)), 0.0, 0.0))
                dif.append(PolynomialTerms(const, [max(fit.diffusion, self.var_floor)], names))
                lam.append(PolynomialTerms(const, [fit.jump_rate], names))
                jv.append(PolynomialTerms(const, [fit.jump_var], names))
            self.diffusion_terms_, self.jump_rate_terms_, self.jump_var_terms_ = dif, lam, jv
            self.k2_terms_ = self.k4_terms_ = self.k6_terms_ = None
        else:
            k2s, k4s, k6s = [], [], []
            for k, ax in enumerate(traj.axes):
                names = (ax, f"g_{ax}")
                e = resid[:, k]
                fit_deg = max(moment_degree, 0)
                k2 = self._fit_moment(x[:, k], t, e**2 / dt, g[:, k], fit_deg, ssr, names)
                m2 = np.maximum(k2(x[:, k], g[:, k]), 0.0)
                k4 = self._fit_moment(x[:, k], t, e**4 / dt - 3.0 * m2**2 * dt, g[:, k], fit_deg, ssr, names)
                c4 = k4(x[:, k], g[:, k])
                y6 = e**6 / dt - 15.0 * c4 * m2 * dt - 15.0 * m2**3 * dt**2
                k6 = self._fit_moment(x[:, k], t, y6, g[:, k], fit_deg, ssr, names)
                k2s.append(k2)
                k4s.append(k4)
                k6s.append(k6)
            self.k2_terms_, self.k4_terms_, self.k6_terms_ = k2s, k4s, k6s
            self.diffusion_terms_ = self.jump_rate_terms_ = self.jump_var_terms_ = None
        self.n_features_in_ = dim
        return self

    @classmethod
    def from_coefficients(
        cls,
        powers: np.ndarray,
        drift: np.ndarray,
        diffusion: np.ndarray,
        jump_rate: np.ndarray,
        jump_var: np.ndarray,
        *,
        axes: tuple[str, ...],
        degree: int,
    ) -> SindyOperator:
        """A fitted model from given coefficients (the online stream's snapshot; trusted input).

        ``powers`` (p, 2) exponents of ``(x, g)``, ``drift`` (D, p) coefficients (m/s),
        ``diffusion``, ``jump_rate``, ``jump_var`` (D,) constants (m²/s, 1/s, m²): arrays, or
        lists of floats (the online stream's).
        """
        obj = cls(degree=degree)
        names = [(ax, f"g_{ax}") for ax in axes]
        # Every coefficient in one read-only vector in the order of parameter_vector(): the
        # snapshot is frozen, so its vector and structure are formed once, and its term lists
        # (views of the vector) only when something reads them (a controller needs neither).
        floor = cls.var_floor  # np.maximum(diffusion, floor)'s values: v unless the floor is larger, NaN kept
        terms = [floor if floor > v else v for v in diffusion] + list(jump_rate) + list(jump_var)
        flat = np.array(np.asarray(drift, float).ravel().tolist() + terms, dtype=float)
        flat.setflags(write=False)
        obj.k2_terms_ = obj.k4_terms_ = obj.k6_terms_ = None
        obj.axes_ = tuple(axes)
        obj.n_features_in_ = len(axes)
        key = (powers.tobytes(), powers.shape, len(axes))  # every snapshot of a stream shares it
        obj._snapshot = _Snapshot(powers, names, flat, _SNAPSHOT_STRUCTURES.get(key))
        if obj._snapshot.structure is None:
            structure = obj._structure()
            if len(_SNAPSHOT_STRUCTURES) < 64:
                _SNAPSHOT_STRUCTURES[key] = structure
            obj._snapshot = obj._snapshot._replace(structure=structure)
        return obj

    def __getattr__(self, name: str) -> Any:
        # Reached only when normal lookup fails: a snapshot's term lists, built on first use.
        m = self.__dict__.get("_snapshot")
        if name in _TERM_LISTS and m is not None and m.terms is None:
            self._build_terms(m)
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _build_terms(self, m: _Snapshot) -> None:
        """A snapshot's term lists as views of its coefficient vector (a list set before stays)."""
        d, p, flat, trusted = len(m.names), m.powers.shape[0], m.flat, PolynomialTerms.trusted
        drift = [trusted(m.powers, flat[k * p : (k + 1) * p], n) for k, n in enumerate(m.names)]
        at = [(p + j) * d for j in range(3)]  # where diffusion, jump rate and jump variance start
        one = _CONST_POWERS
        const = [[trusted(one, flat[a + k : a + k + 1], n) for k, n in enumerate(m.names)] for a in at]
        built = (drift, *const)
        for name, terms in zip(_TERM_LISTS, built, strict=True):
            self.__dict__.setdefault(name, terms)
        self.__dict__["_snapshot"] = m._replace(terms=built)

    @staticmethod
    def _fit_moment(x, t, y, u, degree, ssr, names) -> PolynomialTerms:
        if degree == 0:
            return PolynomialTerms(np.zeros((1, 2), dtype=int), [float(np.mean(y))], names)
        return fit_polynomial(x, t, y, u, degree, ssr, names)

    # ------------------------------------------------------------ the terms
    def _moment_terms(self, x: Any, g: Any, k: int, coef: Any = None, backend: str = "numpy") -> tuple:
        """Eq 8–9 pointwise from the cumulant-rate fits (``jump_parameters``, every division guarded)."""
        k2t, k4t, k6t = self.k2_terms_[k], self.k4_terms_[k], self.k6_terms_[k]
        if coef is None:
            k2, k4, k6 = k2t(x, g), k4t(x, g), k6t(x, g)
        else:
            k2, k4, k6 = (t.casadi(x, g, c) for t, c in zip((k2t, k4t, k6t), coef, strict=True))
        jv, lam, s2 = jump_parameters(k2, k4, k6, floor=self.var_floor, backend=backend)
        return s2, lam, jv

    def _terms(self, x: np.ndarray, g: np.ndarray) -> Terms:
        check_fitted(self, "drift_")
        mu = np.column_stack([self.drift_[k](x[:, k], g[:, k]) for k in range(x.shape[1])])
        if self.jump_method == "mixture" and self.diffusion_terms_ is not None:
            s2 = np.column_stack([self.diffusion_terms_[k](x[:, k], g[:, k]) for k in range(x.shape[1])])
            lam = np.column_stack([self.jump_rate_terms_[k](x[:, k], g[:, k]) for k in range(x.shape[1])])
            jv = np.column_stack([self.jump_var_terms_[k](x[:, k], g[:, k]) for k in range(x.shape[1])])
        else:
            parts = [self._moment_terms(x[:, k], g[:, k], k) for k in range(x.shape[1])]
            s2, lam, jv = (np.column_stack([p[i] for p in parts]) for i in range(3))
        s2 = np.broadcast_to(s2, mu.shape)
        lam = np.broadcast_to(lam, mu.shape)
        jv = np.broadcast_to(jv, mu.shape)
        return Terms(mu, s2, lam, jv, np.zeros_like(mu))

    def _drift_slope(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        return np.column_stack([self.drift_[k].derivative_x(x[:, k], g[:, k]) for k in range(x.shape[1])])

    def equations(self) -> list[str]:
        """Readable fitted equations, one line per axis and term."""
        check_fitted(self, "drift_")
        lines = []
        for k, ax in enumerate(self.axes_):
            lines.append(f"drift     d{ax}/dt = {self.drift_[k].format()}  [m/s]")
            if self.diffusion_terms_ is not None:
                lines.append(f"diffusion sigma^2_{ax} = {self.diffusion_terms_[k].format()}  [m^2/s]")
                lines.append(f"jump rate lambda_{ax} = {self.jump_rate_terms_[k].format()}  [1/s]")
                lines.append(f"jump var  sigma_b^2_{ax} = {self.jump_var_terms_[k].format()}  [m^2]")
            else:
                lines.append(f"cumulant  K2_{ax} = {self.k2_terms_[k].format()}  [m^2/s]")
                lines.append(f"cumulant  K4_{ax} = {self.k4_terms_[k].format()}  [m^4/s]")
                lines.append(f"cumulant  K6_{ax} = {self.k6_terms_[k].format()}  [m^6/s]")
        return lines

    # --------------------------------------------------------------- CasADi
    def _term_lists(self) -> list[tuple[str, list[PolynomialTerms]]]:
        """The fitted per-axis polynomials, in the order of :meth:`parameter_vector`."""
        check_fitted(self, "drift_")
        names = ("drift", "diffusion", "jump_rate", "jump_var", "k2", "k4", "k6")
        lists = (
            self.drift_,
            self.diffusion_terms_,
            self.jump_rate_terms_,
            self.jump_var_terms_,
            self.k2_terms_,
            self.k4_terms_,
            self.k6_terms_,
        )
        return [(n, terms) for n, terms in zip(names, lists, strict=True) if terms is not None]

    def _frozen(self) -> _Snapshot | None:
        """A snapshot's memo (:meth:`from_coefficients`) while it still holds the terms it was
        built with: none assigned before they were built, none replaced after (a refit)."""
        m = self.__dict__.get("_snapshot")
        if m is None or self.__dict__.get("k2_terms_") is not None:
            return None
        state = self.__dict__
        if m.terms is None:
            return m if state.keys().isdisjoint(_TERM_LISTS) else None
        return m if all(state.get(n) is t for n, t in zip(_TERM_LISTS, m.terms, strict=True)) else None

    def parameter_vector(self) -> np.ndarray:
        """Every coefficient of every term's polynomial (zeros included), per term and axis."""
        m = self._frozen()
        if m is not None:
            return m.flat.copy()
        return np.concatenate([t.coef for _, terms in self._term_lists() for t in terms])

    def casadi_structure(self) -> tuple:
        m = self._frozen()
        return self._structure() if m is None else m.structure

    def _structure(self) -> tuple:
        return (
            "sindy",
            self.n_features_in_,
            tuple(
                (n, tuple((t.powers.shape, t.powers.dtype.str, t.powers.tobytes()) for t in terms))
                for n, terms in self._term_lists()
            ),
        )

    def _casadi_terms(self, x: Any, g: Any, p: Any) -> Terms:
        import casadi as ca

        d = self.n_features_in_
        coef: dict[str, list[Any]] = {}
        offset = 0
        for name, terms in self._term_lists():
            coef[name] = []
            for t in terms:
                coef[name].append(p[offset : offset + t.coef.size])
                offset += t.coef.size
        mu = [self.drift_[k].casadi(x[k], g[k], coef["drift"][k]) for k in range(d)]
        if self.diffusion_terms_ is not None:
            parts = [
                [getattr(self, f"{n}_terms_")[k].casadi(x[k], g[k], coef[n][k]) for k in range(d)]
                for n in ("diffusion", "jump_rate", "jump_var")
            ]
        else:
            rows = [
                self._moment_terms(x[k], g[k], k, [coef[n][k] for n in ("k2", "k4", "k6")], "casadi")
                for k in range(d)
            ]
            parts = [[r[i] for r in rows] for i in range(3)]
        s2, lam, jv = (ca.vertcat(*v) for v in parts)
        return Terms(ca.vertcat(*mu), s2, lam, jv, ca.SX.zeros(d))

    # ---------------------------------------------------------- persistence
    def _model_dict(self) -> dict[str, Any]:
        check_fitted(self, "drift_")

        def dump(terms: list[PolynomialTerms] | None) -> list[dict[str, Any]] | None:
            return None if terms is None else [t.to_dict() for t in terms]

        return {
            "params": {
                "degree": self.degree,
                "jump_method": self.jump_method,
                "moment_degree": self.moment_degree,
                "ssr": self.ssr,
                "min_samples": self.min_samples,
            },
            "library": {"type": "polynomial", "variables": ["x", "g"], "degree": self.degree},
            "axes": list(self.axes_),
            "drift": dump(self.drift_),
            "diffusion": dump(self.diffusion_terms_),
            "jump_rate": dump(self.jump_rate_terms_),
            "jump_var": dump(self.jump_var_terms_),
            "k2": dump(self.k2_terms_),
            "k4": dump(self.k4_terms_),
            "k6": dump(self.k6_terms_),
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted model as schema-versioned JSON."""
        return write_model(path, "sindy", self._model_dict())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SindyOperator:
        """Read a model written by :meth:`save`, every field checked (types, finiteness, signs,
        integer powers within the library degree, one polynomial per axis); a bad file raises
        :class:`ModelFileError` naming the field."""
        return read_sindy(cls, path)
