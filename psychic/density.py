"""The jump-diffusion transition density (paper eq 3), its mode, and sampling.

Per axis, with drift ``mu``, diffusion ``sigma**2``, jump rate ``lam`` and Gaussian jumps
``N(mu_b, sigma_b**2)``, and the drift held over the horizon ``tau`` (eq 3):

    p(x_t | x_s) = sum_k Pois(k; lam tau) N(x_t; x_s + mu tau + k mu_b, sigma**2 tau + k sigma_b**2)

Everything here works on the generic *Gaussian-mixture-in-k* form
``sum_k Pois(k; n_jumps) N(x; mean + k jump_mean, var + k jump_var)``, which also carries the
propagated form of :mod:`psychic.operator` (mean and variance integrated along the drift, jumps
attenuated). Evaluation is in log space (log-sum-exp). The series covers the Poisson window
``[K_lo, K_hi]`` outside of which the prior mass is below ``tail`` (1e-12) on each side
(:func:`poisson_floor`, :func:`poisson_cutoff`), so a large expected jump count costs about
``14 sqrt(n_jumps)`` terms, not ``n_jumps``; beyond the window it runs on, point by point, while
a term still adds more than ``tail`` relative to the sum there (the far tails need more jumps;
past :data:`MAX_EXTRA_TERMS` more it raises :class:`~psychic.exceptions.SolverError` rather than
return a truncated value). Above :data:`NORMAL_LIMIT` expected jumps the mixture is replaced by
its normal limit ``N(mean + n mu_b, var + n (sigma_b² + mu_b²))`` (same mean and variance; its
skewness is below 1e-3 there).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.special import gammaln, ndtri, pdtr, pdtrc

from .exceptions import SolverError, ValidationError

__all__ = [
    "MAX_EXTRA_TERMS",
    "NORMAL_LIMIT",
    "log_mixture",
    "mixture_mode",
    "n_terms",
    "poisson_cutoff",
    "poisson_floor",
    "sample_mixture",
]

_LOG_2PI = float(np.log(2.0 * np.pi))
#: Expected jump counts above which the Poisson mixture is evaluated as its normal limit.
NORMAL_LIMIT = 1e6
#: Terms the series may add beyond the Poisson window for points far in the jump tail.
MAX_EXTRA_TERMS = 100_000


def _quantile_start(n: float, tail: float, sign: float) -> int:
    """Cornish-Fisher start for the Poisson quantile at ``tail`` (``sign`` +1 upper, -1 lower)."""
    z = -float(ndtri(tail))
    return max(0, math.floor(n + sign * z * math.sqrt(n) + (z * z - 1.0) / 6.0))


def poisson_cutoff(n_jumps_max: float, tail: float = 1e-12) -> int:
    """The smallest jump count ``K`` with ``P(k > K) < tail`` for a Poisson mean ``n_jumps_max``.

    The one truncation rule of every Poisson series here (the densities and the jump EM). Exact
    up to :data:`NORMAL_LIMIT` (a quantile start and a step or two); beyond it, the series is not
    summed and the Cornish-Fisher value is returned.
    """
    if not n_jumps_max > 0:
        return 0
    if not math.isfinite(n_jumps_max):
        raise SolverError(f"n_jumps: expected a finite expected jump count, got {n_jumps_max}")
    k = _quantile_start(n_jumps_max, tail, 1.0)
    if n_jumps_max > NORMAL_LIMIT:
        return k + 1
    k = max(k - 1, 0)
    while pdtrc(k, n_jumps_max) >= tail:
        k += 1
    while k > 0 and pdtrc(k - 1, n_jumps_max) < tail:
        k -= 1
    return k


def poisson_floor(n_jumps_min: float, tail: float = 1e-12) -> int:
    """The largest jump count ``K`` with ``P(k < K) < tail``: the series' lower end (0 for small means)."""
    if not n_jumps_min > 0:
        return 0
    k = _quantile_start(n_jumps_min, tail, -1.0)
    if n_jumps_min > NORMAL_LIMIT:
        return k
    while k > 0 and pdtr(k - 1, n_jumps_min) >= tail:
        k -= 1
    while pdtr(k, n_jumps_min) < tail:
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


def _window(n_jumps: np.ndarray, tail: float) -> tuple[int, int]:
    """The jump counts ``[K_lo, K_hi]`` every element's Poisson prior needs (mass < tail outside)."""
    if n_jumps.size == 0:
        return 0, 0
    k_hi = poisson_cutoff(float(np.max(n_jumps)), tail)
    k_lo = poisson_floor(float(np.min(n_jumps)), tail) if np.all(n_jumps > 0) else 0
    return k_lo, k_hi


