"""Eq 3's per-step likelihood of the NLL baseline, its score and the per-goal maximisation.

The parameters of one goal are held unconstrained as rows ``u`` (5, D): ``theta`` (1/s),
``log sigma²``, ``log lambda``, ``mu_b / scale`` and ``log sigma_b²`` per axis; ``scale`` (D,)
is the jump-mean unit (m).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize
from scipy.special import gammaln

from ._mixture import fit_jump_mixture
from .density import n_terms

__all__ = [
    "LOG_MAX",
    "Steps",
    "diffusion_fit",
    "fit_goal",
    "initial_parameters",
    "m_step",
    "param_table",
    "step_scores",
    "unpack",
]

_LOG_2PI = float(np.log(2.0 * np.pi))
_THETA_GRID = np.geomspace(0.05, 20.0, 28)  # 1/s: the profile search for the starting drift rate
LOG_MAX = 30.0  # upper bound of the log-parameters: keeps line searches away from overflow
_MIN_RESP = 1e-10  # steps with a smaller responsibility are left out of a goal's M-step


class Steps(NamedTuple):
    """Consecutive samples: start ``xs`` (n, D), end ``xe`` (n, D), increment ``y``, ``dt`` (n,)."""

    xs: np.ndarray
    xe: np.ndarray
    y: np.ndarray
    dt: np.ndarray


def unpack(u: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, ...]:
    """Unconstrained rows (5, ...) -> theta, sigma², lambda, mu_b, sigma_b² (mu_b = u[3] scale)."""
    return u[0], np.exp(u[1]), np.exp(u[2]), u[3] * scale, np.exp(u[4])


def step_scores(
    y: np.ndarray, h: np.ndarray, dt: np.ndarray, u: np.ndarray, scale: np.ndarray, scores: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """Eq 3 log density per step and axis (m, D) and its gradient in ``u`` per step (5, m, D).

    ``y`` are the increments (m), ``h = (g - x) dt`` (m s), ``dt`` (m, 1) seconds. The jump
    count is summed up to the Poisson tail mass 1e-12 of the largest ``lambda dt``, like
    :func:`psychic.density.log_mixture`.
    """
    theta, s2, lam, mu_b, sb2 = unpack(u, scale)
    nj = lam * dt  # (m, D)
    nk = n_terms(float(nj.max()))
    ks = np.arange(nk, dtype=float).reshape(-1, 1, 1)
    r = (y - theta * h) - ks * mu_b  # (nk, m, D)
    var = s2 * dt + ks * sb2
    z = r / var
    comp = r * z
    comp += np.log(var)
    comp *= -0.5
    log_nj = np.log(nj)
    for k in range(1, nk):
        comp[k] += k * log_nj - gammaln(k + 1.0)
    top = comp.max(axis=0)
    comp -= top
    rho = np.exp(comp, out=comp)
    tot = rho.sum(axis=0)
    ll = top + np.log(tot) - nj - 0.5 * _LOG_2PI
    if not scores:
        return ll, None
    rho /= tot  # posterior of the jump count
    q = rho * (z * z - 1.0 / var)  # 2 d/d(var) of the log density, posterior-weighted
    a = rho * z  # d/d(mean)
    g = np.empty((5, *ll.shape))
    g[0] = a.sum(axis=0) * h
    g[1] = 0.5 * s2 * dt * q.sum(axis=0)
    g[2] = (rho * ks).sum(axis=0) - nj
    g[3] = (a * ks).sum(axis=0) * scale
    g[4] = 0.5 * sb2 * (q * ks).sum(axis=0)
    return ll, g


def diffusion_fit(
    y: np.ndarray, h: np.ndarray, dt: np.ndarray, w: np.ndarray, floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted MLE without jumps: theta (1/s), sigma² (m²/s) (D,) and the log-likelihood (D,)."""
    wd = w / dt[:, 0]
    shh = wd @ h**2
    theta = np.divide(wd @ (h * y), shh, out=np.zeros(y.shape[1]), where=shh > 0)
    r2 = (y - theta * h) ** 2
    s2 = np.maximum(wd @ r2 / w.sum(), floor)
    ll = -0.5 * (w @ (_LOG_2PI + np.log(s2 * dt)) + wd @ r2 / s2)
    return theta, s2, ll


