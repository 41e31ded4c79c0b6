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

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ._persist import file_int, file_numbers, read_model, require, write_model
from ._validation import as_array, as_fraction, as_int, as_positive, check_fitted
from .density import log_mixture
from .exceptions import InsufficientDataError, ModelFileError, SolverError, ValidationError
from .linear import JumpDiffusionParams, LinearOperator
from .nll_likelihood import Steps, initial_parameters, m_step, param_table
from .operator import OperatorModel, Terms
from .trajectory import Trajectory, check_trajectory, nearest_goal_index

__all__ = ["NLLOperator"]

_LOG_2PI = float(np.log(2.0 * np.pi))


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
        s = Steps(x[:-1], x[1:], np.diff(x, axis=0), traj.dt)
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
            u, scale, jumps, s2_ref = initial_parameters(s, goals, lam_max, self.diffusion_floor)
            pi = np.full(goals.shape[0], 1.0 / goals.shape[0])
        if fixed is not None:
            pi = np.maximum(fixed.mean(axis=0), 1e-300)
        jump_floor = np.maximum(self.min_jump_ratio * s2_ref * float(np.median(s.dt)), self.var_floor)
        u[:, 4] = np.maximum(u[:, 4], np.log(jump_floor))
        table = param_table(u, scale, jumps)
        logp = self._log_joint(s, goals, table, pi)
        ll = float(np.logaddexp.reduce(logp, axis=1).sum())
        converged = False
        it = 0
        while it < self.max_iter and not converged:
            it += 1
            resp = np.exp(logp - np.logaddexp.reduce(logp, axis=1, keepdims=True)) if fixed is None else fixed
            u_new, jumps_new = m_step(
                s,
                goals,
                resp,
                u,
                scale,
                jumps,
                lam_max,
                jump_floor,
                min_goal_steps=self.min_goal_steps,
                diffusion_floor=self.diffusion_floor,
                max_fun=self.max_fun,
                lrt_threshold=self.lrt_threshold,
                min_jumps=self.min_jumps,
            )
            pi = resp.mean(axis=0) if fixed is None else pi
            table = param_table(u_new, scale, jumps_new)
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

    def _log_joint(
        self, s: Steps, goals: np.ndarray, table: dict[str, np.ndarray], pi: np.ndarray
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
            Steps(x[:-1], x[1:], np.diff(x, axis=0), traj.dt), self.goals_, self.params_, self.weights_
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
        except (ValidationError, TypeError) as exc:
            raise ModelFileError(f"{source}: invalid NLL model ({exc})") from None
        law = LinearOperator._from_model_dict(model, source)
        goals = law.goals_
        if goals is None:
            raise ModelFileError(f"{source}: field 'goals' must list the known goals (K, D), got null")
        k = goals.shape[0]
        weights = file_numbers(require(model, "weights", source), "weights", source, shape=(k,))
        if np.any(weights < 0) or abs(float(weights.sum()) - 1.0) > 1e-9:
            raise ModelFileError(
                f"{source}: field 'weights' must be non-negative weights summing to 1, got {weights.tolist()}"
            )
        est._set_state(goals, law.table_, weights)
        est.loglik_ = float(file_numbers(require(model, "loglik", source), "loglik", source, ndim=0))
        est.n_iter_ = file_int(require(model, "n_iter", source), "n_iter", source, minimum=0)
        converged = require(model, "converged", source)
        if not isinstance(converged, bool):
            raise ModelFileError(f"{source}: field 'converged' must be true or false, got {converged!r}")
        est.converged_ = converged
        return est
