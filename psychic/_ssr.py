"""pysindy's SSR from the normal equations, for streaming SINDy fits.

:func:`ssr_normal` reproduces ``pysindy.SSR`` (pysindy 2.1, scikit-learn's ``ridge_regression``
and ``LinearRegression``) for one target using only the sums ``G = Θᵀ Θ``, ``r = Θᵀ y``,
``yy = yᵀ y`` and ``n``. :class:`NormalEquations` accumulates those sums in O(p²) per sample, so
refitting never touches the samples again. :func:`polynomial_features` builds pysindy's
``PolynomialLibrary(degree, include_bias=True)`` columns for inputs ``[x, u]``.

What pysindy does, step by step, and how it is mirrored here:

1. ``normalize_columns``: Θ is divided by its column norms ``‖θ_j‖`` → ``G / (‖θ_i‖ ‖θ_j‖)``,
   ``r / ‖θ_j‖`` with ``‖θ_j‖ = sqrt(G_jj)``. Coefficients are divided by the norms at the end.
2. Every ridge solve is scikit-learn's ``ridge_regression(X, y, alpha)`` with solver "auto",
   which for dense input is "cholesky": ``scipy.linalg.solve(XᵀX + αI, Xᵀy, assume_a="pos")``
   (so the normal equations are what pysindy solves too); on ``LinAlgError`` (not numerically
   positive definite) it falls back to the "svd" solver, ``d = s / (s² + α)`` over singular values
   ``s > 1e-15``; here ``s = sqrt(max(eig(G), 0))``.
3. SSR: full ridge fit, then up to ``max_iter`` times eliminate one term and refit the rest:
   "coefficient_value" drops the smallest ``|w_j|`` among the nonzero entries; "model_residual"
   drops the term whose removal gives the smallest ridge residual. After each step the residual
   ``‖y − Θw‖²`` (plus ``kappa · cond(Θ) · ‖w‖₀`` when ``kappa`` is set) is recorded; the loop
   stops when one term is left. From the sums, ``‖y − Θw‖² = yy − 2 wᵀr + wᵀGw`` and
   ``cond(Θ) = sqrt(cond(G))``; from the QR factor (below), ``‖R w − z‖² + ρ²`` and ``cond(R)``.
4. Selection: with ``kappa`` the smallest recorded error wins, else the elbow of
   ``ind_inflection`` (largest ratio of consecutive errors, counted from the sparsest model).
   **pysindy quirk (mirrored):** ``history_[0]`` is the very array SSR then keeps editing in place,
   so when the elbow picks the *full* model pysindy actually returns the *last* (sparsest)
   iterate. ``pysindy_history_alias=False`` returns the full model instead.
5. Unbias: the support ``|w| > 1e-14`` is refitted by ``LinearRegression(fit_intercept=False)``,
   i.e. ``scipy.linalg.lstsq(X_S, y, cond=1e-6)`` (minimum norm, singular values below
   ``1e-6 · s_max`` dropped). With the QR factor: ``lstsq(R_S, z, cond=1e-6)``, the same problem
   up to an orthogonal factor (same singular values, same cut). From the sums alone: the
   eigen-decomposition of ``G_S`` with eigenvalues below ``1e-12 · λ_max`` dropped (the cut,
   squared), pseudo-inverse applied to ``r_S``.
6. Missing data: pysindy drops samples whose target is NaN (and rejects NaN library values);
   :class:`NormalEquations` skips any sample with a NaN.

The QR factor. ``R`` (``(p+1, p+1)``, upper triangular) of ``[Θ, y] = Q R`` holds the same
information as the sums (``RᵀR = [Θ, y]ᵀ[Θ, y]``; ``R_Θ = R[:p, :p]``, ``z = R[:p, p]``,
``ρ = R[p, p]``) but without squaring the condition number. :class:`NormalEquations` keeps it by
Givens rotations, O(p²) per sample, and passes it on; ``ssr_normal(..., factor=R)`` uses it for
residuals, ``cond`` and the unbias step, and the sums for the ridge solves (as pysindy does).

Agreement and its limits (measured in tests/test_ssr.py). Only the rounding differs from
pysindy's: sums in another order than BLAS's ``XᵀX``, residuals from the sums or ``R``, and the
unbias step on ``R_S`` or ``G_S`` instead of ``X_S``. The returned (unbiased) coefficients agree
to ``~ε cond(X_S) |w|`` with the factor (≤ 1e-11 absolute on psychic's degree-2 and 3 drift
fits) and to ``~ε cond(X_S)² |w|`` from the sums alone (4e-12 at degree 2, but 1e-7 absolute,
2.4e-10 relative, for a degree-3 fit to 100 samples with cond(X_S) = 1.6e3; pysindy's lstsq is
itself accurate to 1e-11 there). With ``unbias=False`` the output is the ridge solution, which
both sides compute from a rounded Gram matrix: agreement ``~ε λ_max(G) / alpha`` along null
directions of a rank-deficient Θ (2.6e-9 relative for normalised degree-3 fits with discrete u).
Decisions are discrete, so results can differ outright where pysindy's own decision is a
rounding-level tie:

- "model_residual" without ``normalize_columns`` on a rank-deficient library (discrete u, so
  u³ ∈ span(1, u, u²), or g² ∈ span(1, g) with two goal values): dropping any column of the
  dependent group leaves the same column space; with ``alpha`` below the rounding of ``G`` the
  trial residuals tie to ~1e-16 and argmin picks by rounding, after which the paths can diverge.
  (Normalised, ``alpha`` relative to the unit diagonal breaks the tie deterministically.)
- two ``|w_j|`` equal to rounding (e.g. identical normalised columns such as ``1`` and ``g``
  while the goal is a positive constant), an elbow tie, or an exact fit (residual at the
  rounding level of ``yy``; clipped at 0 here, where pysindy sees a tiny positive number);
- ``alpha = 0`` with a rank-deficient Θ (Cholesky of a singular matrix: success or the SVD
  fallback is decided by rounding), a singular value of ``X_S`` within rounding of the lstsq
  cut, and ``kappa`` with a rank-deficient Θ (``cond`` of a singular matrix is rounding noise);
- fewer samples than features: scikit-learn then solves the dual ``(XXᵀ + αI)⁻¹``, the same
  ridge solution mathematically but rounded differently.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "LSTSQ_COND",
    "SUPPORT_TOL",
    "NormalEquations",
    "ind_inflection",
    "lstsq_solve",
    "polynomial_features",
    "polynomial_powers",
    "ridge_solve",
    "ssr_normal",
]
# ssr_normal_many (many targets at once, and a scalar path for small libraries): _ssr_batch.py

_SVD_CUT = 1e-15  # scikit-learn's _solve_svd: singular values kept if s > 1e-15
LSTSQ_COND = 1e-6  # LinearRegression(tol=1e-6) -> scipy.linalg.lstsq(cond=1e-6)
SUPPORT_TOL = 1e-14  # BaseOptimizer.fit: ind_ = |coef_| > 1e-14


def polynomial_powers(degree: int) -> np.ndarray:
    """Exponents ``(p, 2)`` of ``(x, u)`` in pysindy's ``PolynomialLibrary(degree, include_bias=True)``.

    Total degree ascending, within a degree ``x`` powers descending: 1, x, u, x², x u, u², x³, …
    (``combinations_with_replacement`` over ``[x, u]``, i.e. ``feature_library.powers_``).
    """
    if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 0:
        raise ValueError(f"degree: expected a nonnegative integer, got {degree!r}")
    return np.array([(d - q, q) for d in range(int(degree) + 1) for q in range(d + 1)], dtype=int)


def polynomial_features(x: Any, u: Any, powers: Any) -> np.ndarray:
    """Library matrix ``(n, p)``: column ``j`` is ``x**powers[j, 0] * u**powers[j, 1]``.

    Computed as pysindy does, the product of the selected input columns left to right
    (``x·x·u`` rather than ``x**2 * u``), so the values are bit-identical to pysindy's.
    ``x`` and ``u`` are scalars or 1-D arrays of the same length (a scalar pair gives one row).
    """
    xu = np.stack(np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(u, dtype=float)), axis=-1)
    xu = np.atleast_2d(xu)
    if xu.ndim != 2:
        raise ValueError(f"x, u: expected scalars or 1-D arrays, got shape {xu.shape[:-1]}")
    powers = np.asarray(powers, dtype=int).reshape(-1, 2)
    out = np.empty((xu.shape[0], powers.shape[0]))
    for j, (px, pu) in enumerate(powers):
        combo = (0,) * int(px) + (1,) * int(pu)
        out[:, j] = xu[:, combo].prod(-1)
    return out


# ------------------------------------------------------------------------- the solver
def ridge_solve(gram: np.ndarray, rhs: np.ndarray, alpha: float) -> np.ndarray:
    """scikit-learn's ridge_regression (solver "cholesky", "svd" fallback) from the normal equations."""
    a = gram + alpha * np.eye(gram.shape[0])
    try:
        # scipy's solve(assume_a="pos") is LAPACK posv: a Cholesky factor, then two triangular
        # solves. numpy's gufuncs do the same with a tenth of the call overhead at these sizes.
        low = np.linalg.cholesky(a)
        return np.linalg.solve(low.T, np.linalg.solve(low, rhs))
    except np.linalg.LinAlgError:
        lam, v = np.linalg.eigh(gram)
        s = np.sqrt(np.clip(lam, 0.0, None))
        keep = s > _SVD_CUT
        d = np.zeros_like(s)
        d[keep] = 1.0 / (s[keep] ** 2 + alpha)
        return v @ (d * (v.T @ rhs))