def fit_goal(
    y: np.ndarray,
    h: np.ndarray,
    dt: np.ndarray,
    w: np.ndarray,
    start: np.ndarray,
    scale: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    max_fun: int,
) -> np.ndarray:
    """Maximise ``sum_i w_i sum_a log p(y_ia)`` (eq 3) over the unconstrained (5, D) parameters.

    L-BFGS-B runs on coordinates divided by the square root of the empirical Fisher diagonal at
    the start (the weighted mean squared per-step score), so that every coordinate has about
    unit curvature: the jump coordinates are otherwise ~``lambda dt`` times flatter than the
    diffusion ones, which costs L-BFGS many iterations.
    """
    shape = start.shape
    wsum = float(w.sum())
    _, g0 = step_scores(y, h, dt, start, scale)
    c = np.sqrt(np.einsum("pmd,m->pd", g0**2, w) / wsum)
    c = np.where(np.isfinite(c) & (c > 1e-8), c, 1.0)

    def objective(z: np.ndarray) -> tuple[float, np.ndarray]:
        ll, g = step_scores(y, h, dt, z.reshape(shape) / c, scale)
        return -float(w @ ll.sum(axis=1)) / wsum, -(np.einsum("pmd,m->pd", g, w) / c).ravel() / wsum

    lower, upper = bounds
    res = minimize(
        objective,
        (start * c).ravel(),
        jac=True,
        method="L-BFGS-B",
        bounds=list(zip((lower * c).ravel(), (upper * c).ravel(), strict=True)),
        options={"maxfun": max_fun, "ftol": 1e-12, "gtol": 1e-8},
    )
    return np.clip(res.x.reshape(shape) / c, lower, upper)


def param_table(u: np.ndarray, scale: np.ndarray, jumps: np.ndarray) -> dict[str, np.ndarray]:
    """(K, 5, D) unconstrained iterate -> the :class:`LinearOperator` parameter table, (K, D) each."""
    theta, s2, lam, mu_b, sb2 = unpack(u.transpose(1, 0, 2), scale)
    return {
        "theta": np.array(theta),
        "diffusion": np.array(s2),
        "jump_rate": np.where(jumps, lam, 0.0),
        "jump_var": np.where(jumps, sb2, 0.0),
        "jump_mean": np.where(jumps, mu_b, 0.0),
    }


