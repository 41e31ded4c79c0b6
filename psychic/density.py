"""The jump-diffusion transition density (paper eq 3), its mode, and sampling.

Per axis, with drift ``mu``, diffusion ``sigma**2``, jump rate ``lam`` and Gaussian jumps
``N(mu_b, sigma_b**2)``, and the drift held over the horizon ``tau`` (eq 3):

    p(x_t | x_s) = sum_k Pois(k; lam tau) N(x_t; x_s + mu tau + k mu_b, sigma**2 tau + k sigma_b**2)

Everything here works on the generic *Gaussian-mixture-in-k* form
``sum_k Pois(k; n_jumps) N(x; mean + k jump_mean, var + k jump_var)``, which also carries the
propagated form of :mod:`psychic.operator` (mean and variance integrated along the drift, jumps
attenuated). Evaluation is in log space (log-sum-exp); the series runs at least to the smallest
``k`` whose Poisson tail mass is below ``tail`` (1e-12), and on while a term still adds more than
``tail`` relative to the sum at any evaluated point (the far tails need more jumps).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammaln, pdtrc

__all__ = ["log_mixture", "mixture_mode", "n_terms", "poisson_cutoff", "sample_mixture"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def poisson_cutoff(n_jumps_max: float, tail: float = 1e-12) -> int:
    """The smallest jump count ``K`` with ``P(k > K) < tail`` for a Poisson mean ``n_jumps_max``.

    The one truncation rule of every Poisson series here (the densities and the jump EM).
    """
    if not n_jumps_max > 0:
        return 0
    k = 0
    while pdtrc(k, n_jumps_max) >= tail and k < 10_000:
        k += 1
    return k


def n_terms(n_jumps_max: float, tail: float = 1e-12) -> int:
    """Number of series terms ``K + 1`` (:func:`poisson_cutoff`)."""
    return poisson_cutoff(n_jumps_max, tail) + 1


def _log_poisson(k: int, n_jumps: np.ndarray, log_nj: np.ndarray) -> np.ndarray:
    """log Pois(k; n_jumps), with n_jumps = 0 giving 0 for k = 0 and -inf otherwise."""
    if k == 0:
        return -n_jumps
    return np.where(n_jumps > 0, k * log_nj - n_jumps - gammaln(k + 1.0), -np.inf)


def log_mixture(
    x: np.ndarray,
    mean: np.ndarray,
    var: np.ndarray,
    n_jumps: np.ndarray,
    jump_mean: np.ndarray,
    jump_var: np.ndarray,
    *,
    tail: float = 1e-12,
) -> np.ndarray:
    """``log sum_k Pois(k; n_jumps) N(x; mean + k jump_mean, var + k jump_var)``, elementwise.

    All arguments broadcast together; ``var`` must be positive. Returns the broadcast shape.
    """
    x, mean, var, n_jumps, jump_mean, jump_var = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (x, mean, var, n_jumps, jump_mean, jump_var))
    )
    n_max = float(np.max(n_jumps)) if n_jumps.size else 0.0
    k_min = n_terms(n_max, tail)
    log_nj = np.log(np.where(n_jumps > 0, n_jumps, 1.0))
    log_tail = float(np.log(tail)) - 2.0
    acc = np.full(x.shape, -np.inf)
    k = 0
    # Beyond the prior's tail, keep adding terms while any is still significant where it is
    # evaluated: far from the mean, many jumps explain a point better than few, so a cut by
    # prior mass alone would be wrong in the tails (and depend on the rest of the batch).
    while True:
        v = var + k * jump_var
        m = mean + k * jump_mean
        term = _log_poisson(k, n_jumps, log_nj) - 0.5 * (_LOG_2PI + np.log(v) + (x - m) ** 2 / v)
        acc = np.logaddexp(acc, term)
        k += 1
        if k >= k_min:
            with np.errstate(invalid="ignore"):
                significant = np.any(term - acc > log_tail)
            if not significant or k >= 10_000 or not np.any(n_jumps > 0):
                break
    return acc


def _mixture_derivatives(x, mean, var, n_jumps, jump_mean, jump_var, k_terms):
    """First and second derivative of the mixture's log density in x (for Newton steps)."""
    logs, d1, d2 = [], [], []
    log_nj = np.log(np.where(n_jumps > 0, n_jumps, 1.0))
    for k in range(k_terms):
        log_w = _log_poisson(k, n_jumps, log_nj)
        v = var + k * jump_var
        r = (x - (mean + k * jump_mean)) / v
        logs.append(log_w - 0.5 * (_LOG_2PI + np.log(v)) - 0.5 * r * (x - (mean + k * jump_mean)))
        d1.append(-r)
        d2.append(r**2 - 1.0 / v)
    logs = np.stack(logs)
    w = np.exp(logs - logs.max(axis=0))
    w /= w.sum(axis=0)
    g1 = (w * np.stack(d1)).sum(axis=0)
    g2 = (w * np.stack(d2)).sum(axis=0) - g1**2
    return g1, g2


