"""pysindy's SSR for many targets at once (the online drift: one target per axis).

:func:`ssr_normal_many` runs :func:`psychic._ssr.ssr_normal` on a batch of normal equations:
libraries of up to six terms (degree <= 2 in ``(x, u)``) in Python floats, where LAPACK's call
overhead would dominate (a scalar Cholesky; every delicate decision is left to the numpy
routines of :mod:`psychic._ssr`), larger ones batched through LAPACK with inactive terms masked.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._ssr import LSTSQ_COND, SUPPORT_TOL, ind_inflection, lstsq_solve, ridge_solve, ssr_normal

__all__ = ["ssr_normal_many"]


# ------------------------------------------------------------------- many targets at once
def _ridge_masked(gram: np.ndarray, rhs: np.ndarray, active: np.ndarray, alpha: float) -> np.ndarray:
    """Ridge solves for a batch (m, p, p) on each row's active set; inactive coefficients are 0.

    The inactive rows and columns are replaced by the identity (right-hand side 0), so the
    system is block diagonal and its active block is exactly the sub-problem. Batches whose
    Cholesky fails fall back to :func:`ridge_solve` one by one (scikit-learn's SVD path).
    """
    m, p = rhs.shape
    mask = active[:, :, None] & active[:, None, :]
    eye = np.eye(p)
    a = np.where(mask, gram + alpha * eye, eye)
    b = np.where(active, rhs, 0.0)
    try:
        low = np.linalg.cholesky(a)
        y = np.linalg.solve(low, b[..., None])
        return np.linalg.solve(np.swapaxes(low, 1, 2), y)[..., 0]
    except np.linalg.LinAlgError:
        out = np.zeros((m, p))
        for i in range(m):
            idx = np.flatnonzero(active[i])
            if idx.size:
                out[i, idx] = ridge_solve(gram[i][np.ix_(idx, idx)], rhs[i, idx], alpha)
        return out


def ssr_normal_many(
    gram: Any,
    rhs: Any,
    yy: Any,
    n_samples: Any,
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
    """:func:`ssr_normal` for ``m`` independent targets at once: ``gram`` (m, p, p), ``rhs`` (m, p).

    The same algorithm batched over the targets (one LAPACK call per SSR iteration for all of
    them), for the default ``criteria="coefficient_value"`` without ``kappa`` or a QR factor;
    other options run :func:`ssr_normal` per target. Returns (m, p). Agrees with
    :func:`ssr_normal` per target to rounding (tests/test_ssr.py).
    """
    gram = np.asarray(gram, dtype=float)
    rhs = np.asarray(rhs, dtype=float)
    m, p = rhs.shape
    yy = np.broadcast_to(np.asarray(yy, dtype=float), (m,))
    n = np.broadcast_to(np.asarray(n_samples), (m,))
    opts = {
        "alpha": alpha,
        "normalize_columns": normalize_columns,
        "criteria": criteria,
        "max_iter": max_iter,
    }
    if criteria != "coefficient_value" or kappa is not None or factor is not None or p == 1:
        fac = [None] * m if factor is None else factor
        return np.stack(
            [
                ssr_normal(gram[i], rhs[i], yy[i], int(n[i]), kappa=kappa, unbias=unbias,
                           pysindy_history_alias=pysindy_history_alias, factor=fac[i], **opts)
                for i in range(m)
            ]
        )  # fmt: skip
    if np.any(n < 1):
        raise ValueError("need at least one sample per target")
    if alpha < 0:
        raise ValueError("alpha cannot be negative")
    if max_iter <= 0:
        raise ValueError("max_iter must be positive")
    if p <= _SMALL_P and normalize_columns:
        yy_list = yy.tolist()
        out = np.empty((m, p))
        for i in range(m):
            out[i] = _ssr_small(
                gram[i], rhs[i], yy_list[i], alpha, max_iter, pysindy_history_alias, unbias, True
            )
        return out
    if normalize_columns:
        norms = np.sqrt(np.einsum("mii->mi", gram))
        gram = gram / (norms[:, :, None] * norms[:, None, :])
        rhs = rhs / norms

    def rss(w: np.ndarray) -> np.ndarray:
        val = yy - 2.0 * np.einsum("mp,mp->m", w, rhs) + np.einsum("mp,mpq,mq->m", w, gram, w)
        return np.maximum(val, 0.0)

    inds = np.ones((m, p), dtype=bool)
    coef = _ridge_masked(gram, rhs, inds, alpha)
    history, errors = [coef.copy()], [rss(coef)]
    live = np.ones(m, dtype=bool)  # targets whose SSR loop has not stopped
    rows = np.arange(m)
    for _ in range(max_iter):
        if not live.any():
            break
        mag = np.where(coef != 0.0, np.abs(coef), np.inf)
        drop = np.argmin(mag, axis=1)
        step = live & np.isfinite(mag[rows, drop])
        coef = coef.copy()
        coef[rows[step], drop[step]] = 0.0
        inds[rows[step], drop[step]] = False
        refit = step & inds.any(axis=1)
        if refit.any():
            coef[refit] = _ridge_masked(gram[refit], rhs[refit], inds[refit], alpha)
        history.append(np.where(live[:, None], coef, history[-1]))
        errors.append(np.where(live, rss(coef), np.nan))
        live &= inds.sum(axis=1) > 1
    hist = np.stack(history)  # (steps, m, p)
    err = np.stack(errors)  # (steps, m): NaN after a target stopped
    out = np.empty((m, p))
    for i in range(m):
        e_i = err[:, i][~np.isnan(err[:, i])]
        h_i = hist[: e_i.size, i].copy()
        if pysindy_history_alias:
            h_i[0] = h_i[-1]
        best = e_i.size - 1 - ind_inflection(e_i[::-1])
        out[i] = h_i[best]
    if unbias:
        # lstsq_solve on each support at once: block diag(G_S, 0) has G_S's spectrum plus zeros,
        # which the cut drops, so the batch solves exactly the sub-problems.
        support = np.abs(out) > SUPPORT_TOL
        mask = support[:, :, None] & support[:, None, :]
        lam, v = np.linalg.eigh(np.where(mask, gram, 0.0))
        top = lam[:, -1:]
        keep = (lam > (LSTSQ_COND**2) * top) & (top > 0.0)
        proj = np.einsum("mpk,mp->mk", v, np.where(support, rhs, 0.0))
        scaled = np.divide(proj, lam, out=np.zeros_like(proj), where=keep)
        out = np.where(support, np.einsum("mpk,mk->mp", v, scaled), 0.0)
        # Near the cut, the batch's rounding could decide a direction differently: those
        # supports take the per-target solve.
        size = support.sum(axis=1)
        low = np.take_along_axis(lam, (p - size)[:, None].clip(0, p - 1), axis=1)[:, 0]
        edgy = (size > 0) & (low < 1e-6 * top[:, 0])
        for i in np.flatnonzero(edgy):
            idx = np.flatnonzero(support[i])
            out[i] = 0.0
            out[i, idx] = lstsq_solve(gram[i][np.ix_(idx, idx)], rhs[i, idx])
    if normalize_columns:
        out = out / norms
    return out


# --------------------------------------------------------------- small libraries, scalar
_SMALL_P = 6  # up to here the scalar path is faster than LAPACK calls (degree <= 2 in (x, u))


def _chol_solve(
    a: list[list[float]], b: list[float], pivots: list[float] | None = None
) -> list[float] | None:
    """Solve ``a w = b`` by Cholesky in Python floats; None when ``a`` is not positive definite.

    ``pivots``, if given, receives the squared pivots (the conditioning of the factorisation).
    """
    p = len(b)
    low = [[0.0] * p for _ in range(p)]
    for j in range(p):
        s = a[j][j]
        row_j = low[j]
        for k in range(j):
            s -= row_j[k] * row_j[k]
        if not s > 0.0:
            return None
        if pivots is not None:
            pivots.append(s)
        d = math.sqrt(s)
        row_j[j] = d
        for i in range(j + 1, p):
            row_i = low[i]
            t = a[i][j]
            for k in range(j):
                t -= row_i[k] * row_j[k]
            row_i[j] = t / d
    y = [0.0] * p
    for i in range(p):
        t = b[i]
        row_i = low[i]
        for k in range(i):
            t -= row_i[k] * y[k]
        y[i] = t / row_i[i]
    w = [0.0] * p
    for i in range(p - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, p):
            t -= low[k][i] * w[k]
        w[i] = t / low[i][i]
    return w


def _ssr_small(
    gram: np.ndarray, rhs: np.ndarray, yy: float, alpha: float, max_iter: int, alias: bool, unbias: bool,
    normalize: bool,
) -> list[float]:  # fmt: skip
    """:func:`ssr_normal` (``criteria="coefficient_value"``, no kappa, no factor) in Python floats.

    The same steps as :func:`ssr_normal`; the small solves are a scalar Cholesky, and whenever a
    decision there is delicate (a ridge matrix that is not numerically positive definite, or an
    unbias block with a pivot ratio below 1e-8) the numpy routine of :func:`ssr_normal` decides.
    """
    p = rhs.shape[0]
    if normalize:
        raw, rr = gram.tolist(), rhs.tolist()
        norms = [math.sqrt(raw[i][i]) for i in range(p)]
        g = [[raw[i][j] / (norms[i] * norms[j]) for j in range(p)] for i in range(p)]
        r = [rr[j] / norms[j] for j in range(p)]
    else:
        norms = [1.0] * p
        g, r = gram.tolist(), rhs.tolist()

    def ridge(active: list[int]) -> list[float]:
        a = [[g[i][j] + (alpha if i == j else 0.0) for j in active] for i in active]
        w = _chol_solve(a, [r[i] for i in active])
        if w is None:  # scikit-learn's SVD fallback, exactly as ssr_normal
            idx = np.asarray(active)
            return ridge_solve(np.asarray(g)[np.ix_(idx, idx)], np.asarray(r)[idx], alpha).tolist()
        return w

    def err(coef: list[float]) -> float:
        act = [i for i in range(p) if coef[i] != 0.0]
        val = yy
        for i in act:
            gi = g[i]
            val -= 2.0 * coef[i] * r[i]
            for j in act:
                val += coef[i] * gi[j] * coef[j]
        return max(val, 0.0)

    coef = ridge(list(range(p)))
    inds = [True] * p
    history, errors = [coef[:]], [err(coef)]
    for _ in range(max_iter):
        nonzero = [i for i in range(p) if coef[i] != 0.0]
        if not nonzero:  # every coefficient is already zero: further eliminations change nothing
            break
        drop = min(nonzero, key=lambda i: abs(coef[i]))
        coef[drop] = 0.0
        inds[drop] = False
        active = [i for i in range(p) if inds[i]]
        if active:
            for i, v in zip(active, ridge(active), strict=True):
                coef[i] = v
        history.append(coef[:])
        errors.append(err(coef))
        if len(active) <= 1:
            break
    if alias:
        history[0] = coef[:]
    rev = errors[::-1]
    if any(e == 0 for e in rev):
        k = min(range(len(rev)), key=lambda i: rev[i])
    else:
        k = max(range(len(rev) - 1), key=lambda i: rev[i] / rev[i + 1]) + 1
    coef = history[len(errors) - 1 - k]
    if unbias:
        support = [i for i in range(p) if abs(coef[i]) > SUPPORT_TOL]
        coef = [0.0] * p
        if support:
            a = [[g[i][j] for j in support] for i in support]
            pivots: list[float] = []
            w = _chol_solve(a, [r[i] for i in support], pivots)
            # Pivots far above lstsq's cut: the Cholesky solution is the pseudo-inverse's.
            if w is not None and min(pivots) > 1e-8 * max(a[i][i] for i in range(len(support))):
                sol = w
            else:
                idx = np.asarray(support)
                sol = lstsq_solve(np.asarray(g)[np.ix_(idx, idx)], np.asarray(r)[idx]).tolist()
            for i, v in zip(support, sol, strict=True):
                coef[i] = v
    return [c / n for c, n in zip(coef, norms, strict=True)]
