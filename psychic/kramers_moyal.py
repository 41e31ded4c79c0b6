"""Kramers–Moyal moments and jump-diffusion parameters (paper eq 4–9).

For increments ``d = x[i+1] - x[i]`` over ``dt``, ``d**n / dt`` are unbiased pointwise samples of
the *raw* conditional moments ``M^(n)`` (no division by n!). With a jump-diffusion of drift mu,
diffusion sigma**2, jump rate lambda and Gaussian jump size N(0, sigma_b**2), to leading order in dt

    M2 = sigma**2 + lambda sigma_b**2,   M4 = 3 lambda sigma_b**4,   M6 = 15 lambda sigma_b**6,

so (eq 8–9) ``sigma_b**2 = M6 / (5 M4)``, ``lambda = M4 / (3 sigma_b**4)``,
``sigma**2 = M2 - lambda sigma_b**2``.

Finite-dt correction
--------------------
At 20 Hz the drift leaks into the raw moments (``M2 += mu**2 dt``, ``M4 += 6 mu**2 M2 dt + ...``),
and during a fast reach that leakage dwarfs the noise. The correction removes it exactly in
expectation: each increment is detrended by the leave-one-out mean velocity of its neighbours
(``drift_window_s`` seconds), and the parameters are read off the *cumulants* of the residuals,
which for a drift held constant over the neighbourhood are exactly

    kappa2 = (sigma**2 + lambda sigma_b**2) w2,  kappa4 = 3 lambda sigma_b**4 w4,
    kappa6 = 15 lambda sigma_b**6 w6,            w_n = dt_i + dt_i**n / S_i**(n-1)

(``S_i`` the neighbours' total time; the ``dt_i**n`` term is the neighbour mean's own noise).
Central moments relate to cumulants by ``mu4 = k4 + 3 k2**2`` and
``mu6 = k6 + 15 k4 k2 + 15 k2**3`` (odd cumulants vanish for symmetric noise), which the
pooled sums invert without any O(dt) truncation. ``tests/test_kramers_moyal.py`` shows the
improvement against the raw eq 8–9 on fast reaching motion.

Short records
-------------
A window of a few seconds holds a handful of jumps, and M6/M4 from so few is noisy. Time-local
estimates therefore (i) pool the jump size with the whole-record estimate (``pool_jump_var``)
and (ii) shrink their sums toward the whole-record sums with a prior weight of ``shrinkage``
seconds. An excess-kurtosis gate (``kurtosis_z`` standard errors) reports no jumps
(``lambda = 0``) when the fourth cumulant is not distinguishable from zero, instead of a huge
lambda from a tiny noisy sigma_b.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._base import Estimator
from ._mixture import fit_jump_mixture, fit_local_mixture, no_jump_fit
from ._validation import as_choice, as_int, as_positive, check_fitted
from ._windows import window_bounds, window_sum
from .exceptions import ValidationError
from .jump_law import jump_parameters
from .trajectory import Trajectory, check_trajectory

__all__ = ["KMSummary", "KramersMoyal"]


class KMSummary(NamedTuple):
    """Whole-record Kramers–Moyal estimate, each field (D,).

    Units: m1 m/s, m2 m²/s, m4 m⁴/s, m6 m⁶/s, jump_var m², jump_rate 1/s, diffusion m²/s.
    """

    m1: np.ndarray
    m2: np.ndarray
    m4: np.ndarray
    m6: np.ndarray
    jump_var: np.ndarray
    jump_rate: np.ndarray
    diffusion: np.ndarray


class _Sums(NamedTuple):
    """Sufficient sums of detrended residuals and their cumulant weights."""

    e2: np.ndarray
    e4: np.ndarray
    e6: np.ndarray
    w2: np.ndarray
    w4: np.ndarray
    w6: np.ndarray
    w22: np.ndarray
    w42: np.ndarray
    w222: np.ndarray
    n: np.ndarray

    def __add__(self, other: _Sums) -> _Sums:  # type: ignore[override]
        return _Sums(*(a + b for a, b in zip(self, other, strict=True)))

    def scale(self, f: float) -> _Sums:
        return _Sums(*(a * f for a in self))


def _cumulants(s: _Sums) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-unit-time cumulants c2, c4, c6 and the excess-kurtosis z-score, from pooled sums."""
    w2, w4, w6, w22, w42, w222, n = s.w2, s.w4, s.w6, s.w22, s.w42, s.w222, s.n
    with np.errstate(divide="ignore", invalid="ignore"):
        c2 = np.where(w2 > 0, s.e2 / w2, 0.0)
        c4 = np.where(w4 > 0, (s.e4 - 3.0 * c2**2 * w22) / w4, 0.0)
        c6 = np.where(w6 > 0, (s.e6 - 15.0 * c4 * c2 * w42 - 15.0 * c2**3 * w222) / w6, 0.0)
        # Excess kurtosis of the per-step residual and its standard error under a Gaussian null.
        per_step_k2 = c2 * w2 / np.maximum(n, 1)
        per_step_k4 = c4 * w4 / np.maximum(n, 1)
        gamma = np.where(per_step_k2 > 0, per_step_k4 / np.maximum(per_step_k2, 1e-300) ** 2, 0.0)
        z = gamma / np.sqrt(24.0 / np.maximum(n, 1))
    return c2, c4, c6, z


