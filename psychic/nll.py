"""The NLL baseline: per-goal maximum likelihood of eq 3 and EM over the known goals.

Per goal ``g_k`` and axis, each step ``x_i -> x_{i+1}`` over ``dt_i`` seconds has the density of
eq 3 with the drift ``mu = theta (g_k - x_i)`` held over the step (the ``"paper"`` transition of
:mod:`psychic.operator`)::

    p_k(x_{i+1} | x_i) = sum_n Pois(n; lam dt_i)
                         N(x_{i+1}; x_i + theta (g_k - x_i) dt_i + n mu_b, sigma² dt_i + n sigma_b²)

with five parameters per goal and axis: theta (1/s), sigma² (m²/s), lambda (1/s), mu_b (m) and
sigma_b² (m²). Which goal drives a step is latent: the record is a mixture over the K known goals
with weights pi_k, and EM alternates

- E-step: responsibilities ``r_ik ∝ pi_k prod_a p_k(x_{i+1,a} | x_{i,a})``;
- M-step: per goal, the responsibility-weighted maximum likelihood of the five parameters of
  every axis (L-BFGS-B with the analytic gradient, warm-started from the previous iterate, on
  the unconstrained ``theta, log sigma², log lambda, mu_b, log sigma_b²``), and
  ``pi_k = mean_i r_ik``.

Jumps are kept on an axis only when they earn their three extra parameters: a likelihood-ratio
test against pure diffusion (closed-form weighted least squares) decides, so data without jumps
get ``lambda = sigma_b² = mu_b = 0`` exactly rather than a tiny, meaningless jump law.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import minimize
from scipy.special import gammaln
from threadpoolctl import threadpool_limits

from ._mixture import fit_jump_mixture
from ._persist import read_model, require, write_model
from ._validation import as_array, as_fraction, as_int, as_positive, check_fitted
from .density import log_mixture, n_terms
from .exceptions import InsufficientDataError, ModelFileError, SolverError, ValidationError
from .linear import PARAM_NAMES, JumpDiffusionParams, LinearOperator
from .operator import OperatorModel, Terms
from .trajectory import Trajectory, check_trajectory, nearest_goal_index

__all__ = ["NLLOperator"]

_LOG_2PI = float(np.log(2.0 * np.pi))
_THETA_GRID = np.geomspace(0.05, 20.0, 28)  # 1/s: the profile search for the starting drift rate
_LOG_MAX = 30.0  # upper bound of the log-parameters: keeps line searches away from overflow
_MIN_RESP = 1e-10  # steps with a smaller responsibility are left out of a goal's M-step


class _Steps(NamedTuple):
    """Consecutive samples: start ``xs`` (n, D), end ``xe`` (n, D), increment ``y``, ``dt`` (n,)."""

    xs: np.ndarray
    xe: np.ndarray
    y: np.ndarray
    dt: np.ndarray


def _unpack(u: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, ...]:
    """Unconstrained rows (5, ...) -> theta, sigma², lambda, mu_b, sigma_b² (mu_b = u[3] scale)."""
    return u[0], np.exp(u[1]), np.exp(u[2]), u[3] * scale, np.exp(u[4])


def _step_scores(
    y: np.ndarray, h: np.ndarray, dt: np.ndarray, u: np.ndarray, scale: np.ndarray, scores: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """Eq 3 log density per step and axis (m, D) and its gradient in ``u`` per step (5, m, D).

    ``y`` are the increments (m), ``h = (g - x) dt`` (m s), ``dt`` (m, 1) seconds. The jump
    count is summed up to the Poisson tail mass 1e-12 of the largest ``lambda dt``, like
    :func:`psychic.density.log_mixture`.
    """
    theta, s2, lam, mu_b, sb2 = _unpack(u, scale)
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


def _diffusion_fit(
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


def _fit_goal(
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
    _, g0 = _step_scores(y, h, dt, start, scale)
    c = np.sqrt(np.einsum("pmd,m->pd", g0**2, w) / wsum)
    c = np.where(np.isfinite(c) & (c > 1e-8), c, 1.0)

    def objective(z: np.ndarray) -> tuple[float, np.ndarray]:
        ll, g = _step_scores(y, h, dt, z.reshape(shape) / c, scale)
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


class NLLOperator(OperatorModel):
    """The paper's NLL baseline: eq 3 fitted by maximum likelihood per known goal, EM over goals.

    A fitted model holds a :class:`LinearOperator` (``model_``: ``mu = theta (g - x)`` with
    per-goal parameters; a row's goal input selects the parameters of the nearest known goal)
    and evaluates through it, so it has the whole operator-model protocol: ``drift``,
    ``diffusion``, ``jump_rate``, ``jump_var``, ``jump_mean`` (x, g (n, D) -> (n, D)), ``logpdf``,
    ``predict`` (MAP), ``rollout``, ``to_casadi``, ``equations`` and ``save`` / ``load``.

    Parameters
    ----------
    max_iter : int
        Cap on EM iterations.
    tol : float
        EM stops when the log-likelihood changes by less than ``tol`` nats per step and no
        parameter changes by more than ``sqrt(tol)`` (log-parameters absolutely, theta and mu_b
        relative to their scale).
    lrt_threshold : float
        Jumps are kept on an axis when twice the weighted log-likelihood gain over pure diffusion
        exceeds this (11.34: chi-square with 3 degrees of freedom at 1 %).
    max_jump_prob : float in (0, 1)
        Upper bound on ``lambda dt``: more frequent "jumps" are not distinguishable from diffusion.
    min_jump_ratio : float
        Lower bound on sigma_b² in units of one step's diffusion variance (pooled sigma² times the
        median dt): smaller "jumps" only reshape the noise and are not identifiable (sigma_b -> 0
        is the degenerate fit of a fixed-size shift mu_b).
    min_jumps : float
        Jumps are also dropped on an axis whose fit expects fewer than this many in the goal's
        data (lambda times its responsibility-weighted duration): three parameters need at least
        three jumps, and a single step that another goal explains better can otherwise pass the
        likelihood-ratio test as a "jump".
    min_goal_steps : float
        A goal whose total responsibility is below this many steps keeps its previous (initially
        the pooled) parameters: too few steps to estimate five parameters per axis.
    diffusion_floor : float
        Lower bound on sigma² (m²/s).
    max_fun : int
        Cap on likelihood evaluations per goal and M-step.
    min_samples : int
        Shortest trajectory accepted.
    warm_start : bool
        Refitting a fitted model (same goals and axes) starts the EM from its parameters, mixing
        weights and jump flags instead of the pooled profile search: the online baseline's
        refits on a growing record (:class:`psychic.OnlineInference`).

    Attributes
    ----------
    goals_ : (K, D) known goals (m).
    params_ : dict of (K, D) arrays ``theta`` (1/s), ``diffusion`` sigma² (m²/s), ``jump_rate``
        lambda (1/s), ``jump_var`` sigma_b² (m²), ``jump_mean`` mu_b (m).
    model_ : the fitted law as a :class:`LinearOperator`.
    posterior_ : (T-1, K) per-step goal posteriors (the responsibilities of the last E-step).
    goal_index_ : (T-1,) the most probable goal of each step.
    weights_ : (K,) mixing weights pi_k.
    loglik_ : float, the mixture log-likelihood of all steps (nats).
    n_iter_ : int, EM iterations run.
    converged_ : bool, whether the EM met ``tol`` within ``max_iter``.
    n_features_in_ : int, the number of axes D.

    A loaded model has all of these except ``posterior_`` and ``goal_index_``, which belong to
    the training record; :meth:`goal_posterior` computes them for any record.
    """

    def __init__(
        self,
        *,
        max_iter: int = 100,
        tol: float = 1e-6,
        lrt_threshold: float = 11.34,
        max_jump_prob: float = 0.5,
        min_jump_ratio: float = 4.0,
        min_jumps: float = 3.0,
        min_goal_steps: float = 10.0,
        diffusion_floor: float = 1e-12,
        max_fun: int = 200,
        min_samples: int = 10,
        warm_start: bool = False,
    ) -> None:
        self.max_iter = max_iter
        self.tol = tol
        self.lrt_threshold = lrt_threshold
        self.max_jump_prob = max_jump_prob
        self.min_jump_ratio = min_jump_ratio
        self.min_jumps = min_jumps
        self.min_goal_steps = min_goal_steps
        self.diffusion_floor = diffusion_floor
        self.max_fun = max_fun
        self.min_samples = min_samples
        self.warm_start = warm_start

    def _check_params(self) -> None:
        as_int("max_iter", self.max_iter, minimum=1)
        as_positive("tol", self.tol)
        as_positive("lrt_threshold", self.lrt_threshold, allow_zero=True)
        as_fraction("max_jump_prob", self.max_jump_prob, open_low=True, open_high=True)
        as_positive("min_jump_ratio", self.min_jump_ratio, allow_zero=True)
        as_positive("min_jumps", self.min_jumps, allow_zero=True)
        as_positive("min_goal_steps", self.min_goal_steps, allow_zero=True)
        as_positive("diffusion_floor", self.diffusion_floor)
        as_int("max_fun", self.max_fun, minimum=1)
        as_int("min_samples", self.min_samples, minimum=4)

    # ---------------------------------------------------------------- fitting
    def fit(self, traj: Trajectory, goal_track: Any = None) -> NLLOperator:
        """Fit eq 3 per known goal by maximum likelihood; returns ``self``.

        Parameters
        ----------
        traj : Trajectory
            Hand positions (T, D) in metres at times (T,) in seconds; sampling may be irregular.
            Its ``goals`` (K, D) are the known goals.
        goal_track : (T, D), optional
            The goal to condition each step on (the operator-model protocol's goal track): each
            step is assigned to the known goal nearest its row, and the per-goal maximum
            likelihood runs on those fixed assignments. ``None`` (default): the goal of each
            step is latent and EM over the known goals estimates it (the paper's baseline).
        """
        self._check_params()
        traj = check_trajectory(traj, min_samples=self.min_samples)
        goals = self._check_goals(traj)
        resp = None
        if goal_track is not None:
            track = as_array("goal_track", goal_track, ndim=(1, 2))
            track = np.broadcast_to(track, traj.x.shape) if track.ndim == 1 else track
            if track.shape != traj.x.shape:
                raise ValidationError(
                    f"goal_track: expected shape {traj.x.shape} (one goal per sample), got {track.shape}"
                )
            resp = np.eye(goals.shape[0])[nearest_goal_index(track[:-1], goals)]
        # L-BFGS-B's BLAS calls are tiny (5 D parameters): threads only add start-up and contention.
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(traj, goals, resp)

    def _fit(self, traj: Trajectory, goals: np.ndarray, fixed: np.ndarray | None) -> NLLOperator:
        x = traj.x
        s = _Steps(x[:-1], x[1:], np.diff(x, axis=0), traj.dt)
        n = s.dt.shape[0]
        lam_max = self.max_jump_prob / float(s.dt.mean())
        warm = getattr(self, "_warm", None) if self.warm_start else None
        if (
            warm is not None
            and warm[0].shape == (goals.shape[0], 5, x.shape[1])
            and np.array_equal(warm[4], goals)
        ):
            u, scale, jumps, s2_ref, _, pi = (np.array(v, copy=True) for v in warm)
            u[:, 2] = np.minimum(u[:, 2], np.log(lam_max))
        else:
            u, scale, jumps, s2_ref = self._initial(s, goals, lam_max)
            pi = np.full(goals.shape[0], 1.0 / goals.shape[0])
        if fixed is not None:
            pi = np.maximum(fixed.mean(axis=0), 1e-300)
        jump_floor = np.maximum(self.min_jump_ratio * s2_ref * float(np.median(s.dt)), self.var_floor)
        u[:, 4] = np.maximum(u[:, 4], np.log(jump_floor))
        table = _table(u, scale, jumps)
        logp = self._log_joint(s, goals, table, pi)
        ll = float(np.logaddexp.reduce(logp, axis=1).sum())
        converged = False
        it = 0
        while it < self.max_iter and not converged:
            it += 1
            resp = np.exp(logp - np.logaddexp.reduce(logp, axis=1, keepdims=True)) if fixed is None else fixed
            u_new, jumps_new = self._m_step(s, goals, resp, u, scale, jumps, lam_max, jump_floor)
            pi = resp.mean(axis=0) if fixed is None else pi
            table = _table(u_new, scale, jumps_new)
            logp = self._log_joint(s, goals, table, pi)
            ll_new = float(np.logaddexp.reduce(logp, axis=1).sum())
            du = np.abs(u_new - u)
            du[:, 0] /= 1.0 + np.abs(u[:, 0])  # theta (1/s), relative
            du[:, 3] /= 1.0 + np.abs(u[:, 3])  # mu_b in units of its scale, relative
            du[:, 2:] *= jumps_new[:, None]  # the parked jump law of a jump-free axis does not count
            same = np.array_equal(jumps_new, jumps)
            converged = same and abs(ll_new - ll) <= self.tol * n and float(du.max()) <= np.sqrt(self.tol)
            u, jumps, ll = u_new, jumps_new, ll_new
        resp = np.exp(logp - np.logaddexp.reduce(logp, axis=1, keepdims=True)) if fixed is None else fixed
        if not (np.isfinite(ll) and all(np.all(np.isfinite(v)) for v in table.values())):
            raise SolverError(f"NLLOperator: the EM returned non-finite parameters or log-likelihood ({ll})")
        self._set_state(goals, table, pi)
        self._warm = (u, scale, jumps, s2_ref, goals, pi)
        self.posterior_ = resp
        self.goal_index_ = resp.argmax(axis=1)
        self.loglik_ = ll
        self.n_iter_ = it
        self.converged_ = bool(converged)
        return self

    @staticmethod
    def _check_goals(traj: Trajectory) -> np.ndarray:
        if traj.goals is None:
            raise ValidationError(
                "traj: NLLOperator needs the known goals (K, D) in metres; give the trajectory its goals "
                "(Trajectory(..., goals=...) or traj.with_goals(...))"
            )
        goals = as_array("goals", traj.goals, ndim=(1, 2))
        goals = goals.reshape(1, -1) if goals.ndim == 1 else goals
        d = traj.n_axes
        if goals.shape[1] != d or goals.shape[0] == 0:
            raise ValidationError(f"goals: expected shape (K, {d}) with K >= 1 goals, got {goals.shape}")
        same = np.all(goals[:, None] == goals[None], axis=2) & ~np.eye(goals.shape[0], dtype=bool)
        if np.any(same):
            i, j = np.argwhere(same)[0]
            raise ValidationError(f"goals: rows {i} and {j} coincide; the known goals must be distinct")
        if traj.n_samples - 1 < 5 * goals.shape[0]:
            raise InsufficientDataError(
                f"traj: {traj.n_samples - 1} steps cannot fit five parameters per axis for "
                f"{goals.shape[0]} goals; needs at least {5 * goals.shape[0] + 1} samples"
            )
        return goals.copy()

    def _initial(
        self, s: _Steps, goals: np.ndarray, lam_max: float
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
            sd = np.maximum(1.4826 * mad, np.sqrt(self.diffusion_floor))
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
            th_a, s2_a, _ = _diffusion_fit(
                s.y[rows, a : a + 1], ha[rows, a : a + 1], s.dt[rows, None], np.ones(int(rows.sum())), 1e-300
            )
            theta[a], s2[a] = th_a[0], max(s2_a[0], self.diffusion_floor)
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
                floor=self.diffusion_floor,
            )
            s2[a] = f.diffusion
            if f.jump_rate > 0:
                lam[a], sb2[a] = f.jump_rate, f.jump_var
                mu_b[a] = float(f.jump_mean.sum() / max(float(f.jumps.sum()), 1e-300))
        # Where the residuals showed no jumps, the jump fits start from a few rare, large ones.
        scale = np.sqrt(np.where(sb2 > 0, sb2, 16.0 * s2 * dt_med))
        lam0 = np.where(lam > 0, lam, min(0.1, 0.5 * lam_max))
        u1 = np.stack([theta, np.log(s2), np.log(lam0), mu_b / scale, np.log(scale**2)])
        u1 = np.clip(u1, -_LOG_MAX, _LOG_MAX)
        k = goals.shape[0]
        return np.broadcast_to(u1, (k, 5, d)).copy(), scale, np.broadcast_to(lam > 0, (k, d)).copy(), s2

    def _log_joint(
        self, s: _Steps, goals: np.ndarray, table: dict[str, np.ndarray], pi: np.ndarray
    ) -> np.ndarray:
        """``log pi_k + sum_a log p_k(x_{i+1,a} | x_{i,a})`` (n, K), exactly as ``logpdf`` computes it."""
        tau = s.dt[:, None, None]
        xs = s.xs[:, None]
        mean = xs + table["theta"][None] * (goals[None] - xs) * tau
        var = np.maximum(table["diffusion"][None] * tau, self.var_floor)
        lp = log_mixture(
            s.xe[:, None], mean, var, table["jump_rate"][None] * tau, table["jump_mean"], table["jump_var"]
        )
        return lp.sum(axis=2) + np.log(np.maximum(pi, 1e-300))

    def _m_step(
        self,
        s: _Steps,
        goals: np.ndarray,
        resp: np.ndarray,
        u: np.ndarray,
        scale: np.ndarray,
        jumps: np.ndarray,
        lam_max: float,
        jump_floor: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Responsibility-weighted MLE per goal, warm-started from ``u``; returns new ``u`` and jumps.

        ``jump_floor`` (D,) is the smallest identifiable jump variance sigma_b² (m²).
        """
        u, jumps = u.copy(), jumps.copy()
        d = s.y.shape[1]
        for k in range(goals.shape[0]):
            if resp[:, k].sum() < max(self.min_goal_steps, 1e-300):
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
                    full(np.log(self.diffusion_floor)),
                    full(np.log(1e-3 / total_t)),
                    -free,
                    np.log(jump_floor),
                ]
            )
            hi = np.stack([free, full(_LOG_MAX), full(np.log(lam_max)), free, full(_LOG_MAX)])
            v = _fit_goal(y, h, dt, w, np.clip(u[k], lo, hi), scale, (lo, hi), self.max_fun)
            ll_jump = w @ _step_scores(y, h, dt, v, scale, scores=False)[0]
            theta0, s20, ll_diff = _diffusion_fit(y, h, dt, w, self.diffusion_floor)
            keep = (2.0 * (ll_jump - ll_diff) > self.lrt_threshold) & (
                np.exp(v[2]) * total_t >= self.min_jumps
            )
            # Axes without identifiable jumps take the exact diffusion-only MLE; their jump law
            # stays in u as the warm start of the next M-step.
            u[k] = v
            u[k, 0] = np.where(keep, v[0], theta0)
            u[k, 1] = np.where(keep, v[1], np.log(s20))
            jumps[k] = keep
        return u, jumps

    # ---------------------------------------------------------------- state
    def _set_state(self, goals: np.ndarray, table: dict[str, np.ndarray], pi: np.ndarray) -> None:
        lin = LinearOperator(JumpDiffusionParams(**table), goals=goals)
        self.params_ = lin.table_  # validates shapes, signs and finiteness
        self.goals_ = lin.goals_
        self.model_ = lin
        self.n_features_in_ = lin.n_features_in_
        self.weights_ = np.asarray(pi, dtype=float).copy()

    def to_linear(self) -> LinearOperator:
        """The fitted model as a plain :class:`LinearOperator` (same parameters and goals)."""
        check_fitted(self, "model_")
        return LinearOperator(JumpDiffusionParams(**self.params_), goals=self.goals_)

    # ---------------------------------------------------------------- the terms (the fitted law's)
    linear_drift = True

    def _terms(self, x: np.ndarray, g: np.ndarray) -> Terms:
        check_fitted(self, "model_")
        return self.model_._terms(x, g)

    def _drift_slope(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        return self.model_._drift_slope(x, g)

    def _casadi_terms(self, x: Any, g: Any, p: Any) -> Terms:
        return self.model_._casadi_terms(x, g, p)

    def _check_casadi(self) -> None:
        check_fitted(self, "model_")

    def parameter_vector(self) -> np.ndarray:
        check_fitted(self, "model_")
        return self.model_.parameter_vector()

    def casadi_structure(self) -> tuple:
        check_fitted(self, "model_")
        return self.model_.casadi_structure()

    def goal_posterior(self, traj: Trajectory) -> np.ndarray:
        """Per-step goal posteriors (T-1, K) of ``traj`` under the fitted model (one E-step)."""
        return np.exp(self._mixture_logp(traj)[1])

    def score(self, traj: Trajectory) -> float:
        """Mean log-likelihood per step of ``traj`` (nats): eq 3 mixed over the goals by ``weights_``."""
        return float(self._mixture_logp(traj)[0].mean())

    def _mixture_logp(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        check_fitted(self, "params_")
        traj = check_trajectory(traj, min_samples=2)
        if traj.n_axes != self.n_features_in_:
            raise ValidationError(
                f"traj: expected {self.n_features_in_} axes like the fit, got {traj.n_axes}"
            )
        x = traj.x
        logp = self._log_joint(
            _Steps(x[:-1], x[1:], np.diff(x, axis=0), traj.dt), self.goals_, self.params_, self.weights_
        )
        total = np.logaddexp.reduce(logp, axis=1)
        return total, logp - total[:, None]

    def equations(self) -> list[str]:
        """Per goal and axis: ``dx = theta (g_x - x) dt + sqrt(sigma²) dW + N(mu_b, sigma_b²) dP``."""
        check_fitted(self, "model_")
        return self.model_.equations()

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted model as schema-versioned JSON (kind ``"nll"``); returns the path."""
        check_fitted(self, "params_")
        model = {
            **self.model_._model_dict(),
            "weights": self.weights_.tolist(),
            "loglik": self.loglik_,
            "n_iter": self.n_iter_,
            "converged": self.converged_,
            "hyperparameters": {
                k: v.item() if isinstance(v, np.generic) else v for k, v in self.get_params().items()
            },
        }
        return write_model(path, "nll", model)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> NLLOperator:
        """Read a model written by :meth:`save`; a bad file raises :class:`ModelFileError`."""
        _, model = read_model(path, ("nll",))
        source = Path(path).name
        hyper = require(model, "hyperparameters", source)
        try:
            if not isinstance(hyper, dict):
                raise ValidationError(f"hyperparameters: expected an object, got {type(hyper).__name__}")
            est = cls(**hyper)
            est._check_params()
            goals = as_array("goals", require(model, "goals", source), ndim=2)
            table = {n: as_array(n, require(model, n, source), shape=goals.shape) for n in PARAM_NAMES}
            weights = as_array("weights", require(model, "weights", source), shape=(goals.shape[0],))
            if np.any(weights < 0) or abs(float(weights.sum()) - 1.0) > 1e-9:
                raise ValidationError(f"weights: expected non-negative weights summing to 1, got {weights}")
            est._set_state(goals, table, weights)
            est.loglik_ = float(require(model, "loglik", source))
            est.n_iter_ = int(require(model, "n_iter", source))
            est.converged_ = bool(require(model, "converged", source))
        except ModelFileError:
            raise
        except (ValidationError, TypeError, ValueError) as exc:
            raise ModelFileError(f"{source}: invalid NLL model ({exc})") from None
        return est


def _table(u: np.ndarray, scale: np.ndarray, jumps: np.ndarray) -> dict[str, np.ndarray]:
    """(K, 5, D) unconstrained iterate -> the :class:`LinearOperator` parameter table, (K, D) each."""
    theta, s2, lam, mu_b, sb2 = _unpack(u.transpose(1, 0, 2), scale)
    return {
        "theta": np.array(theta),
        "diffusion": np.array(s2),
        "jump_rate": np.where(jumps, lam, 0.0),
        "jump_var": np.where(jumps, sb2, 0.0),
        "jump_mean": np.where(jumps, mu_b, 0.0),
    }