def lstsq_solve(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Minimum-norm least squares with lstsq's cut ``s > 1e-6 s_max`` (i.e. ``λ > 1e-12 λ_max``)."""
    lam, v = np.linalg.eigh(gram)
    top = lam[-1] if lam.size else 0.0
    if top <= 0.0:
        return np.zeros_like(rhs)
    keep = lam > (LSTSQ_COND**2) * top
    return v[:, keep] @ ((v[:, keep].T @ rhs) / lam[keep])


def ind_inflection(err_descending: np.ndarray) -> int:
    """pysindy.optimizers.ssr.ind_inflection."""
    if np.any(err_descending == 0):
        return int(np.argmin(err_descending))
    return int(np.argmax(err_descending[:-1] / err_descending[1:])) + 1


def ssr_normal(
    gram: Any,
    rhs: Any,
    yy: float,
    n_samples: int,
    *,
    alpha: float = 1e-6,
    normalize_columns: bool = True,
    criteria: str = "coefficient_value",
    max_iter: int = 20,
    kappa: float | None = None,
    unbias: bool = True,
    pysindy_history_alias: bool = True,
    factor: Any = None,
) -> np.ndarray:
    """``pysindy.SSR(...).fit(Θ, y).coef_`` for one target, from ``Θᵀ Θ``, ``Θᵀ y``, ``yᵀ y``, ``n``.

    Parameters mean what they mean in ``pysindy.SSR`` (module docstring for the exact steps and
    where rounding can change a discrete decision). ``pysindy_history_alias`` reproduces pysindy's
    return of the sparsest iterate when its elbow selects the full model (step 4); set it False
    for the algorithm as published. ``factor``, optional, is the ``(p+1, p+1)`` upper-triangular
    ``R`` of a QR factorisation of ``[Θ, y]`` (:attr:`NormalEquations.factor`); with it the
    residuals are ``‖R_Θ w − z‖² + ρ²`` (no cancellation), ``cond(Θ)`` is that of ``R_Θ``, and the
    unbias step is ``lstsq(R_S, z, cond=1e-6)``, exactly pysindy's ``lstsq(X_S, y)`` up to an
    orthogonal factor: accurate to ``ε cond(X_S)`` instead of ``ε cond(X_S)²``. ``n_samples`` is
    only validated (the primal ridge solve is used even when ``n < p``, where scikit-learn solves
    the dual). Returns the coefficients ``(p,)`` in the units of Θ.
    """
    gram = np.array(gram, dtype=float)
    rhs = np.array(rhs, dtype=float).reshape(-1)
    p = rhs.shape[0]
    if gram.shape != (p, p):
        raise ValueError(f"gram: expected shape ({p}, {p}) to match rhs, got {gram.shape}")
    if n_samples < 1 or p < 1:
        raise ValueError(f"need at least one sample and one feature, got n={n_samples}, p={p}")
    if alpha < 0:
        raise ValueError("alpha cannot be negative")
    if max_iter <= 0:
        raise ValueError("max_iter must be positive")
    if criteria not in ("coefficient_value", "model_residual"):
        raise ValueError(f"criteria: expected 'coefficient_value' or 'model_residual', got {criteria!r}")
    yy = float(yy)

    if factor is not None:
        factor = np.array(factor, dtype=float)
        if factor.shape != (p + 1, p + 1):
            raise ValueError(f"factor: expected the ({p + 1}, {p + 1}) R of [Θ, y], got {factor.shape}")
        r_theta, z, rho2 = factor[:p, :p], factor[:p, p], factor[p, p] ** 2

    if normalize_columns:
        norms = np.sqrt(np.diag(gram))
        gram = gram / np.outer(norms, norms)
        rhs = rhs / norms
        if factor is not None:
            r_theta = r_theta / norms

    if kappa is not None:
        if factor is not None:
            cond = np.linalg.cond(r_theta)
        else:
            lam = np.linalg.eigvalsh(gram)
            cond = np.sqrt(lam[-1] / lam[0]) if lam[0] > 0 else np.inf
        l0_penalty = kappa * cond
    else:
        l0_penalty = 0.0

    def ridge(active: np.ndarray) -> np.ndarray:
        return ridge_solve(gram[np.ix_(active, active)], rhs[active], alpha)

    def sub_rss(active: np.ndarray, w: np.ndarray) -> float:
        if factor is not None:
            res = r_theta[:, active] @ w - z
            return float(res @ res) + rho2
        return yy - 2.0 * float(w @ rhs[active]) + float(w @ gram[np.ix_(active, active)] @ w)

    def rss(w: np.ndarray) -> float:
        return max(sub_rss(np.arange(p), w), 0.0)

    def err(w: np.ndarray) -> float:
        return rss(w) + l0_penalty * np.count_nonzero(w)

    coef = ridge(np.arange(p))
    inds = np.ones(p, dtype=bool)
    history, errors = [coef.copy()], [err(coef)]
    for _ in range(max_iter):
        if criteria == "coefficient_value":
            nonzero = np.flatnonzero(coef)
            drop = nonzero[np.argmin(np.abs(coef[nonzero]))]
            coef[drop] = 0.0
            inds[drop] = False
            if inds.any():
                coef[inds] = ridge(np.flatnonzero(inds))
        elif inds.sum() >= 2:
            active = np.flatnonzero(inds)
            trial = np.empty(active.size)
            for i in range(active.size):
                rest = np.delete(active, i)
                trial[i] = sub_rss(rest, ridge(rest))
            drop = active[np.argmin(trial)]
            coef[drop] = 0.0
            inds[drop] = False
            coef[inds] = ridge(np.flatnonzero(inds))
        history.append(coef.copy())
        errors.append(err(coef))
        if inds.sum() <= 1:
            break
    if pysindy_history_alias:  # pysindy's history_[0] is the working array: the last iterate
        history[0] = coef.copy()
    errors_arr = np.asarray(errors)
    if kappa is not None:
        best = int(np.argmin(errors_arr))
    else:
        best = len(errors_arr) - 1 - ind_inflection(errors_arr[::-1])
    coef = history[best]

    if unbias:
        support = np.abs(coef) > SUPPORT_TOL
        coef = np.zeros(p)
        if support.any():
            idx = np.flatnonzero(support)
            if factor is not None:
                coef[idx] = np.linalg.lstsq(r_theta[:, idx], z, rcond=LSTSQ_COND)[0]
            else:
                coef[idx] = lstsq_solve(gram[np.ix_(idx, idx)], rhs[idx])
    if normalize_columns:
        coef = coef / norms
    return coef


# ------------------------------------------------------------------------- streaming sums
def _givens_add_row(r: np.ndarray, v: np.ndarray) -> None:
    """Fold the row ``v`` into the upper-triangular ``r`` in place (QR of ``[r; v]``), O(p²)."""
    for j in range(v.shape[0]):
        b = v[j]
        if b == 0.0:
            continue
        a = r[j, j]
        h = math.hypot(a, b)
        c, s = a / h, b / h
        rj = r[j, j:].copy()
        r[j, j:] = c * rj + s * v[j:]
        v[j:] = c * v[j:] - s * rj


class NormalEquations:
    """Running sums ``Θᵀ Θ``, ``Θᵀ y``, ``yᵀ y`` and ``n``, updated in O(p²) per sample.

    ``update`` adds one sample, ``update_many`` a block, ``remove`` takes one out (sliding
    windows). Samples with NaN in the library row or the target are skipped, as pysindy drops
    them. ``coefficients(**kw)`` runs :func:`ssr_normal` on the current sums.

    With ``factor=True`` (default) the upper-triangular ``R`` of ``[Θ, y] = Q R`` is kept too,
    updated by Givens rotations in O(p²) per sample. It is passed to :func:`ssr_normal` and makes
    the unbias step (the returned coefficients) as accurate as pysindy's lstsq, ``ε cond(X_S)``
    instead of ``ε cond(X_S)²``; that matters for degree ≥ 3 libraries on narrow data. Removing a
    sample cannot be done stably on ``R``: ``remove`` drops the factor and later fits use the sums.
    """

    __slots__ = ("factor", "gram", "n", "rhs", "yy")

    def __init__(self, n_features: int, *, factor: bool = True) -> None:
        if isinstance(n_features, bool) or not isinstance(n_features, int | np.integer) or n_features < 1:
            raise ValueError(f"n_features: expected a positive integer, got {n_features!r}")
        p = int(n_features)
        self.gram = np.zeros((p, p))
        self.rhs = np.zeros(p)
        self.yy = 0.0
        self.n = 0
        self.factor: np.ndarray | None = np.zeros((p + 1, p + 1)) if factor else None

    def _row(self, theta_row: Any, y: float) -> tuple[np.ndarray, float] | None:
        theta = np.asarray(theta_row, dtype=float).reshape(-1)
        if theta.shape[0] != self.rhs.shape[0]:
            raise ValueError(f"theta_row: expected {self.rhs.shape[0]} features, got {theta.shape[0]}")
        y = float(y)
        if np.isnan(y) or np.isnan(theta).any():
            return None
        return theta, y

    def update(self, theta_row: Any, y: float) -> None:
        """Add one sample: one library row ``(p,)`` and its target."""
        row = self._row(theta_row, y)
        if row is None:
            return
        theta, y = row
        self.gram += np.outer(theta, theta)
        self.rhs += theta * y
        self.yy += y * y
        self.n += 1
        if self.factor is not None:
            _givens_add_row(self.factor, np.append(theta, y))

    def remove(self, theta_row: Any, y: float) -> None:
        """Take out a sample added before (rounding of the sums accumulates; drops the factor)."""
        row = self._row(theta_row, y)
        if row is None:
            return
        if self.n == 0:
            raise ValueError("remove: no samples to remove")
        theta, y = row
        self.gram -= np.outer(theta, theta)
        self.rhs -= theta * y
        self.yy -= y * y
        self.n -= 1
        self.factor = None

    def update_many(self, theta: Any, y: Any) -> None:
        """Add a block of samples ``(m, p)``, ``(m,)`` at once."""
        theta = np.asarray(theta, dtype=float).reshape(-1, self.rhs.shape[0])
        y = np.asarray(y, dtype=float).reshape(-1)
        if y.shape[0] != theta.shape[0]:
            raise ValueError(f"theta, y: {theta.shape[0]} rows but {y.shape[0]} targets")
        good = ~(np.isnan(theta).any(axis=1) | np.isnan(y))
        theta, y = theta[good], y[good]
        self.gram += theta.T @ theta
        self.rhs += theta.T @ y
        self.yy += float(y @ y)
        self.n += int(theta.shape[0])
        if self.factor is not None and theta.shape[0]:
            stacked = np.vstack([self.factor, np.column_stack([theta, y])])
            r = np.linalg.qr(stacked, mode="r")
            self.factor = np.zeros_like(self.factor)
            self.factor[: r.shape[0]] = r

    def coefficients(self, **ssr_kwargs: Any) -> np.ndarray:
        """SSR coefficients ``(p,)`` of the samples so far (keywords of :func:`ssr_normal`)."""
        if self.n == 0:
            raise ValueError("coefficients: no samples yet")
        ssr_kwargs.setdefault("factor", self.factor)
        return ssr_normal(self.gram, self.rhs, self.yy, self.n, **ssr_kwargs)
