"""What a controller step returns: the command for the robot and why it is what it is."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FALLBACKS", "Command"]

#: The gate's fallbacks in the order they are tried when a proposal is rejected.
FALLBACKS = ("shifted", "operator", "brake")


@dataclass(frozen=True, eq=False)
class Command:
    """One control step's output (metres, seconds).

    Attributes
    ----------
    u : (D,) acceleration to apply for the next ``dt`` (m/s²): finite and within the limits.
    plan : (N+1, D) the robot positions the command belongs to, from the current position (m).
    rollout : (N+1, D) the operator's predicted hand (mean) that was tracked (m); the held hand
        (or the robot's position, with no operator input) where nothing was predicted.
    alpha : the arbitration level used: in [0, alpha_max] for the MPC and PolicyBlending; for
        HindsightAssistance the belief mass behind its assistance. 0 after a fallback.
    goal : (D,) the assisted goal (m), or None when nothing was assisted toward.
    status : the solver's status (``"solved"``, ``"primal_infeasible"``, ...), ``"policy"`` for
        the baselines, or the reason no solve happened (``"error"``, ``"invalid_data"``).
    solve_time : the solver's own run time (s); 0 for the baselines.
    step_time : wall time of the whole step (s).
    fallback : None when the proposal passed the gate, else ``"shifted"`` (the previous plan,
        one step on), ``"operator"`` (the operator's command, clipped) or ``"brake"``.
    reason : why the gate rejected the proposal ("" when it passed).
    hand_valid : the hand sample was finite, sane and fresh (operator input present).
    confidence, ramp, jump_factor, motion_factor, yield_factor : the arbitration's inputs:
        ``alpha = alpha_max * ramp * jump_factor * motion_factor * yield_factor``, ``ramp`` the
        confidence ramp (see :func:`psychic.control.arbitration`).
    followed_model : the MPC's rollout used the belief's model coefficients.
    """

    u: np.ndarray
    plan: np.ndarray = field(repr=False)
    rollout: np.ndarray = field(repr=False)
    alpha: float
    goal: np.ndarray | None
    status: str
    solve_time: float
    step_time: float
    fallback: str | None
    reason: str = ""
    hand_valid: bool = True
    confidence: float = 0.0
    ramp: float = 0.0
    jump_factor: float = 1.0
    motion_factor: float = 1.0
    yield_factor: float = 1.0
    followed_model: bool = False

    @classmethod
    def trusted(cls, **fields: object) -> Command:
        """A command from every one of its fields, unchecked: the gate's constructor (a frozen
        dataclass's ``__init__`` sets each field through ``object.__setattr__``, several
        microseconds for these 17)."""
        obj = object.__new__(cls)
        obj.__dict__.update(fields)  # frozen: no __setattr__
        return obj
