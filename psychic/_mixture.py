"""Maximum likelihood of the jump-diffusion increment law by EM (drift already removed).

Each residual is ``e_i = G_i + J_i`` with ``G_i ~ N(0, sigma2 * a_i)`` and, given ``k`` jumps
(``k ~ Poisson(lam * dt_i)``), ``J_i ~ N(0, k * jump_var)`` — eq 3 with the drift term taken out.
The latent (G, J, k) decomposition gives closed-form M-steps, so the likelihood never decreases.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import gammaln

from .density import poisson_cutoff


class MixtureFit(NamedTuple):
    diffusion: float  # sigma**2, m²/s
    jump_rate: float  # lambda, 1/s
    jump_var: float  # sigma_b**2, m²
    jumps: np.ndarray  # (n,) posterior mean jump count per step
    jump_prob: np.ndarray  # (n,) posterior probability of at least one jump
    jump_mean: np.ndarray  # (n,) posterior mean jump displacement E[J | e] (m)
    diffusion_part: np.ndarray  # (n,) E[G**2 | e] / a, per-step diffusion evidence (m²/s)
    jump_part: np.ndarray  # (n,) E[J**2 | e] (m²)
    converged: bool
    n_iter: int


def _k_max(lam_dt_max: float) -> int:
    """Largest jump count in the series (at least 1): :func:`psychic.density.poisson_cutoff`."""
    return max(poisson_cutoff(max(lam_dt_max, 1e-12)), 1)


def _posterior(e2, dt, a, sigma2, lam, jv, ks, log_fact):
    """Responsibilities over jump counts ``ks`` and the log-likelihood.

    ``sigma2``, ``lam`` and ``jv`` are scalars (one law for the record) or (n,) arrays (a law
    per step, the windowed EM).
    """
    A = sigma2 * a
    B = ks[None, :] * np.reshape(np.asarray(jv, dtype=float), (-1, 1))
    V = np.maximum(A[:, None] + B, 1e-300)
    mu = np.maximum(lam * dt, 1e-300)
    logw = ks[None, :] * np.log(mu)[:, None] - mu[:, None] - log_fact[None, :]
    logp = logw - 0.5 * (np.log(2 * np.pi * V) + e2[:, None] / V)
    m = logp.max(axis=1, keepdims=True)
    p = np.exp(logp - m)
    s = p.sum(axis=1, keepdims=True)
    ll = float(np.sum(m[:, 0] + np.log(s[:, 0])))
    return p / s, A, B, V, ll


def _e_step(e2, dt, a, sigma2, lam, jv, ks):
    """E-step: responsibilities g (n, K), E[G²|e, k], E[J²|e, k] and E[J|e, k] / e (n, K)."""
    g, A, B, V, _ = _posterior(e2, dt, a, sigma2, lam, jv, ks, gammaln(ks + 1.0))
    EG2 = A[:, None] * (1.0 - A[:, None] / V) + (A[:, None] / V) ** 2 * e2[:, None]
    EJ2 = B * (1.0 - B / V) + (B / V) ** 2 * e2[:, None]
    return g, EG2, EJ2, B / V


def no_jump_fit(e: np.ndarray, a: np.ndarray, *, floor: float = 1e-12) -> MixtureFit:
    """The pure-diffusion law (no jumps) in the same form as :func:`fit_jump_mixture`."""
    e2 = e**2
    zeros = np.zeros(e.shape[0])
    return MixtureFit(
        max(float(np.mean(e2 / a)), floor), 0.0, 0.0, zeros, zeros, zeros, e2 / a, zeros, True, 0
    )


def fit_jump_mixture(
    e: np.ndarray,
    dt: np.ndarray,
    a: np.ndarray,
    init: tuple[float, float, float],
    *,
    warm: bool = False,
    prior: tuple[float, float, float] | None = None,
    prior_weight: float = 0.0,
    min_jump_ratio: float = 4.0,
    max_jump_prob: float = 0.5,
    lrt_threshold: float = 9.21,
    max_iter: int = 200,
    tol: float = 1e-6,
    floor: float = 1e-12,
) -> MixtureFit:
    """EM for ``(sigma2, lam, jump_var)`` of one axis from residuals ``e`` over ``dt``.

    ``a_i`` scales the diffusion variance of residual i (its own step plus the noise of the
    drift estimate subtracted from it).

    Identifiability guards, which matter on short records: a jump must be larger than the
    noise of a step (``jump_var >= min_jump_ratio * sigma2 * median(a)``) and rare
    (``lam * dt <= max_jump_prob``), otherwise a two-Gaussian split of heavy-ish noise passes
    for thousands of tiny jumps; and jumps are kept only when the likelihood-ratio statistic
    against pure diffusion exceeds ``lrt_threshold`` (9.21: chi-square with 2 dof at 1 %).
    ``prior = (sigma2, lam, jump_var)`` with ``prior_weight`` seconds adds that much
    pseudo-data (MAP-EM), to shrink a short record toward a longer-record estimate.
    ``warm=True`` starts from ``init`` (a previous fit on similar residuals) instead of the
    robust start.
    """
    e2 = e**2
    n = e.shape[0]
    # A robust start: the moment estimate (``init``) is unreliable exactly where EM is needed
    # (few or non-Gaussian jumps), and a start with sigma2 at the floor never recovers.
    u = e / np.sqrt(a)
    warm = warm and init[0] > floor and init[1] > 0 and init[2] > 0
    robust_s2 = (1.482602218505602 * float(np.median(np.abs(u - np.median(u))))) ** 2
    sigma2 = max(robust_s2, floor) if robust_s2 > 0 else max(float(init[0]), floor)
    big = e2 > 16.0 * sigma2 * a  # beyond 4 robust standard deviations
    if warm:
        sigma2, lam, jv = (float(v) for v in init)
    elif big.sum() >= 1:
        lam = float(big.sum()) / float(dt.sum())
        jv = max(float(np.mean(e2[big] - sigma2 * a[big])), 16.0 * sigma2 * float(np.median(a)))
    else:
        lam = max(float(init[1]), 0.0)
        jv = max(float(init[2]), 0.0)
        if lam <= 0 or jv <= 0:
            lam, jv = 0.5, 16.0 * sigma2 * float(np.median(a))
    total_t = float(dt.sum())
    a_med = float(np.median(a))
    dt_mean = total_t / n
    pw = float(prior_weight) if prior is not None else 0.0
    p_s2, p_lam, p_jv = prior if prior is not None else (0.0, 0.0, 0.0)
    n_prior = pw / dt_mean  # pseudo-steps
    prev = np.array([sigma2, lam, jv])
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - it is reported
        ks = np.arange(_k_max(lam * float(dt.max())) + 1)
        g, EG2, EJ2, _ = _e_step(e2, dt, a, sigma2, lam, jv, ks)
        sigma2 = max(float((np.sum((g * EG2).sum(axis=1) / a) + n_prior * p_s2) / (n + n_prior)), floor)
        k_exp = float(np.sum(g * ks[None, :]))
        k_all = k_exp + p_lam * pw
        lam = min(k_all / (total_t + pw), max_jump_prob / dt_mean)
        jv = float((np.sum(g[:, 1:] * EJ2[:, 1:]) + p_lam * pw * p_jv) / k_all) if k_all > 1e-12 else 0.0
        jv = max(jv, min_jump_ratio * sigma2 * a_med)
        if lam * total_t < 0.5 or jv <= floor:
            lam, jv = 0.0, 0.0
            sigma2 = max(float(np.sum(e2 / a) / n), floor)
            break
        # Relative parameter change: invariant to the units of e (a log-likelihood is not).
        now = np.array([sigma2, lam, jv])
        if np.max(np.abs(now - prev) / np.maximum(np.abs(now), 1e-300)) <= tol:
            converged = True
            break
        prev = now
    if lam > 0.0 and lrt_threshold > 0 and prior is None:
        ks = np.arange(_k_max(lam * float(dt.max())) + 1)
        ll_mix = _posterior(e2, dt, a, sigma2, lam, jv, ks, gammaln(ks + 1.0))[4]
        s2_0 = max(float(np.sum(e2 / a) / n), floor)
        ll_0 = float(-0.5 * np.sum(np.log(2 * np.pi * s2_0 * a) + e2 / (s2_0 * a)))
        if 2.0 * (ll_mix - ll_0) < lrt_threshold:
            lam, jv, sigma2 = 0.0, 0.0, s2_0
    if lam == 0.0:
        zeros = np.zeros(n)
        return MixtureFit(sigma2, 0.0, 0.0, zeros, zeros, zeros, e2 / a, zeros, True, it)
    ks = np.arange(_k_max(lam * float(dt.max())) + 1)
    g, EG2, EJ2, shrink_j = _e_step(e2, dt, a, sigma2, lam, jv, ks)
    return MixtureFit(
        sigma2,
        lam,
        jv,
        jumps=(g * ks[None, :]).sum(axis=1),
        jump_prob=1.0 - g[:, 0],
        jump_mean=(g * shrink_j).sum(axis=1) * e,
        diffusion_part=(g * EG2).sum(axis=1) / a,
        jump_part=(g * EJ2).sum(axis=1),
        converged=converged,
        n_iter=it,
    )


def jump_posterior(
    e: np.ndarray, dt: np.ndarray, a: np.ndarray, sigma2: float, lam: float, jump_var: float
) -> np.ndarray:
    """Posterior probability that step i holds at least one jump, under the fitted law."""
    if lam <= 0 or jump_var <= 0:
        return np.zeros_like(e)
    ks = np.arange(_k_max(lam * float(dt.max())) + 1)
    g = _posterior(e**2, dt, a, sigma2, lam, jump_var, ks, gammaln(ks + 1.0))[0]
    return 1.0 - g[:, 0]


def fit_local_mixture(
    e: np.ndarray,
    dt: np.ndarray,
    a: np.ndarray,
    window: tuple[np.ndarray, np.ndarray],
    start: MixtureFit,
    *,
    shrink: float,
    pool_jump_var: bool,
    n_iter: int = 8,
    min_jump_ratio: float = 4.0,
    max_jump_prob: float = 0.5,
    floor: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Windowed EM: per-step (sigma2, lam, jump_var) from each step's window of posteriors.

    Each E-step uses the step's own local parameters, so a record whose diffusion or jump rate
    changes is not explained by one stationary law (which would mistake a noisier stretch for
    extra jumps). ``shrink`` is the weight of the whole-record sums, as a fraction of them.
    Returns local ``(sigma2, lam, jump_var, expected_jumps)``, each (n,).
    """
    from ._windows import window_sum

    lo, hi = window
    n = e.shape[0]
    e2 = e**2
    if start.jump_rate == 0.0:
        s2 = (window_sum(start.diffusion_part, lo, hi) + shrink * start.diffusion_part.sum()) / (
            window_sum(np.ones(n), lo, hi) + shrink * n
        )
        zeros = np.zeros(n)
        return np.maximum(s2, floor), zeros, zeros, zeros
    sigma2 = np.full(n, start.diffusion)
    lam = np.full(n, start.jump_rate)
    jv = np.full(n, start.jump_var)
    n_w = window_sum(np.ones(n), lo, hi) + shrink * n
    t_w = window_sum(dt, lo, hi) + shrink * float(dt.sum())
    a_med = float(np.median(a))
    counts = start.jumps
    for _ in range(n_iter):
        ks = np.arange(_k_max(float(np.max(lam * dt))) + 1)
        g, EG2, EJ2, _ = _e_step(e2, dt, a, sigma2, lam, jv, ks)
        dpart = (g * EG2).sum(axis=1) / a
        counts = (g * ks[None, :]).sum(axis=1)
        jpart = (g[:, 1:] * EJ2[:, 1:]).sum(axis=1)
        sigma2 = np.maximum((window_sum(dpart, lo, hi) + shrink * dpart.sum()) / n_w, floor)
        k_w = window_sum(counts, lo, hi) + shrink * counts.sum()
        lam = np.minimum(k_w / t_w, max_jump_prob / np.maximum(dt, 1e-300))
        if pool_jump_var:
            jv = np.full(n, jpart.sum() / max(counts.sum(), 1e-300))
        else:
            jv = (window_sum(jpart, lo, hi) + shrink * jpart.sum()) / np.maximum(k_w, 1e-300)
        jv = np.maximum(jv, min_jump_ratio * sigma2 * a_med)
    return sigma2, lam, np.where(lam > 0, jv, 0.0), counts
