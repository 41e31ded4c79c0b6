"""Baselines from the shared-autonomy literature, with the MPC's ``step`` and the same gate.

All three act in velocity space, as the papers do (their commands are twists), and reach the
double-integrator robot through the same velocity-tracking law as the operator's command:
the operator's PD acceleration ``u = kp (h - p) - kd v`` is ``kd (v_user - v)`` with the
velocity command ``v_user = (kp / kd) (h - p)``. A blended or assisted velocity ``v_cmd`` gives
``u = kd (v_cmd - v)``. Gains are ``MPCConfig.track_kp`` and ``track_kd``.

Without operator input (absent, non-finite or stale hand) every baseline holds position and
assists nobody, like the MPC.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from psychic._validation import as_array
from psychic.exceptions import ValidationError

from .arbitration import NO_JUMP, Arbitration, goal_probabilities
from .base import Controller, no_assistance
from .config import MPCConfig
from .gate import Proposal
from .inputs import StepInput

__all__ = ["DirectTeleop", "HindsightAssistance", "PolicyBlending"]


def _velocity_command(p: np.ndarray, target: np.ndarray, config: MPCConfig) -> np.ndarray:
    """``(kp / kd) (target - p)``, capped at ``max_speed`` per axis (m/s)."""
    v = (config.track_kp / config.track_kd) * (target - p)
    return np.clip(v, -config.max_speed, config.max_speed)


class _Policy(Controller):
    """A baseline: ``_velocity(inp) -> (v_cmd, arbitration)``; the base does the rest."""

    def _velocity(self, inp: StepInput) -> tuple[np.ndarray, Arbitration]:  # pragma: no cover
        raise NotImplementedError

    def _propose(self, inp: StepInput) -> Proposal:
        cfg = self.config
        if not inp.state_ok:
            return Proposal(None, None, None, None, "invalid_state", False, False, 0.0, math.inf,
                            no_assistance("invalid robot state"))  # fmt: skip
        if inp.hand_ok:
            v_cmd, arb = self._velocity(inp)
        else:  # no operator input: hold position
            v_cmd, arb = np.zeros(cfg.n_axes), no_assistance(f"no operator input (hand {inp.hand_fault})")
        u = cfg.track_kd * (v_cmd - inp.v)
        return Proposal(u, None, None, None, "policy", True, False, 0.0, 0.0, arb)


class DirectTeleop(_Policy):
    """The robot tracks the hand: ``u = kp (h - p) - kd v``, no assistance."""

    def _velocity(self, inp: StepInput) -> tuple[np.ndarray, Arbitration]:
        return (self.config.track_kp / self.config.track_kd) * (inp.hand - inp.p), no_assistance("direct")


def _goal_of(belief: Any, config: MPCConfig) -> np.ndarray | None:
    g = getattr(belief, "goal", None) if belief is not None else None
    try:
        g = np.asarray(g, dtype=float)
    except (TypeError, ValueError):
        return None
    return g if config.in_workspace(g) else None


def _weights_of(belief: Any) -> np.ndarray | None:
    """The belief's goal probabilities (``goal_probs`` when it has them, else ``goal_weights``)."""
    try:
        w = np.asarray(goal_probabilities(belief), dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    return w if w.size and np.all(np.isfinite(w)) and np.all(w >= 0) else None


class PolicyBlending(_Policy):
    """Linear policy blending (Dragan & Srinivasa, "A policy-blending formalism for shared
    control", IJRR 32(7), 2013): ``v = alpha P(x) + (1 - alpha) U``.

    ``U`` is the operator's velocity command, ``P(x)`` the robot's: the same velocity-tracking
    law aimed at the most likely goal (the belief's ``goal``). The arbitration follows the
    public shared-autonomy code of Javdani et al. (its blend policy): full assistance when the
    two most likely goals' probabilities differ by more than ``margin`` = 0.4, none otherwise.
    "Full" is ``config.alpha_max`` here, so that every controller shares one authority limit.
    Discovered goals (no known-goal posterior), non-finite weights and goals outside the
    workspace get no assistance.

    Parameters
    ----------
    config : MPCConfig
    margin : float
        The p1 - p2 threshold (0.4, as the public code).
    """

    def __init__(self, config: MPCConfig, *, margin: float = 0.4) -> None:
        self.margin = float(margin)
        super().__init__(config)

    def _velocity(self, inp: StepInput) -> tuple[np.ndarray, Arbitration]:
        cfg = self.config
        user = (cfg.track_kp / cfg.track_kd) * (inp.hand - inp.p)
        b = inp.belief
        goal = _goal_of(b, cfg)
        w = _weights_of(b)
        if goal is None or w is None or getattr(b, "goal_index", -1) < 0:
            return user, no_assistance("no known goal in the workspace")
        top = np.sort(w)[::-1]
        margin = float(top[0] - (top[1] if top.size > 1 else 0.0))
        alpha = cfg.alpha_max if margin > self.margin else 0.0
        arb = Arbitration(alpha, goal if alpha > 0 else None, margin, float(alpha > 0), 1.0, 1.0, 1.0,
                          "" if alpha > 0 else "low confidence", NO_JUMP)  # fmt: skip
        return alpha * _velocity_command(inp.p, goal, cfg) + (1.0 - alpha) * user, arb


class HindsightAssistance(_Policy):
    """Hindsight optimisation / QMDP assistance (Javdani, Srinivasa & Bagnell, "Shared autonomy
    via hindsight optimization", RSS 2015; Javdani et al., IJRR 37(7), 2018).

    Per goal g a Huber cost-to-go of the distance d = ||x' - g|| after applying the user's
    velocity for ``apply_time`` s, ``x' = p + v_user apply_time``: quadratic
    ``(c_lin / (2 delta)) d² + c_add d`` within ``delta`` of the goal, linear
    ``(c_lin + c_add) d - c_lin delta / 2`` beyond. The assistance is the belief-weighted
    negative gradient, ``v_assist = -sum_g b(g) dQ_g/dx' / action_cost``, faded to 0 within
    ``fade`` of a goal (the public code's guard against chatter), added to the user's command.

    Constants of the public shared-autonomy code (its Huber assistance policy): ``c_lin`` =
    2.25, ``delta`` = 0.07 m, ``c_add`` = 0.2, ``apply_time`` = 0.1 s, ``fade`` = 0.02 m. Its
    action cost (50, in its units) would give 0.05 m/s of assistance far from a goal, 1/20 of
    this robot's speed limit; we use ``action_cost`` = 2.45 / (0.5 max_speed), so full
    confidence far from a goal assists at half the speed limit.

    Parameters
    ----------
    config : MPCConfig
    goals : (K, D), optional
        The known goals (m), in the order of the belief's ``goal_weights``. Without them the
        belief's ``goal`` is the only goal, weighted by the largest goal weight.
    """

    c_lin = 2.25
    delta = 0.07
    c_add = 0.2
    apply_time = 0.1
    fade = 0.02

    def __init__(self, config: MPCConfig, goals: Any = None) -> None:
        if goals is not None:
            goals = as_array("goals", goals, ndim=2)
            if goals.shape[1] != config.n_axes:
                raise ValidationError(f"goals: expected {config.n_axes} columns, got shape {goals.shape}")
        self.goals = goals
        self.action_cost = (self.c_lin + self.c_add) / (0.5 * config.max_speed)
        super().__init__(config)

    def gradient(self, x: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """dQ_g/dx' of the Huber cost-to-go at ``x`` (D,) for ``goal`` (D,)."""
        diff = x - goal
        d = float(np.linalg.norm(diff))
        if d == 0:
            return np.zeros_like(x)
        if d > self.delta:
            grad = (self.c_lin + self.c_add) * diff / d
        else:
            grad = self.c_add * diff / d + (self.c_lin / self.delta) * diff
        return grad * min(d / self.fade, 1.0)

    def _velocity(self, inp: StepInput) -> tuple[np.ndarray, Arbitration]:
        cfg = self.config
        user = (cfg.track_kp / cfg.track_kd) * (inp.hand - inp.p)
        b = inp.belief
        w = _weights_of(b)
        if self.goals is not None and w is not None and w.size == self.goals.shape[0]:
            goals, weights = self.goals, w / w.sum()
        else:
            goal = _goal_of(b, cfg)
            if goal is None or w is None or getattr(b, "goal_index", -1) < 0:
                return user, no_assistance("no known goal in the workspace")
            goals, weights = goal[None, :], np.array([w.max()])
        inside = np.array([cfg.in_workspace(g) for g in goals])
        x_next = inp.p + user * self.apply_time
        assist = np.zeros(cfg.n_axes)
        for g, bg, ok in zip(goals, weights, inside, strict=True):
            if ok:
                assist -= bg * self.gradient(x_next, g)
        assist /= self.action_cost
        level = min(float(weights[inside].sum()), 1.0) if inside.any() else 0.0  # sum rounds above 1
        top = int(np.argmax(np.where(inside, weights, -1.0)))
        why = "" if level > 0 else "no believed goal in the workspace"
        target = goals[top] if level > 0 else None
        arb = Arbitration(level, target, float(weights.max()), level, 1.0, 1.0, 1.0, why, NO_JUMP)
        return user + assist, arb