class KramersMoyal(Estimator):
    """Time-local and whole-record Kramers–Moyal estimates of a trajectory (eq 4–9).

    Parameters
    ----------
    window_s : float
        Width of the time-local window in seconds.
    window_kind : {"centred", "causal"}
        Centred windows for offline analysis, causal (past-only) ones for online use.
    correction : bool
        Apply the finite-dt drift correction (module docstring). ``False`` gives the raw
        eq 8–9 on raw moments, as the paper writes them.
    jump_method : {"mixture", "moments"}
        ``"moments"`` reads the jump parameters off the residual cumulants (eq 8–9).
        ``"mixture"`` (default) starts there and refines them to the maximum-likelihood
        estimate of the residuals' Poisson–Gaussian law (eq 3 without the drift) by EM, which is
        far less noisy than the M6/M4 ratio; neighbours that hold jumps are then down-weighted
        in the drift estimate by their posterior (``n_clean`` rounds). Time-local values come
        from a windowed EM started from the whole-record fit: each step's posterior uses its
        own window's parameters, so a stretch with more diffusion is not mistaken for one with
        more jumps.
    drift_window_s : float
        Neighbourhood (seconds) whose leave-one-out mean velocity detrends each increment.
    shrinkage : float
        Prior weight (seconds of whole-record data) added to each local window.
    pool_jump_var : bool
        Use the whole-record jump variance for every local window.
    kurtosis_z : float
        ``"moments"``: report jumps only where the residual excess kurtosis exceeds this many
        standard errors (a Gaussian null), instead of a huge lambda from noise.
    n_clean : int
        ``"mixture"``: rounds of down-weighting jump steps in the drift estimate.
    diffusion_floor : float
        Lower bound on sigma**2 (m²/s).
    min_samples : int
        Shortest trajectory accepted.

    Attributes
    ----------
    t_ : (T-1,) end time of each step (s), the time stamp of the local estimates.
    m1_, m2_, m4_, m6_ : (T-1, D) raw windowed moments ``sum(d**n) / sum(dt)``.
    jump_var_, jump_rate_, diffusion_ : (T-1, D) time-local sigma_b² (m²), lambda (1/s),
        sigma² (m²/s).
    global_ : KMSummary, the whole-record estimate.
    residuals_ : (T-1, D) detrended increments (m).
    residual_scale_ : (T-1, D) the residuals' diffusion-only standard deviation (m).
    step_weight_ : (T-1, D) the residuals' diffusion variance per unit sigma² (s): the
        step's own dt plus the noise of the drift estimate subtracted from it.
    jump_count_ : (T-1, D) posterior expected jumps per step (``"mixture"``; else None).

    Notes
    -----
    The leave-one-out drift uses future neighbours whose own drift depends on this step's
    noise when the drift is mean-reverting (``theta (g - x)``); that inflates sigma² by about
    ``(1 + theta dt / 2)**2`` (+5 % at theta = 1/s, +13 % at 2.5/s, 20 Hz). A goal-aware fit
    (:mod:`psychic.sindy`) has no such term.
    """

    def __init__(
        self,
        window_s: float = 4.0,
        *,
        window_kind: str = "centred",
        correction: bool = True,
        jump_method: str = "mixture",
        drift_window_s: float = 0.4,
        shrinkage: float = 2.0,
        pool_jump_var: bool = True,
        kurtosis_z: float = 2.0,
        n_clean: int = 2,
        diffusion_floor: float = 1e-12,
        min_samples: int = 10,
    ) -> None:
        self.window_s = window_s
        self.window_kind = window_kind
        self.correction = correction
        self.jump_method = jump_method
        self.drift_window_s = drift_window_s
        self.shrinkage = shrinkage
        self.pool_jump_var = pool_jump_var
        self.kurtosis_z = kurtosis_z
        self.n_clean = n_clean
        self.diffusion_floor = diffusion_floor
        self.min_samples = min_samples

    def _check_params(self) -> None:
        as_positive("window_s", self.window_s)
        as_choice("window_kind", self.window_kind, ("centred", "causal"))
        as_choice("jump_method", self.jump_method, ("mixture", "moments"))
        as_positive("drift_window_s", self.drift_window_s)
        as_positive("shrinkage", self.shrinkage, allow_zero=True)
        as_positive("kurtosis_z", self.kurtosis_z, allow_zero=True)
        as_int("n_clean", self.n_clean, minimum=0)
        as_positive("diffusion_floor", self.diffusion_floor)
        as_int("min_samples", self.min_samples, minimum=4)
        for name in ("correction", "pool_jump_var"):
            if not isinstance(getattr(self, name), bool):
                raise ValidationError(f"{name}: expected True or False, got {getattr(self, name)!r}")

    def fit(self, traj: Trajectory) -> KramersMoyal:
        """Estimate moments and jump-diffusion parameters of ``traj``; returns ``self``."""
        self._check_params()
        traj = check_trajectory(traj, min_samples=self.min_samples)
        d = traj.increments
        dt = traj.dt
        te = traj.t[1:]
        n, dim = d.shape
        total = float(dt.sum())
        shrink = self.shrinkage / total

        a, b = window_bounds(te, self.window_s, self.window_kind, min_count=3)
        tw = window_sum(dt, a, b)[:, None]
        self.t_ = te
        raw_local = [window_sum(d**p, a, b) for p in (1, 2, 4, 6)]
        raw_whole = [np.sum(d**p, axis=0) for p in (1, 2, 4, 6)]
        self.m1_, self.m2_, self.m4_, self.m6_ = (s / tw for s in raw_local)
        raw = [s / total for s in raw_whole]
        self.jump_count_ = None

        if not self.correction:
            self.residuals_ = d - self.m1_ * dt[:, None]
            self.residual_scale_ = np.sqrt(np.maximum(self.m2_, 0) * dt[:, None])
            self.step_weight_ = np.broadcast_to(dt[:, None], d.shape).copy()
            jv_whole, lam_whole, dif_whole = jump_parameters(
                raw[1], raw[2], raw[3], floor=self.diffusion_floor
            )
            self.global_ = KMSummary(raw[0], raw[1], raw[2], raw[3], jv_whole, lam_whole, dif_whole)
            den = tw + shrink * total
            loc = [(raw_local[k] + shrink * raw_whole[k]) / den for k in (1, 2, 3)]
            self.jump_var_, self.jump_rate_, self.diffusion_ = jump_parameters(
                *loc, jump_var=jv_whole if self.pool_jump_var else None, floor=self.diffusion_floor
            )
            self.n_features_in_ = dim
            return self

        weights = np.ones_like(d)
        resid, sums = self._residual_sums(d, weights, dt, te)
        whole = _Sums(*(np.sum(s, axis=0) for s in sums))
        c2_whole, c4_whole, c6_whole, z_whole = _cumulants(whole)
        c4_whole = np.where(z_whole > self.kurtosis_z, c4_whole, 0.0)
        dt_mean = total / n
        guards = {"min_jump_var": 4.0 * c2_whole * dt_mean, "max_rate": 0.5 / dt_mean}
        jv_whole, lam_whole, dif_whole = jump_parameters(
            c2_whole, c4_whole, c6_whole, floor=self.diffusion_floor, **guards
        )

        if self.jump_method == "moments":
            local = _Sums(*(window_sum(s, a, b) for s in sums))
            if shrink > 0:
                local = local + whole.scale(shrink)
            c2, c4, c6, z = _cumulants(local)
            c4 = np.where(z > self.kurtosis_z, c4, 0.0)
            self.jump_var_, self.jump_rate_, self.diffusion_ = jump_parameters(
                c2,
                c4,
                c6,
                jump_var=jv_whole if self.pool_jump_var else None,
                floor=self.diffusion_floor,
                **guards,
            )
            self._finish(
                resid, sums, raw, KMSummary(raw[0], raw[1], raw[2], raw[3], jv_whole, lam_whole, dif_whole)
            )
            return self

        # Axes whose residuals show no significant excess kurtosis have no identifiable jumps:
        # the EM would only spend its iterations driving lambda to zero.
        jumpy = z_whole > self.kurtosis_z
        init = [(float(dif_whole[k]), float(lam_whole[k]), float(jv_whole[k])) for k in range(dim)]

        def fit_axes(resid: np.ndarray, w2: np.ndarray, warm: bool = False) -> list:
            out = []
            for k in range(dim):
                if jumpy[k]:
                    out.append(
                        fit_jump_mixture(
                            resid[:, k], dt, w2[:, k], init[k], warm=warm, floor=self.diffusion_floor
                        )
                    )
                else:
                    out.append(no_jump_fit(resid[:, k], w2[:, k], floor=self.diffusion_floor))
            return out

        fits = fit_axes(resid, sums.w2)
        for _ in range(self.n_clean):
            if all(f.jump_rate == 0.0 for f in fits):
                break  # nothing to keep out of the drift estimate
            init = [(f.diffusion, f.jump_rate, f.jump_var) for f in fits]
            weights = np.column_stack([1.0 - f.jump_prob for f in fits])
            resid, sums = self._residual_sums(d, weights, dt, te)
            fits = fit_axes(resid, sums.w2, warm=True)
        dif_whole = np.array([f.diffusion for f in fits])
        lam_whole = np.array([f.jump_rate for f in fits])
        jv_whole = np.array([f.jump_var for f in fits])

        # Time-local values: a windowed EM started from the whole-record fit.
        local = [
            fit_local_mixture(
                resid[:, k],
                dt,
                sums.w2[:, k],
                (a, b),
                fits[k],
                shrink=shrink,
                pool_jump_var=self.pool_jump_var,
                floor=self.diffusion_floor,
            )
            for k in range(dim)
        ]
        self.diffusion_ = np.column_stack([loc[0] for loc in local])
        self.jump_rate_ = np.column_stack([loc[1] for loc in local])
        self.jump_var_ = np.column_stack([loc[2] for loc in local])
        self.jump_var_ = np.where(self.jump_rate_ > 0, self.jump_var_, 0.0)
        self._finish(
            resid, sums, raw, KMSummary(raw[0], raw[1], raw[2], raw[3], jv_whole, lam_whole, dif_whole)
        )
        self.jump_count_ = np.column_stack([loc[3] for loc in local])
        return self

    def _finish(self, resid: np.ndarray, sums: _Sums, raw: list, summary: KMSummary) -> None:
        self.residuals_ = resid
        self.step_weight_ = sums.w2
        self.residual_scale_ = np.sqrt(self.diffusion_ * sums.w2)
        self.global_ = summary
        self.n_features_in_ = resid.shape[1]

    def _residual_sums(
        self, d: np.ndarray, weights: np.ndarray, dt: np.ndarray, te: np.ndarray
    ) -> tuple[np.ndarray, _Sums]:
        """Leave-one-out detrended residuals and the cumulant weights w_n of each step and axis.

        Each step's drift is the weighted mean velocity of its neighbours, ``weights`` (n, D)
        being the probability that a neighbour holds no jump, so a jump does not leak into its
        neighbours' residuals. With ``r_i = dt_i sum_j w_j**2 dt_j / (sum_j w_j dt_j)**2`` the
        drift estimate's own noise, ``w2 = dt (1 + r)`` exactly and ``w4, w6 = dt (1 + r**3),
        dt (1 + r**5)`` (exact for equal weights; those terms are O(r**3) anyway).
        """
        a, b = window_bounds(te, self.drift_window_s, self.window_kind, min_count=2, exclude_self=True)
        # A floor keeps every neighbourhood estimable when all of it looks like jumps.
        w = np.maximum(weights, 1e-3)
        wd = w * d
        wt = w * dt[:, None]
        wwt = w**2 * dt[:, None]

        def nb(v: np.ndarray, lo: np.ndarray, hi: np.ndarray, centred: bool) -> np.ndarray:
            s = window_sum(v, lo, hi)
            return s - v if centred else s

        centred = self.window_kind == "centred"
        nb_d, nb_t, nb_tt = nb(wd, a, b, centred), nb(wt, a, b, centred), nb(wwt, a, b, centred)
        # The first causal step has no past: detrend it with the next steps instead.
        empty = nb_t[:, 0] <= 0
        if np.any(empty):
            a2, b2 = window_bounds(te, self.drift_window_s, "centred", min_count=2, exclude_self=True)
            nb_d[empty] = nb(wd, a2, b2, True)[empty]
            nb_t[empty] = nb(wt, a2, b2, True)[empty]
            nb_tt[empty] = nb(wwt, a2, b2, True)[empty]
        dtc = dt[:, None]
        resid = d - dtc * nb_d / nb_t
        r = dtc * nb_tt / nb_t**2
        w2 = dtc * (1.0 + r)
        w4 = dtc * (1.0 + r**3)
        w6 = dtc * (1.0 + r**5)
        sums = _Sums(resid**2, resid**4, resid**6, w2, w4, w6, w2**2, w4 * w2, w2**3, np.ones_like(resid))
        return resid, sums

    # ------------------------------------------------------------ convenience
    def summary(self) -> KMSummary:
        check_fitted(self, "global_")
        return self.global_