def mixture_mode(
    mean: np.ndarray,
    var: np.ndarray,
    n_jumps: np.ndarray,
    jump_mean: np.ndarray,
    jump_var: np.ndarray,
    *,
    tail: float = 1e-12,
    grid: int = 257,
) -> np.ndarray:
    """The mode (MAP point) of the mixture, elementwise.

    With ``jump_mean == 0`` every component is centred on ``mean``, so the mode is ``mean``.
    Otherwise the mixture can be skewed or bimodal: a grid over the components' span finds the
    highest basin and Newton steps on the log density polish it.
    """
    mean, var, n_jumps, jump_mean, jump_var = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (mean, var, n_jumps, jump_mean, jump_var))
    )
    if not np.any(jump_mean != 0):
        return mean.copy()
    k_terms = n_terms(float(np.max(n_jumps)), tail)
    span_hi = np.maximum(mean, mean + (k_terms - 1) * jump_mean)
    span_lo = np.minimum(mean, mean + (k_terms - 1) * jump_mean)
    sd = np.sqrt(var + (k_terms - 1) * jump_var)
    u = np.linspace(0.0, 1.0, grid).reshape((grid,) + (1,) * mean.ndim)
    xs = (span_lo - 3 * sd) + u * ((span_hi + 3 * sd) - (span_lo - 3 * sd))
    lp = log_mixture(xs, mean, var, n_jumps, jump_mean, jump_var, tail=tail)
    best = np.take_along_axis(xs, lp.argmax(axis=0)[None], axis=0)[0]
    step = (xs[1] - xs[0]) if grid > 1 else sd
    for _ in range(30):
        g1, g2 = _mixture_derivatives(best, mean, var, n_jumps, jump_mean, jump_var, k_terms)
        newton = np.where(g2 < 0, -g1 / np.where(g2 < 0, g2, -1.0), 0.0)
        newton = np.clip(newton, -step, step)  # stay in the grid cell's basin
        best = best + newton
        if np.all(np.abs(newton) < 1e-12 * (1.0 + np.abs(best))):
            break
    return best


def sample_mixture(
    rng: np.random.Generator,
    mean: np.ndarray,
    var: np.ndarray,
    n_jumps: np.ndarray,
    jump_mean: np.ndarray,
    jump_var: np.ndarray,
) -> np.ndarray:
    """One draw per element: ``k ~ Pois(n_jumps)``, then ``N(mean + k jump_mean, var + k jump_var)``."""
    mean, var, n_jumps, jump_mean, jump_var = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (mean, var, n_jumps, jump_mean, jump_var))
    )
    k = rng.poisson(np.maximum(n_jumps, 0.0))
    return mean + k * jump_mean + np.sqrt(var + k * jump_var) * rng.standard_normal(mean.shape)