def _normal_limit(x, mean, var, n_jumps, jump_mean, jump_var) -> np.ndarray:
    """log N(x; mean + n mu_b, var + n (sigma_b² + mu_b²)): the mixture's limit for many jumps."""
    with np.errstate(over="ignore", invalid="ignore"):
        m = mean + n_jumps * jump_mean
        v = var + n_jumps * (jump_var + jump_mean**2)
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(v))):
        raise SolverError(
            f"n_jumps: {float(np.max(n_jumps)):.3g} expected jumps make the transition's mean or "
            "variance overflow; use a shorter horizon or a smaller jump rate"
        )
    return -0.5 * (_LOG_2PI + np.log(v) + (x - m) ** 2 / v)


@functools.lru_cache(maxsize=4096)
def _log_factorial(k: int) -> float:
    """log k! (gammaln(k + 1)), kept per k: the series asks for the same few every call."""
    return gammaln(k + 1.0)


def _no_convergence(far: int, k: int) -> SolverError:
    tail = f"the Poisson series does not converge within {MAX_EXTRA_TERMS} terms beyond its window"
    return SolverError(f"x: {far} point(s) lie so far in the jump tail that {tail} (k = {k})")


def _series(x, mean, var, n_jumps, jump_mean, jump_var, tail: float, groups=None) -> np.ndarray:
    """The Poisson series over its window, extended point by point into the far tails (1-D arrays).

    ``groups`` (labels 0..G-1, one per point) gives each label's points the window of their own,
    the values of one call per label in one pass; None is one window for all.
    """
    positive = n_jumps > 0
    # log n_jumps, -inf where there are no jumps: k log_nj - n_jumps - log k! is then _log_poisson's
    # value for every k >= 1 without its np.where (-inf - 0 - log k! = -inf; where n_jumps is NaN
    # or -inf it is NaN instead of -inf, and a NaN term is -inf either way).
    log_nj = np.where(positive, np.log(np.where(positive, n_jumps, 1.0)), -np.inf)
    log_tail = float(np.log(tail)) - 2.0
    columns = (x, mean, var, n_jumps, log_nj, jump_mean, jump_var)

    def term(k: int, cols: tuple[np.ndarray, ...]) -> np.ndarray:
        xs, ms, vs, nj, lnj, jm, jv = cols
        v = vs + k * jv
        m = ms + k * jm
        log_p = -nj if k == 0 else k * lnj - nj - _log_factorial(k)
        out = log_p - 0.5 * (_LOG_2PI + np.log(v) + (xs - m) ** 2 / v)
        # A component pushed to infinity (k jump_mean or k jump_var overflowing) holds no density:
        # fmax turns its NaN into -inf and leaves every other value as it is.
        return np.fmax(out, -np.inf)

    if x.size == 0:
        return np.full(x.shape, -np.inf)
    if groups is None:
        windows = np.array([_window(n_jumps, tail)])
    else:
        windows = np.array([_window(n_jumps[groups == g], tail) for g in range(int(groups.max()) + 1)])
    lo_max, hi_max = (int(w) for w in windows.max(axis=0))
    hi_min = int(windows[:, 1].min())
    one = bool((windows == windows[0]).all())  # one window: no per-point bounds to carry
    lo, hi = (None, None) if one else (windows[groups, 0], windows[groups, 1])
    starts = {int(w) for w in windows[:, 0] if w > 0}  # where the lower tails' edge terms are
    acc = np.full(x.shape, -np.inf)
    # Each point adds the terms of its window (k_lo..k_hi), then runs on past k_hi while a term
    # still adds more than the tail relative to its sum (far from the mean, more jumps explain a
    # point better, so a cut by prior mass alone would be wrong in the tails), then likewise below
    # k_lo. Each point stops on its own, so a value depends neither on the batch nor on the groups:
    # the live points' columns are compacted as points stop. One errstate for both loops (not one
    # per term, which cost as much as two of the term's operations): overflow and invalid values
    # arise only inside term and in the tail tests.
    with np.errstate(over="ignore", invalid="ignore"):
        live, a, cols = np.arange(x.size), acc, columns
        lo_c, hi_c, pos_c = lo, hi, positive
        first = np.full(x.shape, -np.inf) if starts else None  # term at k_lo: the lower tail's edge
        k = int(windows[:, 0].min())
        while live.size:
            if k - hi_min > MAX_EXTRA_TERMS:
                raise _no_convergence(
                    live.size if one else int(np.count_nonzero(k - hi_c > MAX_EXTRA_TERMS)), k
                )
            t = term(k, cols)
            if k < lo_max and not one:  # points whose window starts later add nothing yet
                a = np.where(k < lo_c, a, np.logaddexp(a, t))
            else:
                a = np.logaddexp(a, t)
            if k in starts:
                at = np.ones(live.size, dtype=bool) if one else lo_c == k
                first[live[at]] = t[at]
            if k >= hi_min:  # some points are at or past the end of their window
                keep = t - a > log_tail
                if k <= hi_max:  # a window ends here or later: its points without jumps stop there
                    keep &= pos_c
                    if k < hi_max:
                        keep |= k < hi_c
                if not keep.all():
                    drop = ~keep
                    acc[live[drop]] = a[drop]
                    live, a, cols = live[keep], a[keep], tuple(c[keep] for c in cols)
                    if k <= hi_max:
                        pos_c = pos_c[keep]
                    if not one:
                        lo_c, hi_c = lo_c[keep], hi_c[keep]
                        hi_min = int(hi_c.min()) if hi_c.size else k  # the earliest live window's end
            k += 1
        if first is None:
            return acc
        live = np.flatnonzero(positive & (first - acc > log_tail))
        if not live.size:
            return acc
        a, cols = acc[live], tuple(c[live] for c in columns)
        lo_c = windows[0, 0] if one else lo[live]
        lo_top = int(np.max(lo_c))
        lo_min = int(np.min(lo_c))
        k = lo_top - 1
        while live.size and k >= 0:
            if lo_top - 1 - k >= MAX_EXTRA_TERMS:
                raise _no_convergence(
                    live.size if one else int(np.count_nonzero(lo_c - 1 - k >= MAX_EXTRA_TERMS)), k
                )
            t = term(k, cols)
            waiting = not one and k >= lo_min  # points whose lower tail starts further down
            a = np.where(k >= lo_c, a, np.logaddexp(a, t)) if waiting else np.logaddexp(a, t)
            keep = t - a > log_tail
            if waiting:
                keep |= k >= lo_c
            if not keep.all():
                drop = ~keep
                acc[live[drop]] = a[drop]
                live, a, cols = live[keep], a[keep], tuple(c[keep] for c in cols)
                if not one:
                    lo_c = lo_c[keep]
                    lo_top = int(lo_c.max(initial=0))
            k -= 1
        acc[live] = a
    return acc


