"""The controllers' input boundary: shapes are checked (a wrong shape raises), values are judged.

A wrong shape or type is the caller's bug and raises :class:`psychic.ValidationError` naming
the argument. A wrong *value* (NaN, inf, 1e300, a stale sample) is a sensor fault: it never
raises, it is flagged, and the controller falls back (the robot must keep receiving commands).
"""

from __future__ import annotations

import math
from numbers import Real
from typing import Any, NamedTuple

import numpy as np

from psychic.exceptions import ValidationError

from .config import MPCConfig
from .limits import sane

__all__ = ["StepInput", "read_inputs"]


class StepInput(NamedTuple):
    """One step's inputs after the boundary.

    ``p``, ``v`` (D,) the robot state (zeros when ``state_ok`` is False); ``hand`` (D,) the hand
    when ``hand_ok`` (present, finite, sane and fresh), else None; ``belief`` as given; ``t``
    now (s) or NaN when unknown; ``hand_t`` the hand sample's time stamp (s), NaN when unknown.
    """

    p: np.ndarray
    v: np.ndarray
    state_ok: bool
    hand: np.ndarray | None
    hand_ok: bool
    hand_fault: str
    belief: Any
    t: float
    hand_t: float = float("nan")


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(
            f"{name}: expected an array of numbers of shape {shape}, got {type(value).__name__} ({exc})"
        ) from None
    if arr.shape != shape:
        raise ValidationError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def _time(name: str, value: Any) -> float:
    if value is None:
        return math.nan
    if type(value) is float or type(value) is np.float64:  # the common cases, without the ABC check
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise ValidationError(f"{name}: expected a time in seconds (a number) or None, got {value!r}")
    return float(value)


def read_inputs(
    robot_state: Any, hand: Any, belief: Any, t: Any, hand_t: Any, config: MPCConfig
) -> StepInput:
    """Check shapes, judge values; see :class:`StepInput`.

    The hand is stale when ``t - hand_t > config.stale_after_s``; ``hand_t`` defaults to the
    belief's ``t`` (the online inference's last sample), and without ``t`` or either time stamp
    staleness is not judged.
    """
    d = config.n_axes
    state = _array("robot_state", robot_state, (2 * d,))
    now = _time("t", t)
    stamp = _time("hand_t", hand_t)
    if belief is not None:
        for attr in ("goal", "goal_weights", "jump", "settled"):
            if not hasattr(belief, attr):
                raise ValidationError(
                    f"belief: expected a psychic.Belief (or None), got {type(belief).__name__} "
                    f"without .{attr}"
                )
        goal = belief.goal
        goal_shape = goal.shape if type(goal) is np.ndarray else np.shape(goal)
        if goal_shape != (d,):
            raise ValidationError(f"belief: its goal has shape {goal_shape}, expected ({d},) for {d} axes")
        if hand_t is None:
            b_t = getattr(belief, "t", None)
            try:
                stamp = float(b_t) if b_t is not None else math.nan
            except (TypeError, ValueError):
                stamp = math.nan
    h = None if hand is None else _array("hand", hand, (d,))
    # the common case, state and hand both sane, in one test
    both = h is not None and sane(np.concatenate((state, h)))
    state_ok = both or sane(state)
    p, v = (state[:d], state[d:]) if state_ok else (np.zeros(d), np.zeros(d))

    fault = ""
    if h is None:
        fault = "absent"
    elif not (both or sane(h)):
        h, fault = None, "not finite or insane"
    elif math.isfinite(now) and math.isfinite(stamp) and now - stamp > config.stale_after_s:
        h, fault = None, f"stale ({now - stamp:.3g} s old)"
    return StepInput(p, v, state_ok, h, h is not None, fault, belief, now, stamp)
