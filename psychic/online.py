"""Streaming inference at a constant cost per sample.

:class:`OnlineInference` takes one sample at a time, ``update(t, x) -> Belief``, and keeps only
bounded windows and running sums, so the work per sample does not grow with the stream:

- **SINDy drift**: :class:`psychic.online_sindy.StreamingSindy`, the normal equations of the
  library ``Θ(x_a, g_a)`` (goal as control input, the strategy's goal of the previous sample)
  accumulated in O(p²) and pysindy's SSR run on them: the coefficients equal a pysindy SSR fit
  on the same prefix (to rounding; tested to 1e-8 of their scale) without touching past samples.
- **Jumps**: :class:`psychic.online_jumps.StreamingJumpTest`, the offline
  :class:`psychic.JumpDetector`'s rule on bounded sorted windows of detrended residuals.
- **Kramers–Moyal**: causal windowed raw moments ``M1, M2, M4, M6`` of the increments over the
  last ``km_window_s`` seconds and their eq 8–9 jump parameters (``Belief.km``); the model's
  diffusion, jump rate and jump variance from running sums over the prefix (non-jump residual
  power, jump count and jump residual power).
- **Goals**: :class:`psychic.goal_belief.GoalBelief` (the calibrated goal probabilities,
  ``Belief.goal_probs``, and goal-det's label), :class:`psychic.settle.SettledScore` (causal
  settledness) and :func:`psychic.goals.goal_step` (eq 13, bounded by the reach the belief's
  velocity implies and by the workspace), the same code as the offline
  :class:`psychic.GoalTracker`; the strategy ``mode`` labels the goal.
- **NLL baseline** (``model="nll"``): :class:`psychic.online_nll.StreamingNLL`, warm-started
  refits every ``nll_refit_every`` samples (the paper refits at every sample).

``Belief.prediction`` is the MAP prediction ``horizon`` seconds ahead from the current model and
goal: ``x + mu(x, g) horizon`` for SINDy (zero-mean jumps: the mode is the mean), the NLL
model's :meth:`~psychic.NLLOperator.predict` for NLL.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from ._ssr import polynomial_powers, ssr_normal
from ._validation import (
    MAX_POSITION_M,
    MAX_TIME_S,
    MIN_POSITION_M,
    MIN_STEP_S,
    as_array,
    as_choice,
    as_fraction,
    as_int,
    as_positive,
    check_sample,
)
from .belief import Belief
from .exceptions import ValidationError
from .goal_belief import BELIEF_DEFAULTS, GoalBelief
from .goal_motion import PROXIMITY
from .goals import (
    DEFAULT_XI,
    GOAL_MODES,
    MATCH_RADIUS,
    belief_params,
    check_workspace,
    check_xi,
    goal_label,
    goal_step,
    goal_weights,
)
from .linear import LinearOperator
from .online_jumps import StreamingJumpTest
from .online_km import StreamingKM, km_summary, noise_terms
from .online_nll import StreamingNLL
from .online_sindy import StreamingSindy
from .operator import OperatorModel
from .settle import SETTLE_WINDOW_S, SettledScore

__all__ = ["Belief", "OnlineInference"]

_SSR_KEYS = {
    "alpha", "normalize_columns", "criteria", "max_iter", "kappa", "unbias", "pysindy_history_alias"
}  # fmt: skip


class OnlineInference:
    """Constant-cost streaming goal inference and operator model (module docstring).

    Parameters
    ----------
    dt : float
        Nominal sampling interval (s); the default prediction horizon. Samples may arrive at
        any increasing times.
    goals : (K, D), optional
        Known goals (m). ``"nn"`` and ``"det"`` need them.
    mode : {"nn", "det", "disc"}
        Goal strategy (:class:`psychic.GoalTracker`).
    model : {"sindy", "nll"}
        Operator model updated online.
    degree : int
        SINDy drift library degree (as :class:`psychic.SindyOperator`).
    xi, window_s, proximity, match_radius
        Eq-13 weights, settledness window (s), proximity scale (m), disc label radius (m).
    theta, hazard, evidence_s, speed_floor, workspace
        The goal belief and the bound of the dynamic goal, as :class:`psychic.GoalTracker`.
    jump_window_steps : int
        Residuals per axis in the jump detector's sorted window.
    threshold, budget_z, sync_alpha, sync_z
        As :class:`psychic.JumpDetector`.
    prior_jump_rate, prior_time : float
        The jump budget's rate (1/s) is ``(jumps seen + prior_jump_rate prior_time) /
        (elapsed + prior_time)``.
    km_window_s : float
        Window (s) of the causal KM moments.
    detrend_steps : int
        Steps in the local drift estimate that the jump test's residuals are taken from.
    min_window_steps : int
        Residuals needed in the jump window before jumps are flagged.
    horizon : float, optional
        Prediction horizon (s); ``dt`` by default.
    ssr : dict, optional
        SSR arguments (as :class:`psychic.SindyOperator`).
    refit_every : int
        SINDy coefficients are re-selected every this many samples (1: every sample).
    nll_refit_every, nll_max_iter : int
        NLL baseline refit period (samples) and EM iterations per refit.
    nll_warm_start : bool
        Start each NLL refit from the previous fit (False: from scratch, as the paper's refits).
    """

    def __init__(
        self,
        dt: float,
        goals: Any = None,
        mode: str = "det",
        *,
        model: str = "sindy",
        degree: int = 1,
        xi: Any = DEFAULT_XI,
        window_s: float = SETTLE_WINDOW_S,
        proximity: float = PROXIMITY,
        match_radius: float = MATCH_RADIUS,
        theta: float = BELIEF_DEFAULTS.theta,
        hazard: float = BELIEF_DEFAULTS.hazard,
        evidence_s: float = BELIEF_DEFAULTS.evidence_s,
        speed_floor: float = BELIEF_DEFAULTS.speed_floor,
        workspace: Any = None,
        jump_window_steps: int = 200,
        threshold: float = 3.25,
        budget_z: float = 3.0,
        sync_alpha: float = 1e-3,
        sync_z: float = 2.0,
        prior_jump_rate: float = 0.3,
        prior_time: float = 5.0,
        km_window_s: float = 5.0,
        detrend_steps: int = 10,
        min_window_steps: int = 20,
        horizon: float | None = None,
        ssr: dict[str, Any] | None = None,
        refit_every: int = 1,
        nll_refit_every: int = 10,
        nll_max_iter: int = 20,
        nll_warm_start: bool = True,
    ) -> None:
        self.dt = as_positive("dt", dt)
        self.mode = as_choice("mode", mode, GOAL_MODES)
        self.model = as_choice("model", model, ("sindy", "nll"))
        if goals is not None:
            goals = as_array("goals", goals, ndim=2)
            if goals.shape[0] == 0:
                raise ValidationError("goals: expected at least one known goal (K >= 1), got none")
        elif self.mode in ("nn", "det") or self.model == "nll":
            raise ValidationError(f"goals: mode {self.mode!r} with model {self.model!r} needs known goals")
        self.goals = goals
        self.degree = as_int("degree", degree, minimum=1)
        self.xi = check_xi(xi)
        self.window_s = as_positive("window_s", window_s)
        self.proximity = as_positive("proximity", proximity)
        self.match_radius = as_positive("match_radius", match_radius)
        self.belief_params = belief_params(theta, hazard, evidence_s, speed_floor)
        if goals is not None:  # D is known: check the box now, not at the first sample
            check_workspace(workspace, goals.shape[1])
        self.workspace = workspace if workspace is None else as_array("workspace", workspace)
        self.jump_window_steps = as_int("jump_window_steps", jump_window_steps, minimum=10)
        self.threshold = as_positive("threshold", threshold)
        self.budget_z = as_positive("budget_z", budget_z, allow_zero=True)
        self.sync_alpha = as_fraction("sync_alpha", sync_alpha, open_low=True, open_high=True)
        self.sync_z = as_positive("sync_z", sync_z, allow_zero=True)
        self.prior_jump_rate = as_positive("prior_jump_rate", prior_jump_rate, allow_zero=True)
        self.prior_time = as_positive("prior_time", prior_time)
        self.km_window_s = as_positive("km_window_s", km_window_s)
        self.detrend_steps = as_int("detrend_steps", detrend_steps, minimum=3)
        self.min_window_steps = as_int("min_window_steps", min_window_steps, minimum=5)
        self.horizon = self.dt if horizon is None else as_positive("horizon", horizon)
        self.ssr = {"alpha": 1e-6, "criteria": "coefficient_value", "normalize_columns": True}
        if ssr is not None:
            if not isinstance(ssr, dict):
                raise ValidationError(f"ssr: expected a dict of SSR arguments, got {type(ssr).__name__}")
            unknown = sorted(set(ssr) - _SSR_KEYS)
            if unknown:
                known = sorted(_SSR_KEYS)
                raise ValidationError(f"ssr: unknown SSR arguments {unknown}; expected some of {known}")
            self.ssr.update(ssr)
            try:  # a dry run on a tiny problem checks the values now, not at the first refit
                ssr_normal(np.eye(2), np.ones(2), 2.0, 2, **self.ssr)
            except (TypeError, ValueError) as exc:
                raise ValidationError(f"ssr: {exc}") from None
        self.refit_every = as_int("refit_every", refit_every, minimum=1)
        self.nll_refit_every = as_int("nll_refit_every", nll_refit_every, minimum=1)
        self.nll_max_iter = as_int("nll_max_iter", nll_max_iter, minimum=1)
        self.nll_warm_start = bool(nll_warm_start)
        self._powers = polynomial_powers(self.degree)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the stream (parameters are kept)."""
        self.n_samples_ = 0
        self._t: float | None = None
        self._x: np.ndarray | None = None

    def _start(self, t: float, x: np.ndarray) -> None:
        d = x.shape[0]
        if self.goals is not None and self.goals.shape[1] != d:
            raise ValidationError(f"x: expected {self.goals.shape[1]} axes to match goals, got {d}")
        self._box = check_workspace(self.workspace, d)
        self._sindy = StreamingSindy(d, self._powers, self.degree, self.ssr)
        self._theta = self._sindy.features(x, x)  # replaced by the first belief's rows
        self._jumps = StreamingJumpTest(
            d,
            window_steps=self.jump_window_steps,
            threshold=self.threshold,
            budget_z=self.budget_z,
            sync_alpha=self.sync_alpha,
            sync_z=self.sync_z,
            prior_jump_rate=self.prior_jump_rate,
            prior_time=self.prior_time,
            min_window_steps=self.min_window_steps,
            detrend_steps=self.detrend_steps,
        )
        self._settle = SettledScore(d, self.window_s)
        self._km = StreamingKM(d, self.km_window_s)
        self._calm_e2 = np.zeros(d)
        self._jump_e2 = np.zeros(d)
        self._core = GoalBelief(self.goals, d, **self.belief_params)
        self._goal_rows = None if self.goals is None else list(self.goals)  # views, formed once
        self._evidence = self._core.start(x)
        self._g = x.copy() if self._box is None else np.clip(x, self._box[0], self._box[1])
        self._goal, self._index = self._strategy(x, self._g)
        if self.model == "nll":
            self._nll = StreamingNLL(
                self.goals,
                refit_every=self.nll_refit_every,
                max_iter=self.nll_max_iter,
                warm_start=self.nll_warm_start,
            )
            self._nll.update(t, x)

    def _strategy(self, x: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, int]:
        if self.mode == "det":  # goal_label's det rule: the goal belief's label (an int)
            idx = self._evidence.index
            return self._goal_rows[idx], idx
        det = np.array([self._evidence.index])
        idx = int(goal_label(self.mode, x[None], g[None], self.goals, self.match_radius, det)[0])
        goal = g.copy() if self.mode == "disc" else self._goal_rows[idx]
        return goal, idx

    # ----------------------------------------------------------------- update
    def update(self, t: float, x: Any) -> Belief:
        """Take the sample ``x`` (D,) (m) at time ``t`` (s); return the belief after it."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise ValidationError(f"t: expected a time in seconds, got {t!r}") from None
        if not math.isfinite(t):
            raise ValidationError(f"t: expected a finite time, got {t}")
        x = self._checked(t, x)  # finite, real, in the domain, a step >= 1 us, the first's shape
        if self._x is None:
            self._start(t, x)
            self._t, self._x = t, x
            s, s_axes, _, self._velocity = self._settle.update(t, x)
            return self._belief(t, x, np.zeros(x.shape[0], dtype=bool), False, s, s_axes)
        dt = t - self._t
        if not dt > 0:
            raise ValidationError(f"t: expected times to increase, got {t} after {self._t}")
        d = x - self._x
        theta = self._theta  # (D, p) library rows at the last sample's (x, g), from its belief
        ds = d.tolist()
        e, flags, sync = self._jumps.update_floats(ds, dt)
        jump, jumped = np.array(flags), True in flags
        self._km.update(t, d, dt)
        if self.model == "nll":  # with SINDy the noise terms come from the fit's residual sums
            e2 = np.array(e) ** 2
            self._calm_e2 += np.where(~jump, e2, 0.0)
            self._jump_e2 += np.where(jump, e2, 0.0)
        s, s_axes, v_dir, self._velocity = self._settle.update(t, x)
        leap = float(np.linalg.norm(np.sqrt(self._jump_var)[jump])) if jumped else 0.0
        self._evidence = ev = self._core.update(x, ds, dt, jumped)
        self._g = goal_step(
            self._gl, x, v_dir, s, leap, self.goals, self.xi, self.proximity, dt, ev.reach, self._box,
            self._weights_g,
        )  # fmt: skip
        self._goal, self._index = self._strategy(x, self._g)
        self._t, self._x = t, x
        self.n_samples_ += 1
        if self.model == "sindy":
            self._sindy.add(theta, d / dt, dt, jump)
            if self.n_samples_ % self.refit_every == 0:
                self._sindy.refit()
        else:
            self._nll.update(t, x)
        return self._belief(t, x, jump, sync, s, s_axes)

    def _checked(self, t: float, x: Any) -> np.ndarray:
        """``check_sample``'s verdict on the sample (and the first's shape): cheaply for a float64
        array like the last sample with every value in the domain (the array itself)."""
        last = self._x
        if (
            type(x) is np.ndarray and last is not None and x.dtype == last.dtype and x.shape == last.shape
            and abs(t) <= MAX_TIME_S and t - self._t >= MIN_STEP_S
        ):  # fmt: skip
            for v in x.tolist():  # a loop: a generator in all() would cost more than the tests
                if not (MIN_POSITION_M <= abs(v) <= MAX_POSITION_M or v == 0.0):
                    break  # out of the domain: check_sample names the problem
            else:
                return x
        x = check_sample("x", x, t, self._t)
        if last is not None and x.shape != last.shape:
            raise ValidationError(f"x: expected shape {last.shape} like the first sample, got {x.shape}")
        return x

    def _noise_terms(self) -> tuple[list[float], list[float], list[float]]:
        """sigma², sigma_b² and lambda, D floats each, so far (:func:`psychic.online_km.noise_terms`):
        the residuals are the current SINDy fit's (from the dt²-weighted sums), or with NLL the
        local drift's."""
        if self.model == "sindy":
            calm, jumps = self._sindy.residual_power_floats()
        else:
            calm, jumps = self._calm_e2.tolist(), self._jump_e2.tolist()
        return noise_terms(calm, jumps, *self._jumps.counts(), self.n_samples_)

    def _belief(
        self, t: float, x: np.ndarray, jump: np.ndarray, sync: bool, s: float, s_axes: np.ndarray
    ) -> Belief:
        dim = x.shape[0]
        self._weights_g = None  # eq 13's weights of the dynamic goal, for its next step
        self._gl = self._g.tolist()  # the dynamic goal as floats: the next step's state
        if self.goals is None:
            weights = np.zeros(0)
        elif self.mode == "nn":
            weights = goal_weights(x, self.goals, self.proximity)
        else:
            self._weights_g = goal_weights(self._gl, self.goals, self.proximity)
            weights = self._weights_g.copy()  # the belief's to keep or change
        h = self.horizon
        self._theta = self._sindy.features(x, self._goal)  # the next step's library rows
        if self.n_samples_:
            s2, jv, lam = self._noise_terms()
        else:
            s2 = lam = jv = np.zeros(dim)
        self._jump_var = jv  # its root is the next step's jump push (eq 13), causal
        lazy: dict[str, Callable[[], Any]] = {}
        eager: dict[str, Any] = {}
        if self.model == "sindy":
            lazy = self._sindy.deferred_fields(self._theta, x, (s2, lam, jv), h)
        elif self._nll.model is not None:
            nll = self._nll.model
            eager = {"model": nll, "prediction": nll.predict(x[None], self._goal[None], h)[0]}
        else:  # before the first NLL fit: no drift, the stream's own noise terms
            law = {"diffusion": np.maximum(s2, OperatorModel.var_floor), "jump_rate": np.array(lam)}
            linear = LinearOperator({"theta": 0.0, **law, "jump_var": np.array(jv)}, goals=self.goals)
            eager = {"model": linear, "prediction": x.copy()}
        moments = self._km.moments()  # read-only: km is computed from it later
        lazy["km"] = partial(km_summary, moments, dim)
        # The deferred fields (km, and the SINDy snapshot's model and prediction) are computed
        # from these values when first read: a loop that reads none of them skips their cost.
        return Belief.deferred(
            lazy,
            {
                "t": t,
                "n_samples": self.n_samples_ + 1,
                "goal": self._goal.copy(),
                "goal_index": self._index,
                "goal_weights": weights,
                # new arrays of this update that nothing here keeps using: the belief's own
                "goal_probs": self._evidence.probs,
                "jump": jump,
                "synchronous": bool(sync),
                "settled": float(s),
                "settled_axes": s_axes,
                "velocity": self._velocity,
                "dynamic_goal": self._g,  # (the next step starts from its floats)
                "horizon": h,
                "km_moments": moments,
                **eager,
            },
        )

    def run(self, traj: Any) -> list[Belief]:
        """Stream a whole :class:`psychic.Trajectory` (from a fresh state); the beliefs per sample."""
        from .trajectory import check_trajectory

        traj = check_trajectory(traj, min_samples=2)
        self.reset()
        return [self.update(t, x) for t, x in zip(traj.t, traj.x, strict=True)]
