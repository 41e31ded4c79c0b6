"""The controller protocol: one ``step`` for every controller, the gate applied in one place.

A subclass writes only ``_propose(inp) -> Proposal`` (and ``_reset`` for its own state); the
base checks the inputs, times the step, turns an exception in ``_propose`` into a rejected
proposal (a solver that raises must not stop the robot from receiving commands), and passes
the proposal through :class:`~psychic.control.gate.Gate`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from psychic.exceptions import ValidationError

from .arbitration import NO_JUMP, Arbitration
from .command import Command
from .config import MPCConfig
from .gate import Gate, Proposal
from .inputs import StepInput, read_inputs

__all__ = ["Controller", "no_assistance"]


def no_assistance(reason: str) -> Arbitration:
    """alpha = 0, nothing assisted toward, with ``reason``."""
    return Arbitration(0.0, None, 0.0, 0.0, 1.0, 1.0, 1.0, reason, NO_JUMP)


class Controller:
    """Base of :class:`SharedControlMPC` and the baselines (same ``step``, same gate).

    Parameters
    ----------
    config : MPCConfig
    """

    def __init__(self, config: MPCConfig) -> None:
        if not isinstance(config, MPCConfig):
            raise ValidationError(f"config: expected an MPCConfig, got {type(config).__name__}")
        self.config = config
        self._gate = Gate(config)
        self._clock = math.nan
        self._reset()

    # ------------------------------------------------------------- protocol
    def _propose(self, inp: StepInput) -> Proposal:  # pragma: no cover - abstract
        raise NotImplementedError

    def _reset(self) -> None:
        """Subclass state back to its start (called by ``__init__`` and :meth:`reset`)."""

    # --------------------------------------------------------------- public
    def step(
        self,
        robot_state: Any,
        hand: Any,
        belief: Any = None,
        t: float | None = None,
        *,
        hand_t: float | None = None,
    ) -> Command:
        """The command for the next ``dt``.

        Parameters
        ----------
        robot_state : (2D,) ``[p, v]`` position (m) and velocity (m/s) of the robot.
        hand : (D,) or None
            The latest hand sample in robot coordinates (m). None, non-finite, insane (beyond
            1e6) or stale samples are "no operator input": the robot holds position and is not
            assisted.
        belief : psychic.Belief or None
            The online inference's belief (goal, goal weights, jumps, settledness, model).
        t : float, optional
            Now (s). Needed to judge staleness and jump recovery; without it the controller
            counts ``dt`` per step.
        hand_t : float, optional
            Time stamp of ``hand`` (s); default ``belief.t``.

        Returns
        -------
        Command
            Finite, within the limits; ``fallback`` says whether the gate replaced the proposal.

        Raises
        ------
        ValidationError
            For wrong shapes or types (values never raise).
        """
        start = time.perf_counter()
        if t is None:
            self._clock = (self._clock + self.config.dt) if math.isfinite(self._clock) else 0.0
            clock = self._clock
        else:
            clock = t
        inp = read_inputs(robot_state, hand, belief, clock if t is not None else None, hand_t, self.config)
        if t is None:
            inp = inp._replace(t=clock)
        elif math.isfinite(inp.t):
            self._clock = inp.t
        try:
            prop = self._propose(inp)
        except Exception as exc:
            self._gate.count_error()
            note = f"{type(exc).__name__}: {exc}"
            prop = Proposal(None, None, None, None, "error", False, False, 0.0, math.inf,
                            no_assistance("no proposal"), note=note)  # fmt: skip
        return self._gate.decide(prop, inp, started=start)

    def reset(self) -> None:
        """Forget the previous plan, command, jump memory and counters."""
        self._gate.reset()
        self._clock = math.nan
        self._reset()

    @property
    def stats(self) -> dict[str, Any]:
        """Counters of statuses, fallbacks, rejections and input faults (see ``Gate.stats``)."""
        return self._gate.stats

    @property
    def previous_command(self) -> np.ndarray:
        """The acceleration commanded at the previous step (m/s²), (D,)."""
        return self._gate.u_prev.copy()
