"""pysindy's SSR for one small library in Python floats: the online drift's per-sample refit.

:func:`ssr_small` is :func:`psychic._ssr.ssr_normal` (``criteria="coefficient_value"``, no
``kappa``, no QR factor) for libraries of up to :data:`SMALL_P` terms (degree <= 2 in ``(x, u)``),
where LAPACK's call overhead would dominate: the small solves are a scalar Cholesky, and every
delicate decision is left to the numpy routines of :mod:`psychic._ssr`.

:func:`ssr_small3` is the same for three terms (degree 1, ``1, x, u``, the online default) with
every loop written out: the same IEEE operations in the same order, so the same bits as
:func:`ssr_small`, at a fraction of the interpreter's work. It handles the common path only and
returns None wherever :func:`ssr_small` would take another branch (a ridge matrix that is not
numerically positive definite, a coefficient that is exactly zero, ``max_iter < 2``, an unbias
block near lstsq's cut); the caller then runs :func:`ssr_small`.
"""

from __future__ import annotations

import math

import numpy as np

from ._ssr import SUPPORT_TOL, lstsq_solve, ridge_solve

__all__ = ["SMALL_P", "chol_solve", "ssr_small", "ssr_small3", "ssr_small_fit"]

SMALL_P = 6  # up to here the scalar path is faster than LAPACK calls (degree <= 2 in (x, u))


def chol_solve(a: list[list[float]], b: list[float], pivots: list[float] | None = None) -> list[float] | None:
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


