"""pysindy's SSR for many targets at once (the online drift: one target per axis).

:func:`ssr_normal_many` runs :func:`psychic._ssr.ssr_normal` on a batch of normal equations:
libraries of up to six terms (degree <= 2 in ``(x, u)``) in Python floats, where LAPACK's call
overhead would dominate (:mod:`psychic._ssr_scalar`), larger ones batched through LAPACK with
inactive terms masked.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._ssr import LSTSQ_COND, SUPPORT_TOL, ind_inflection, lstsq_solve, ridge_solve, ssr_normal
from ._ssr_scalar import SMALL_P, ssr_small_fit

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
    if p <= SMALL_P and normalize_columns:
        scalar = {"alpha": alpha, "max_iter": max_iter, "alias": pysindy_history_alias, "unbias": unbias}
        rows = zip(gram.tolist(), rhs.tolist(), yy.tolist(), strict=True)
        return np.array([ssr_small_fit(g, r, y, **scalar) for g, r, y in rows]).reshape(m, p)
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