def log_mixture(
    x: np.ndarray,
    mean: np.ndarray,
    var: np.ndarray,
    n_jumps: np.ndarray,
    jump_mean: np.ndarray,
    jump_var: np.ndarray,
    *,
    tail: float = 1e-12,
    groups: np.ndarray | None = None,
) -> np.ndarray:
    """``log sum_k Pois(k; n_jumps) N(x; mean + k jump_mean, var + k jump_var)``, elementwise.

    All arguments broadcast together; ``var`` must be positive. Returns the broadcast shape.
    Elements with more than :data:`NORMAL_LIMIT` expected jumps get the normal limit.

    The series' Poisson window is that of all the elements of the call, unless ``groups``
    (integer labels broadcasting to the same shape) is given: the elements of each label then
    get the window of their own, and the values are bit for bit those of one call per label,
    computed in one pass (e.g. the reachability set's horizons and steps).
    """
    args = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (x, mean, var, n_jumps, jump_mean, jump_var))
    )
    shape = args[0].shape
    flat = [a.ravel() for a in args]
    labels = None
    if groups is not None:
        try:
            labels = np.broadcast_to(np.asarray(groups), shape).ravel()
        except ValueError:
            raise ValidationError(
                f"groups: expected labels broadcasting to the shape {shape}, got {np.shape(groups)}"
            ) from None
    big = flat[3] > NORMAL_LIMIT
    if not big.any():
        return _series(*flat, tail, _compact(labels)).reshape(shape)
    out = np.empty(big.shape)
    out[big] = _normal_limit(*(a[big] for a in flat))
    small = ~big
    if small.any():
        kept = None if labels is None else labels[small]
        out[small] = _series(*(a[small] for a in flat), tail, _compact(kept))
    return out.reshape(shape)


def _compact(labels: np.ndarray | None) -> np.ndarray | None:
    """Labels as 0..G-1 (one window each), or None."""
    return None if labels is None else np.unique(labels, return_inverse=True)[1].reshape(-1)


