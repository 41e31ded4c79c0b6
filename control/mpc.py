"""The shared-control MPC: track the operator's predicted hand, assist toward the believed goal.

:class:`SharedControlMPC` builds everything once: the operator rollout as one CasADi function
(:class:`~psychic.control.operator_dynamics.OperatorDynamics`), the QP's structure
(:func:`~psychic.control.qp.build_qp`) and an OSQP solver on it. A step then only

1. rolls the hand forward from its latest sample toward the belief's goal (mean and variance);
   with the belief's online model when it shares the built structure (its coefficients are an
   input of the function), else with the model the MPC was built with;
2. trusts that prediction per step and axis as far as its variance and the errors its past
   predictions made allow, and not beyond where it leaves the workspace
   (:class:`~psychic.control.trust.RolloutTrust`); where it is not trusted, the latest hand
   sample is tracked instead;
3. takes alpha and the assisted goal from :func:`~psychic.control.arbitration.arbitration` and
   forms the one reference ``c_k`` (:func:`~psychic.control.qp.arbitrated_reference`): the
   trusted hand pulled toward the goal, at most ``assist_radius`` far from the goal and all the
   way within ``assist_snap`` of it;
4. updates OSQP's vectors (``q``, ``l``, ``u``; with ``fixed_hessian`` never ``P``, so OSQP never
   refactorises), warm starts from the previous solution shifted by one step, and solves under
   the deadline;
5. hands the solution to the gate (finite, sane, within the constraints, else a fallback).

The cost it minimises, with ``fixed_hessian`` (the default), is

    sum_{k=1..N} w ||p_k - c_k||² + sum_{k=0..N-1} R ||a_k||² + S ||a_k - a_{k-1}||²,

``c_k = (w h'_k + alpha Q g_k) / (w + alpha Q)``, ``h'_k = tau_k ĥ_k + (1 - tau_k) h``: the
minimiser of ``w tau_k ||p_k - ĥ_k||² + w (1 - tau_k) ||p_k - h||² + alpha Q ||p_k - g_k||²``
over the positions, the position terms weighted by ``w`` instead of ``w + alpha Q`` against the
acceleration and jerk terms (``fixed_hessian=False`` weighs them by ``w + alpha Q``: the terms
exactly as written, with ``P`` changing with alpha). Because the hand's rollout does not depend
on the robot's input, the problem is a convex QP.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from psychic.exceptions import ValidationError

from .arbitration import NO_JUMP, arbitration
from .base import Controller, no_assistance
from .config import MPCConfig
from .gate import Proposal
from .inputs import StepInput
from .limits import sane
from .operator_dynamics import OperatorDynamics
from .qp import (
    QPData,
    QPStructure,
    arbitrated_reference,
    assist_points,
    assist_radii,
    qp_data,
    shared_qp,
    split_solution,
    trusted_hand,
    violation,
)
from .solver import OSQPSolver
from .step_functions import StepFunctions
from .trust import RolloutTrust

__all__ = ["LastProblem", "QPArgs", "SharedControlMPC"]


class QPArgs(NamedTuple):
    """The arguments of :func:`~psychic.control.qp.qp_data` that give a step's QP values:
    ``qp_data(mpc.qp, *args, Px)`` (the state, the previous command, the reference tracked,
    its weights, alpha and the assisted goal; with a fixed Hessian alpha is 0 and the goal
    None, the reference carrying the assistance)."""

    p0: np.ndarray
    v0: np.ndarray
    a_prev: np.ndarray
    target: np.ndarray
    weights: np.ndarray
    alpha: float
    goal: np.ndarray | None


class LastProblem(NamedTuple):
    """The previous step's QP values, the arguments they come from, and OSQP's solution (None
    when no solve ran)."""

    data: QPData
    z: np.ndarray | None
    status: str
    args: QPArgs | None = None


class SharedControlMPC(Controller):
    """Model-predictive shared control on the operator model's rollout.

    Parameters
    ----------
    model : OperatorModel
        A fitted operator model with ``to_casadi`` (parametric preferred:
        ``to_casadi(parametric=True)``, ``parameter_vector()``, ``casadi_structure()``).
    config : MPCConfig, optional
        Defaults: ``MPCConfig(n_axes=model.n_features_in_)``.

    Attributes
    ----------
    qp : QPStructure — the fixed QP.
    dynamics : OperatorDynamics — the operator rollout.
    trust : RolloutTrust — the measured errors of its past rollouts.
    last_problem : LastProblem or None — the last step's QP data and solution (for tests and
        the reference solve).
    """

    def __init__(self, model: Any, config: MPCConfig | None = None) -> None:
        d = getattr(model, "n_features_in_", None)
        if config is None:
            config = MPCConfig(n_axes=d) if isinstance(d, (int, np.integer)) else MPCConfig()
        if not isinstance(config, MPCConfig):
            raise ValidationError(f"config: expected an MPCConfig, got {type(config).__name__}")
        self.dynamics = OperatorDynamics(model, config.horizon, config.dt)
        if self.dynamics.n_axes != config.n_axes:
            raise ValidationError(
                f"config: n_axes={config.n_axes} but the model has {self.dynamics.n_axes} axes; "
                f"use MPCConfig(n_axes={self.dynamics.n_axes}, ...)"
            )
        self.model = model
        self.qp: QPStructure = shared_qp(config)
        self._solver = OSQPSolver(self.qp, config)
        self._lo, self._hi = config.workspace_lo, config.workspace_hi
        self._weights = np.full((config.horizon, config.n_axes), config.track_weight)
        # with a fixed Hessian P's values are those of alpha = 0 at every step: formed once, read-only
        self._Px: np.ndarray | None = None
        if config.fixed_hessian:
            zeros, n, d = np.zeros(config.n_axes), config.horizon, config.n_axes
            self._Px = qp_data(self.qp, zeros, zeros, zeros, np.zeros((n, d)), self._weights, 0.0, None).Px
            self._Px.flags.writeable = False
        self._A_csr = self.qp.A.tocsr()
        self.trust = self._trust = RolloutTrust(config, native=config.native_code)
        # with a fixed Hessian the step's vectors come from two compiled functions (the numpy
        # functions of qp, trust and operator_dynamics are their reference)
        self._fast = StepFunctions(self.dynamics, self.qp, config, self._Px) if config.fixed_hessian else None
        self._radius = assist_radii(config)
        super().__init__(config)

    def _reset(self) -> None:
        self._memory = NO_JUMP
        self._trust.reset()
        self._solver.reset()
        self._z: np.ndarray | None = None  # last accepted solution, for the warm start
        self._y: np.ndarray | None = None
        self.last_problem: LastProblem | None = None

    @property
    def native(self) -> bool:
        """Whether the step's rollout-to-QP function runs as native code (``MPCConfig.native_code``;
        :attr:`native_reason` says why not)."""
        return self._fast is not None and self._fast.native

    @property
    def native_reason(self) -> str:
        """Why the step's main function is not native code ("" when it is)."""
        return "fixed_hessian is False (the numpy path)" if self._fast is None else self._fast.native_reason

    @property
    def solver(self) -> OSQPSolver:
        """The OSQP adapter (set up once)."""
        return self._solver

    # ------------------------------------------------------------------ step
    def _propose(self, inp: StepInput) -> Proposal:
        cfg = self.config
        n, d = cfg.horizon, cfg.n_axes
        followed = False
        if not inp.state_ok:
            self.last_problem = None
            return Proposal(None, None, None, None, "invalid_state", False, False, 0.0, math.inf,
                            no_assistance("invalid robot state"))  # fmt: skip
        fast = self._fast
        data = None
        if inp.hand_ok:
            arb = arbitration(inp.belief, cfg, hand=inp.hand, robot=inp.p, memory=self._memory, t=inp.t)
            self._memory = arb.memory
            goal = self._rollout_goal(inp)
            params = None
            model = getattr(inp.belief, "model", None) if inp.belief is not None else None
            if model is not None:
                params = self.dynamics.parameters_for(model)
                followed = params is not None
            stamp = inp.hand_t if math.isfinite(inp.hand_t) else inp.t
            self._trust.observe(stamp, inp.hand)
            if fast is not None:  # the compiled path: rollout to QP values in one call
                u_prev = self.previous_command
                prep = fast.prepare(
                    inp.hand, goal, self.dynamics.parameters if params is None else params, self._trust.mse,
                    arb.alpha, arb.goal, inp.p, inp.v, u_prev,
                )  # fmt: skip
                mean, var, data = prep.mean, prep.var, (prep.data if prep.sane else None)
                qp_args = QPArgs(inp.p, inp.v, u_prev, prep.reference, self._weights, 0.0, None)
                diverged = not prep.sane
            else:
                mean, var = self.dynamics.rollout(inp.hand, goal, params)
                diverged = not (sane(mean) and sane(var))
            if diverged:  # a diverging model: hold the hand instead
                mean = np.repeat(inp.hand[None, :], n + 1, axis=0)
                var = np.zeros((n + 1, d))
                followed = False
            if data is None:
                target = trusted_hand(mean, self._trust.trust(mean, var), inp.hand)
            self._trust.remember(stamp, mean)
            rollout = mean
        else:
            # no operator input: hold the current position, no assistance
            arb = no_assistance(f"no operator input (hand {inp.hand_fault})")
            if inp.belief is not None:  # keep the jump memory current
                self._memory = arbitration(inp.belief, cfg, memory=self._memory, t=inp.t).memory
            rollout = np.repeat(inp.p[None, :], n + 1, axis=0)
            target = rollout[1:]
        if data is None:
            alpha, goal_qp = arb.alpha, arb.goal
            if cfg.fixed_hessian:  # one reference, one fixed weight: P never changes
                target = arbitrated_reference(target, alpha, goal_qp, cfg, self._radius)
                alpha, goal_qp = 0.0, None
            elif goal_qp is not None:
                goal_qp = assist_points(target, goal_qp, self._radius, cfg.assist_snap)
            qp_args = QPArgs(inp.p, inp.v, self.previous_command, target, self._weights, alpha, goal_qp)
            data = qp_data(self.qp, *qp_args, self._Px)
        if not self._solver.update(data):
            self.last_problem = LastProblem(data, None, "invalid_data", qp_args)
            return Proposal(
                None, None, None, rollout, "invalid_data", False, False, 0.0, math.inf, arb, followed
            )
        self._solver.warm_start(self._shifted(self._z), self._y if self._z is not None else None)
        res = self._solver.solve()
        self.last_problem = LastProblem(data, res.z, res.status, qp_args)
        z = res.z
        if fast is not None:
            z_ok, viol, plan, accels = fast.check(z, data, inp.p)
        else:
            z_ok = sane(z)
            if z_ok:
                viol = violation(self.qp, data, z, self._A_csr)
                plan, _, accels = split_solution(self.qp, z, inp.p)
        if not z_ok:
            self._z = self._y = None
            return Proposal(None, None, None, rollout, res.status, res.acceptable, res.inaccurate,
                            res.run_time, math.inf, arb, followed)  # fmt: skip
        ok = res.acceptable and viol <= cfg.bound_tol
        self._z, self._y = (z, res.y) if ok else (None, None)
        return Proposal(accels[0].copy(), accels, plan, rollout, res.status, res.acceptable, res.inaccurate,
                        res.run_time, viol, arb, followed)  # fmt: skip

    def _rollout_goal(self, inp: StepInput) -> np.ndarray:
        """The goal the operator's rollout heads for: the belief's, else the hand itself."""
        g = getattr(inp.belief, "goal", None) if inp.belief is not None else None
        try:
            g = np.asarray(g, dtype=float)
        except (TypeError, ValueError):
            return inp.hand
        return g if g.shape == inp.hand.shape and sane(g) else inp.hand

    def _shifted(self, z: np.ndarray | None) -> np.ndarray | None:
        """The previous solution one step on (last step repeated): the warm start."""
        return None if z is None else z[self.qp.shift_index]