def initial_parameters(
    s: Steps, goals: np.ndarray, lam_max: float, diffusion_floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pooled start of every goal: ``u`` (K, 5, D), the mu_b scale (D,) in metres, the
    jump flags (K, D) and the pooled diffusion sigma² (D,) in m²/s.

    A profile search over theta with each step assigned to the goal that explains it best
    (residuals capped at 5 robust standard deviations, so jumps weigh the same for every
    theta), a regression on the steps without an evident jump, then the jump law of the
    residuals by the mixture EM that :class:`psychic.KramersMoyal` uses.
    """
    n, d = s.y.shape
    h = (goals[None] - s.xs[:, None]) * s.dt[:, None, None]  # (n, K, D)
    sdt = np.sqrt(s.dt)[:, None]
    best = (np.inf, 1.0, np.zeros(n, dtype=int))
    for th in _THETA_GRID:
        e = (s.y[:, None] - th * h) / sdt[:, None]
        e_best = e[np.arange(n), (e**2).sum(axis=2).argmin(axis=1)]
        mad = np.median(np.abs(e_best - np.median(e_best, axis=0)), axis=0)
        sd = np.maximum(1.4826 * mad, np.sqrt(diffusion_floor))
        z2 = np.minimum((e / sd) ** 2, 25.0).sum(axis=2)
        score = float(z2.min(axis=1).sum() + 2.0 * n * np.log(sd).sum())
        if score < best[0]:
            best = (score, th, z2.argmin(axis=1))
    ha = h[np.arange(n), best[2]]  # (n, D)
    z = np.abs(s.y - best[1] * ha) / sdt
    clean = z <= 5.0 * 1.4826 * np.maximum(np.median(z, axis=0), 1e-300)
    theta = np.empty(d)
    s2 = np.empty(d)
    for a in range(d):
        rows = clean[:, a] if clean[:, a].sum() >= 3 else np.ones(n, dtype=bool)
        th_a, s2_a, _ = diffusion_fit(
            s.y[rows, a : a + 1], ha[rows, a : a + 1], s.dt[rows, None], np.ones(int(rows.sum())), 1e-300
        )
        theta[a], s2[a] = th_a[0], max(s2_a[0], diffusion_floor)
    e = s.y - theta * ha
    dt_med = float(np.median(s.dt))
    lam, sb2, mu_b = np.zeros(d), np.zeros(d), np.zeros(d)
    for a in range(d):
        f = fit_jump_mixture(
            e[:, a],
            s.dt,
            s.dt,
            (s2[a], 0.5, 16.0 * s2[a] * dt_med),
            max_iter=50,
            floor=diffusion_floor,
        )
        s2[a] = f.diffusion
        if f.jump_rate > 0:
            lam[a], sb2[a] = f.jump_rate, f.jump_var
            mu_b[a] = float(f.jump_mean.sum() / max(float(f.jumps.sum()), 1e-300))
    # Where the residuals showed no jumps, the jump fits start from a few rare, large ones.
    scale = np.sqrt(np.where(sb2 > 0, sb2, 16.0 * s2 * dt_med))
    lam0 = np.where(lam > 0, lam, min(0.1, 0.5 * lam_max))
    u1 = np.stack([theta, np.log(s2), np.log(lam0), mu_b / scale, np.log(scale**2)])
    u1 = np.clip(u1, -LOG_MAX, LOG_MAX)
    k = goals.shape[0]
    return np.broadcast_to(u1, (k, 5, d)).copy(), scale, np.broadcast_to(lam > 0, (k, d)).copy(), s2


def m_step(
    s: Steps,
    goals: np.ndarray,
    resp: np.ndarray,
    u: np.ndarray,
    scale: np.ndarray,
    jumps: np.ndarray,
    lam_max: float,
    jump_floor: np.ndarray,
    *,
    min_goal_steps: float,
    diffusion_floor: float,
    max_fun: int,
    lrt_threshold: float,
    min_jumps: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Responsibility-weighted MLE per goal, warm-started from ``u``; returns new ``u`` and jumps.

    ``jump_floor`` (D,) is the smallest identifiable jump variance sigma_b² (m²).
    """
    u, jumps = u.copy(), jumps.copy()
    d = s.y.shape[1]
    for k in range(goals.shape[0]):
        if resp[:, k].sum() < max(min_goal_steps, 1e-300):
            continue
        sel = resp[:, k] > _MIN_RESP
        w = resp[sel, k]
        y, dt = s.y[sel], s.dt[sel, None]
        h = (goals[k] - s.xs[sel]) * dt
        total_t = float(w @ dt[:, 0])  # seconds of data this goal explains
        # Bounds in the unconstrained coordinates (theta, log sigma², log lambda, mu_b, log sigma_b²).
        free, full = np.full(d, np.inf), lambda v: np.full(d, v)
        lo = np.stack(
            [
                -free,
                full(np.log(diffusion_floor)),
                full(np.log(1e-3 / total_t)),
                -free,
                np.log(jump_floor),
            ]
        )
        hi = np.stack([free, full(LOG_MAX), full(np.log(lam_max)), free, full(LOG_MAX)])
        v = fit_goal(y, h, dt, w, np.clip(u[k], lo, hi), scale, (lo, hi), max_fun)
        ll_jump = w @ step_scores(y, h, dt, v, scale, scores=False)[0]
        theta0, s20, ll_diff = diffusion_fit(y, h, dt, w, diffusion_floor)
        keep = (2.0 * (ll_jump - ll_diff) > lrt_threshold) & (np.exp(v[2]) * total_t >= min_jumps)
        # Axes without identifiable jumps take the exact diffusion-only MLE; their jump law
        # stays in u as the warm start of the next M-step.
        u[k] = v
        u[k, 0] = np.where(keep, v[0], theta0)
        u[k, 1] = np.where(keep, v[1], np.log(s20))
        jumps[k] = keep
    return u, jumps