def _mixture_derivatives(x, mean, var, n_jumps, jump_mean, jump_var, k_lo, k_hi):
    """First and second derivative of the mixture's log density in x (for Newton steps), summed
    over the window with running log-sum-exp weights (memory of one term, any window)."""
    log_nj = np.log(np.where(n_jumps > 0, n_jumps, 1.0))
    top = np.full(x.shape, -np.inf)
    s0, s1, s2 = np.zeros(x.shape), np.zeros(x.shape), np.zeros(x.shape)
    for k in range(k_lo, k_hi + 1):
        v = var + k * jump_var
        r = (x - (mean + k * jump_mean)) / v
        log_t = (
            _log_poisson(k, n_jumps, log_nj)
            - 0.5 * (_LOG_2PI + np.log(v))
            - 0.5 * r * (x - (mean + k * jump_mean))
        )
        new_top = np.maximum(top, log_t)
        with np.errstate(invalid="ignore"):
            scale = np.where(np.isfinite(top), np.exp(top - new_top), 0.0)
            w = np.where(np.isfinite(log_t), np.exp(log_t - new_top), 0.0)
        s0, s1, s2 = s0 * scale + w, s1 * scale - w * r, s2 * scale + w * (r**2 - 1.0 / v)
        top = new_top
    g1 = s1 / s0
    return g1, s2 / s0 - g1**2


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
    highest basin and Newton steps on the log density polish it. Above :data:`NORMAL_LIMIT`
    expected jumps the mode is the normal limit's mean.
    """
    mean, var, n_jumps, jump_mean, jump_var = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (mean, var, n_jumps, jump_mean, jump_var))
    )
    if not np.any(jump_mean != 0):
        return mean.copy()
    shape = mean.shape
    mean, var, n_jumps, jump_mean, jump_var = (a.ravel() for a in (mean, var, n_jumps, jump_mean, jump_var))
    out = mean + np.where(n_jumps > NORMAL_LIMIT, n_jumps, 0.0) * jump_mean
    small = n_jumps <= NORMAL_LIMIT
    if not small.any():
        return out.reshape(shape)
    mean, var, n_jumps, jump_mean, jump_var = (a[small] for a in (mean, var, n_jumps, jump_mean, jump_var))
    k_lo, k_hi = _window(n_jumps, tail)
    with np.errstate(over="ignore", invalid="ignore"):
        ends = (mean + k_lo * jump_mean, mean + k_hi * jump_mean)
        sd = np.sqrt(var + k_hi * jump_var)
        lo, hi = np.minimum(*ends) - 3 * sd, np.maximum(*ends) + 3 * sd
        width = hi - lo
    if not np.all(np.isfinite(width)):
        raise SolverError(
            "jump_mean: the jumps' mean or variance times the expected jump count overflows; the "
            "mixture has no finite mode to report"
        )
    u = np.linspace(0.0, 1.0, grid).reshape((grid,) + (1,) * mean.ndim)
    xs = lo + u * (hi - lo)
    lp = log_mixture(xs, mean, var, n_jumps, jump_mean, jump_var, tail=tail)
    best = np.take_along_axis(xs, lp.argmax(axis=0)[None], axis=0)[0]
    step = (xs[1] - xs[0]) if grid > 1 else sd
    for _ in range(30):
        g1, g2 = _mixture_derivatives(best, mean, var, n_jumps, jump_mean, jump_var, k_lo, k_hi)
        newton = np.where(g2 < 0, -g1 / np.where(g2 < 0, g2, -1.0), 0.0)
        newton = np.clip(newton, -step, step)  # stay in the grid cell's basin
        best = best + newton
        if np.all(np.abs(newton) < 1e-12 * (1.0 + np.abs(best))):
            break
    out[small] = best
    return out.reshape(shape)


def sample_mixture(
    rng: np.random.Generator,
    mean: np.ndarray,
    var: np.ndarray,
    n_jumps: np.ndarray,
    jump_mean: np.ndarray,
    jump_var: np.ndarray,
) -> np.ndarray:
    """One draw per element: ``k ~ Pois(n_jumps)``, then ``N(mean + k jump_mean, var + k jump_var)``
    (above :data:`NORMAL_LIMIT` expected jumps, a draw of the normal limit)."""
    mean, var, n_jumps, jump_mean, jump_var = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (mean, var, n_jumps, jump_mean, jump_var))
    )
    big = n_jumps > NORMAL_LIMIT
    k = rng.poisson(np.where(big, 0.0, np.maximum(n_jumps, 0.0)))
    m = mean + np.where(big, n_jumps, k) * jump_mean
    v = var + np.where(big, n_jumps * (jump_var + jump_mean**2), k * jump_var)
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(v))):
        raise SolverError("n_jumps: the expected jumps make the transition's mean or variance overflow")
    return m + np.sqrt(v) * rng.standard_normal(mean.shape)