def ssr_small(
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
        w = chol_solve(a, [r[i] for i in active])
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
            w = chol_solve(a, [r[i] for i in support], pivots)
            # Pivots far above lstsq's cut: the Cholesky solution is the pseudo-inverse's.
            if w is not None and min(pivots) > 1e-8 * max(a[i][i] for i in range(len(support))):
                sol = w
            else:
                idx = np.asarray(support)
                sol = lstsq_solve(np.asarray(g)[np.ix_(idx, idx)], np.asarray(r)[idx]).tolist()
            for i, v in zip(support, sol, strict=True):
                coef[i] = v
    return [c / n for c, n in zip(coef, norms, strict=True)]


# --------------------------------------------------------------- three terms, written out
# The Cholesky solves of chol_solve for one, two and three unknowns, each operation as there
# (lower triangle of ``a`` read, pivots in order): (w..., smallest pivot), or None when a pivot
# is not positive.
def _chol1(a00: float, b0: float) -> tuple[float, float] | None:
    if not a00 > 0.0:
        return None
    d0 = math.sqrt(a00)
    return (b0 / d0) / d0, a00


def _chol2(a00: float, a10: float, a11: float, b0: float, b1: float) -> tuple[float, float, float] | None:
    if not a00 > 0.0:
        return None
    d0 = math.sqrt(a00)
    l10 = a10 / d0
    s1 = a11 - l10 * l10
    if not s1 > 0.0:
        return None
    d1 = math.sqrt(s1)
    y0 = b0 / d0
    y1 = (b1 - l10 * y0) / d1
    w1 = y1 / d1
    return (y0 - l10 * w1) / d0, w1, min(a00, s1)


def _chol3(
    a00: float, a10: float, a11: float, a20: float, a21: float, a22: float, b0: float, b1: float, b2: float
) -> tuple[float, float, float, float] | None:
    if not a00 > 0.0:
        return None
    d0 = math.sqrt(a00)
    l10 = a10 / d0
    l20 = a20 / d0
    s1 = a11 - l10 * l10
    if not s1 > 0.0:
        return None
    d1 = math.sqrt(s1)
    l21 = (a21 - l20 * l10) / d1
    s2 = a22 - l20 * l20 - l21 * l21
    if not s2 > 0.0:
        return None
    d2 = math.sqrt(s2)
    y0 = b0 / d0
    y1 = (b1 - l10 * y0) / d1
    y2 = (b2 - l20 * y0 - l21 * y1) / d2
    w2 = y2 / d2
    w1 = (y1 - l21 * w2) / d1
    return (y0 - l10 * w1 - l20 * w2) / d0, w1, w2, min(a00, s1, s2)


def ssr_small3(
    gram: list[list[float]], rhs: list[float], yy: float, alpha: float, max_iter: int, alias: bool,
    unbias: bool,
) -> list[float] | None:  # fmt: skip
    """:func:`ssr_small` with ``normalize=True`` for three terms, loops written out (module
    docstring): the same result bit for bit, or None off the common path."""
    if max_iter < 2:
        return None
    (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = gram
    n0, n1, n2 = math.sqrt(h00), math.sqrt(h11), math.sqrt(h22)
    g = (
        (h00 / (n0 * n0), h01 / (n0 * n1), h02 / (n0 * n2)),
        (h10 / (n1 * n0), h11 / (n1 * n1), h12 / (n1 * n2)),
        (h20 / (n2 * n0), h21 / (n2 * n1), h22 / (n2 * n2)),
    )
    r = (rhs[0] / n0, rhs[1] / n1, rhs[2] / n2)
    (g00, g01, g02), (g10, g11, g12), (g20, g21, g22) = g
    r0, r1, r2 = r
    # the full ridge fit (chol_solve of g + alpha I, its off-diagonal entries + 0.0 as there)
    full = _chol3(g00 + alpha, g10 + 0.0, g11 + alpha, g20 + 0.0, g21 + 0.0, g22 + alpha, r0, r1, r2)
    if full is None:
        return None
    c0, c1, c2, _ = full
    if c0 == 0.0 or c1 == 0.0 or c2 == 0.0:
        return None
    # the residuals as err's (its max(val, 0.0) written out: Python's max keeps val unless 0.0 > val)
    e0 = (
        yy - 2.0 * c0 * r0 + c0 * g00 * c0 + c0 * g01 * c1 + c0 * g02 * c2
        - 2.0 * c1 * r1 + c1 * g10 * c0 + c1 * g11 * c1 + c1 * g12 * c2
        - 2.0 * c2 * r2 + c2 * g20 * c0 + c2 * g21 * c1 + c2 * g22 * c2
    )  # fmt: skip
    e0 = 0.0 if 0.0 > e0 else e0
    # first elimination: the smallest |c| (the first on ties, as min), then the pair's ridge fit
    a0, a1, a2 = abs(c0), abs(c1), abs(c2)
    drop = 1 if a1 < a0 else 0
    if a2 < (a1 if drop else a0):
        drop = 2
    i, j = (1, 2) if drop == 0 else ((0, 2) if drop == 1 else (0, 1))
    pair = _chol2(g[i][i] + alpha, g[j][i] + 0.0, g[j][j] + alpha, r[i], r[j])
    if pair is None:
        return None
    ci, cj, _ = pair
    if ci == 0.0 or cj == 0.0:
        return None
    gi, gj = g[i], g[j]
    e1 = (
        yy - 2.0 * ci * r[i] + ci * gi[i] * ci + ci * gi[j] * cj - 2.0 * cj * r[j] + cj * gj[i] * ci
        + cj * gj[j] * cj
    )  # fmt: skip
    e1 = 0.0 if 0.0 > e1 else e1
    # second elimination: one term left, and the loop stops
    k = i if abs(cj) < abs(ci) else j
    single = _chol1(g[k][k] + alpha, r[k])
    if single is None or single[0] == 0.0:
        return None
    ck = single[0]
    e2 = yy - 2.0 * ck * r[k] + ck * g[k][k] * ck
    e2 = 0.0 if 0.0 > e2 else e2
    last = [0.0, 0.0, 0.0]
    last[k] = ck
    second = [0.0, 0.0, 0.0]
    second[i], second[j] = ci, cj
    first = last if alias else [c0, c1, c2]  # pysindy's history_[0] is its last iterate
    # ind_inflection on the errors from the sparsest model
    if e2 == 0 or e1 == 0 or e0 == 0:
        pick = 0 if not e1 < e2 else 1  # min over (e2, e1, e0): the first smallest
        if e0 < (e1 if pick else e2):
            pick = 2
    else:
        pick = 2 if e1 / e0 > e2 / e1 else 1
    coef = (last, second, first)[pick]
    if unbias:
        support = [m for m in range(3) if abs(coef[m]) > SUPPORT_TOL]
        coef = [0.0, 0.0, 0.0]
        sol: tuple[float, ...] | None = None
        if len(support) == 1:
            (m,) = support
            sol, top = _chol1(g[m][m], r[m]), g[m][m]
        elif len(support) == 2:
            m, q = support
            sol, top = _chol2(g[m][m], g[q][m], g[q][q], r[m], r[q]), max(g[m][m], g[q][q])
        elif support:
            sol, top = _chol3(g00, g10, g11, g20, g21, g22, r0, r1, r2), max(g00, g11, g22)
        if support:
            # pivots far above lstsq's cut (else lstsq decides): the Cholesky solution is the
            # pseudo-inverse's; sol ends with the smallest pivot
            if sol is None or not sol[-1] > 1e-8 * top:
                return None
            for m, v in zip(support, sol, strict=False):
                coef[m] = v
    return [coef[0] / n0, coef[1] / n1, coef[2] / n2]


def ssr_small_fit(
    gram: list[list[float]], rhs: list[float], yy: float, *, alpha: float, max_iter: int, alias: bool,
    unbias: bool,
) -> list[float]:  # fmt: skip
    """The normalised scalar SSR of one target given as Python floats (``gram`` (p, p) nested
    lists, ``rhs`` (p,)): :func:`ssr_small3` for three terms, :func:`ssr_small` otherwise or off
    its common path."""
    if len(rhs) == 3:
        out = ssr_small3(gram, rhs, yy, alpha, max_iter, alias, unbias)
        if out is not None:
            return out
    return ssr_small(np.array(gram), np.array(rhs), yy, alpha, max_iter, alias, unbias, True)
