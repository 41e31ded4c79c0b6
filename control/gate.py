"""The one safety gate every command passes, with its fallback chain and counters.

A controller proposes a command (:class:`Proposal`). The gate accepts it only when

- the solver's status is acceptable (OSQP's SOLVED; SOLVED_INACCURATE when the config allows,
  counted apart), and the robot state was valid;
- the command, the plan and its accelerations are finite and of sane magnitude (OSQP's
  ~2.1e9 infeasibility garbage is not);
- a solver's plan meets its constraints (dynamics and every bound) within ``bound_tol``.

Otherwise it falls back, in order, to

1. ``"shifted"``: the previous accepted plan, one step further on (while it lasts);
2. ``"operator"``: the operator's own command (a PD acceleration toward the hand), when there
   is a valid hand and robot state;
3. ``"brake"``: stop as fast as the limits allow.

Whatever was chosen is then clipped to the limits (:func:`~psychic.control.limits.clip_command`,
evaluated compiled by :class:`~psychic.control.clip_function.CompiledClip`), so no NaN, inf or
out-of-bounds command leaves a step. Every status and fallback is counted in :attr:`Gate.stats`.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Any, NamedTuple

import numpy as np

from .arbitration import Arbitration
from .clip_function import CompiledClip
from .command import Command
from .config import MPCConfig
from .inputs import StepInput
from .limits import brake_command, constant_accel, integrate, operator_command, sane

__all__ = ["Gate", "Proposal"]


class Proposal(NamedTuple):
    """A controller's candidate for this step.

    ``u`` (D,) or None; ``accels`` (N, D) the plan's accelerations (the shifted fallback's
    source; None for a policy); ``plan`` (N+1, D) or None; ``rollout`` (N+1, D) the tracked
    hand; ``status`` the solver's status; ``acceptable`` whether that status may pass;
    ``inaccurate`` SOLVED_INACCURATE; ``solve_time`` (s); ``violation`` the largest constraint
    violation of a solver's plan (0 for a policy); ``arbitration``; ``followed_model``; ``note``
    what went wrong before a solution existed (an exception's message).
    """

    u: np.ndarray | None
    accels: np.ndarray | None
    plan: np.ndarray | None
    rollout: np.ndarray | None
    status: str
    acceptable: bool
    inaccurate: bool
    solve_time: float
    violation: float
    arbitration: Arbitration
    followed_model: bool = False
    note: str = ""


class Gate:
    """Accept or replace proposals; keeps the last plan, command and valid state."""

    def __init__(self, config: MPCConfig) -> None:
        self.config = config
        self._clip = CompiledClip(config)  # clip_command, compiled (the same values)
        self.reset()

    def reset(self) -> None:
        d = self.config.n_axes
        self._accels: np.ndarray | None = None
        self._age = 0
        self.u_prev = np.zeros(d)
        centre = 0.5 * (self.config.workspace_lo + self.config.workspace_hi)
        self._p, self._v = centre, np.zeros(d)  # last valid state; the box centre at rest before any
        self._has_state = False
        self._stats: dict[str, Any] = {
            "steps": 0, "status": Counter(), "fallback": Counter(), "inaccurate_accepted": 0,
            "rejected": Counter(), "errors": 0, "no_hand": Counter(), "invalid_state": 0,
        }  # fmt: skip

    @property
    def stats(self) -> dict[str, Any]:
        """Counts: ``steps``; ``status`` per solver status; ``fallback`` per kind (``"none"``
        when the proposal passed); ``inaccurate_accepted``; ``rejected`` per reason; ``errors``
        (a proposal that raised); ``no_hand`` per fault; ``invalid_state``."""
        out = dict(self._stats)
        for k, v in out.items():
            if isinstance(v, Counter):
                out[k] = dict(v)
        return out

    def count_error(self) -> None:
        self._stats["errors"] += 1

    # ------------------------------------------------------------------ the gate
    def check(self, prop: Proposal, inp: StepInput) -> str:
        """Why ``prop`` may not pass ("" when it may)."""
        if not inp.state_ok:
            return "invalid robot state"
        if not prop.acceptable:
            return f"status {prop.status}" + (f" ({prop.note})" if prop.note else "")
        if prop.u is None:
            return "command not finite or insane"
        named = (("command", prop.u), ("plan", prop.plan), ("accelerations", prop.accels),
                 ("rollout", prop.rollout))  # fmt: skip
        # one test of all of them (the common case passes), then the first that fails is named
        given = [a for _, a in named if a is not None]
        if not sane(given[0] if len(given) == 1 else np.concatenate(given, axis=None)):
            for name, arr in named:
                if arr is not None and not sane(arr):
                    return f"{name} not finite or insane"
        if not math.isfinite(prop.violation) or prop.violation > self.config.bound_tol:
            return f"constraints violated by {prop.violation:.3g}"
        return ""

    def decide(
        self, prop: Proposal, inp: StepInput, step_time: float = 0.0, *, started: float | None = None
    ) -> Command:
        """The command for this step: ``prop`` if it passes, else the first fallback that applies.

        ``step_time`` (s) is reported as the step's wall time; with ``started`` (a
        ``time.perf_counter()`` reading at the start of the step) it is measured instead, up
        to the command, so the gate's own work counts.
        """
        cfg = self.config
        st = self._stats
        st["steps"] += 1
        st["status"][prop.status] += 1
        if not inp.hand_ok:
            st["no_hand"][inp.hand_fault] += 1
        if inp.state_ok:
            self._p, self._v, self._has_state = inp.p, inp.v, True
        else:
            st["invalid_state"] += 1
        p, v = self._p, self._v
        reason = self.check(prop, inp)
        fallback: str | None = None
        rest = plan = None
        if not reason:
            u, plan = prop.u, prop.plan
            if prop.inaccurate:
                st["inaccurate_accepted"] += 1
        else:
            st["rejected"][reason] += 1
            if self._accels is not None and self._age + 1 < self._accels.shape[0]:
                fallback = "shifted"
                rest = self._accels[self._age + 1 :]
                u = rest[0]
            elif inp.hand_ok and inp.state_ok:
                fallback = "operator"
                u = operator_command(p, v, inp.hand, cfg)
            else:
                fallback = "brake"
                u = brake_command(v, cfg) if self._has_state else np.zeros(cfg.n_axes)
        u = np.asarray(u, dtype=float)
        if plan is None and fallback != "shifted" and fallback != "brake":
            # a policy's command or the operator's, held over the horizon: clip and plan at once
            # (the values of clip_command and constant_accel)
            u, plan = self._clip.hold(u, p, v, self.u_prev)
        else:
            u = self._clip(u, p, v, self.u_prev)
            if fallback is not None:
                plan = self._predict(p, v, u, fallback, rest)
        if fallback is None:
            self._accels, self._age = prop.accels, 0
        elif fallback == "shifted":
            self._age += 1
        else:
            self._accels = None
        st["fallback"]["none" if fallback is None else fallback] += 1
        self.u_prev = u
        arb = prop.arbitration
        rollout = prop.rollout  # a passed proposal's rollout is sane or None (check)
        if reason and rollout is not None and not sane(rollout):
            rollout = None
        if rollout is None:
            held = inp.hand if inp.hand_ok else p
            rollout = np.repeat(held[None, :], cfg.horizon + 1, axis=0)
        if started is not None:
            step_time = time.perf_counter() - started
        return Command.trusted(
            u=u, plan=plan, rollout=rollout, alpha=float(arb.alpha) if fallback is None else 0.0,
            goal=arb.goal if fallback is None else None, status=prop.status,
            solve_time=float(prop.solve_time), step_time=step_time, fallback=fallback, reason=reason,
            hand_valid=inp.hand_ok, confidence=float(arb.confidence), ramp=float(arb.ramp),
            jump_factor=float(arb.jump_factor), motion_factor=float(arb.motion_factor),
            yield_factor=float(arb.yield_factor), followed_model=prop.followed_model,
        )  # fmt: skip

    def _predict(
        self, p: np.ndarray, v: np.ndarray, u: np.ndarray, fallback: str | None, rest: np.ndarray | None
    ) -> np.ndarray:
        """The positions the command leads to over the horizon (a plan for a fallback or policy)."""
        cfg = self.config
        n, d, dt = cfg.horizon, u.shape[0], cfg.dt
        if fallback == "shifted":  # the command, then the rest of the previous plan, then coasting
            seq = np.vstack([u[None, :], rest[1:], np.zeros((n, d))])[:n]
            return integrate(p, v, seq, dt)
        if fallback == "brake":  # keep braking within the limits
            out = np.empty((n + 1, d))
            out[0], pk, vk, uk, u_last = p, p, v, u, self.u_prev
            for k in range(n):
                if k:
                    uk = self._clip(brake_command(vk, cfg), pk, vk, u_last)
                pk, vk, u_last = pk + vk * dt + 0.5 * dt**2 * uk, vk + uk * dt, uk
                out[k + 1] = pk
            return out
        return constant_accel(p, v, u, n, dt)
