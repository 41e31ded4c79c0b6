"""How much the robot assists, from what the online inference believes: :func:`arbitration`.

The arbitration level alpha weighs the MPC's goal term ``alpha Q ||p_k - g*||²`` against the
tracking of the operator's predicted hand. It is a product of factors in [0, 1],

    alpha = alpha_max * ramp(confidence) * jump_factor * motion_factor * yield_factor,

so any one of them can take the assistance away and none can push it above ``alpha_max``.

The one piece of state is the memory of the last jump (:class:`JumpMemory`): its time and the
share of alpha it removed. It is passed in and handed back, so the function itself is pure.
"""

from __future__ import annotations

import math
import operator
from typing import Any, NamedTuple

import numpy as np

from .config import MPCConfig

__all__ = ["NO_JUMP", "Arbitration", "JumpMemory", "arbitration", "confidence_ramp", "goal_probabilities"]


class JumpMemory(NamedTuple):
    """The last jump: its time ``t`` (s; -inf for none) and the share ``depth`` of alpha it removed."""

    t: float
    depth: float


NO_JUMP = JumpMemory(-math.inf, 0.0)
# numpy's float64 and bool dtypes are single objects: identity tests are enough
_F64, _BOOL = np.dtype(np.float64), np.dtype(np.bool_)


class Arbitration(NamedTuple):
    """The arbitration level and its inputs; ``goal`` (D,) is None when nothing is assisted."""

    alpha: float
    goal: np.ndarray | None
    confidence: float
    ramp: float
    jump_factor: float
    motion_factor: float
    yield_factor: float
    reason: str
    memory: JumpMemory


def _clamp01(x: float) -> float:
    """``min(max(x, 0.0), 1.0)`` with the builtins' choices (the first argument on a tie, NaN
    kept), as two comparisons: the builtins' calls cost more than the rest of a factor."""
    x = 0.0 if 0.0 > x else x
    return 1.0 if 1.0 < x else x


def confidence_ramp(confidence: float, lo: float, hi: float) -> float:
    """0 below ``lo``, 1 above ``hi``, linear between; 0 for a non-finite confidence."""
    if not math.isfinite(confidence):
        return 0.0
    return _clamp01((confidence - lo) / (hi - lo))


def _finite(value: Any, d: int) -> list[float] | None:
    """``value`` as D finite floats, or None (D is small: Python floats are faster here)."""
    if type(value) is np.ndarray and value.dtype is _F64 and value.shape == (d,):
        out = value.tolist()  # the common case, without a conversion
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return None
        if arr.shape != (d,):
            return None
        out = arr.tolist()
    return out if all(map(math.isfinite, out)) else None


def _scalar(value: Any, default: float) -> float:
    if type(value) is float:  # the common case
        return value if math.isfinite(value) else default
    try:
        v = float(value)
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


def _none(reason: str, memory: JumpMemory, confidence: float = 0.0) -> Arbitration:
    return Arbitration(0.0, None, confidence, 0.0, 1.0, 1.0, 1.0, reason, memory)


def goal_probabilities(belief: Any) -> Any:
    """The belief's probabilities over the known goals: its calibrated ``goal_probs`` (K,) when it
    has them (non-empty), else its ``goal_weights`` (eq 13's proximity weights, which rank the
    goals)."""
    probs = getattr(belief, "goal_probs", None)
    if probs is None or (probs.size == 0 if type(probs) is np.ndarray else np.size(probs) == 0):
        return getattr(belief, "goal_weights", ())
    return probs


def _jump_memory(belief: Any, config: MPCConfig, memory: JumpMemory, t_belief: float) -> JumpMemory:
    """The memory after ``belief``: a jump flagged at a newer time replaces or deepens it."""
    jump = getattr(belief, "jump", None)
    if type(jump) is np.ndarray and jump.dtype is _BOOL and jump.shape == (config.n_axes,):
        jump = jump.tolist()  # the common case: D booleans, finite by their type
    else:
        jump = _finite(jump, config.n_axes)
    if jump is None or not any(jump) or not math.isfinite(t_belief) or t_belief <= memory.t:
        return memory
    depth = config.sync_jump_depth if bool(getattr(belief, "synchronous", False)) else config.jump_depth
    left = memory.depth * math.exp(-(t_belief - memory.t) / config.jump_recovery_s)
    return JumpMemory(t_belief, left if left > depth else depth)  # max(depth, left)


def _confidence(belief: Any, config: MPCConfig, settled: float) -> tuple[float, float, str]:
    """(confidence, ramp, reason when it is 0) for a known or a discovered goal."""
    index = getattr(belief, "goal_index", -1)
    if type(index) is not int:
        try:
            index = int(index)
        except (TypeError, ValueError):
            return 0.0, 0.0, "goal_index not an integer"
    if index < 0:
        if not math.isfinite(settled) or settled <= config.disc_settled:
            return (settled if math.isfinite(settled) else 0.0), 0.0, "discovered goal not settled"
        return settled, confidence_ramp(settled, config.disc_settled, 1.0), ""
    probs = goal_probabilities(belief)
    if type(probs) is np.ndarray and probs.dtype is _F64 and probs.ndim == 1:
        weights = probs.tolist()  # the common case, without a conversion
    else:
        try:
            weights = np.asarray(probs, dtype=float).reshape(-1).tolist()
        except (TypeError, ValueError):
            weights = []
    if not weights or not all(map(math.isfinite, weights)):
        return 0.0, 0.0, "goal weights missing or not finite"
    top = sorted(weights, reverse=True)
    if config.confidence == "top":
        confidence = top[0]
    else:
        confidence = top[0] - (top[1] if len(top) > 1 else 0.0)
    ramp = confidence_ramp(confidence, *config.confidence_ramp)
    return confidence, ramp, "" if ramp > 0 else "low confidence"


def arbitration(
    belief: Any,
    config: MPCConfig,
    *,
    hand: np.ndarray | None = None,
    robot: np.ndarray | None = None,
    memory: JumpMemory = NO_JUMP,
    t: float | None = None,
) -> Arbitration:
    """Arbitration level alpha in [0, ``config.alpha_max``] from a :class:`psychic.Belief`.

    Parameters
    ----------
    belief : psychic.Belief or None
        Read: ``goal`` (D,), ``goal_index``, ``goal_probs`` (K,) when it has them (else
        ``goal_weights`` (K,)), ``jump`` (D,),
        ``synchronous``, ``settled`` (in [0, 1]), ``velocity`` (D,) (m/s) and ``t`` (s).
        None, or a belief whose goal or weights are not finite, gives alpha = 0.
    config : MPCConfig
    hand : (D,), optional
        The current hand position (m) for the yield test; without it (and without ``robot``)
        the direction to the goal is unknown and the operator is not taken to move against it.
    robot : (D,), optional
        The robot's position (m). When given, the yield test measures the hand's motion against
        the direction from the robot to the goal: the operator steers the robot, so a hand
        moving against where the assistance takes the robot opposes it, wherever the hand is.
    memory : JumpMemory
        The previous call's ``memory``: the jump-recovery state.
    t : float, optional
        Now (s); default ``belief.t``.

    Returns
    -------
    Arbitration
        ``alpha``, the assisted ``goal`` (or None), the factors, a ``reason`` when alpha is 0,
        and the updated ``memory``.

    Notes
    -----
    - **Confidence**: for a known goal (``goal_index >= 0``) the margin p1 - p2 between the two
      largest goal weights (``config.confidence="margin"``; one known goal has margin p1) or
      the top weight p1 (``"top"``), through the linear ``confidence_ramp`` (lo, hi). It is a
      ramp on the weights, not a switch on the argmax.
    - **Discovered goal** (``goal_index == -1``): assisted only when settledness exceeds
      ``disc_settled``; the ramp rises from 0 there to 1 at full settledness.
    - **Workspace**: a goal outside ``config.workspace`` is never assisted toward.
    - **Jumps**: a jump at time t_j removes ``jump_depth`` of alpha (``sync_jump_depth`` for a
      synchronous one), recovering as ``1 - depth exp(-(t - t_j) / jump_recovery_s)``; a new
      jump keeps the larger of its depth and what is left of the previous one.
    - **Motion**: ``1 - motion_depth (1 - settled) min(|velocity| / fast_speed, 1)``: an
      unsettled, fast hand is still deciding.
    - **Yield**: with c the cosine between the hand's velocity and the direction to the goal
      (from the robot when ``robot`` is given, else from the hand),
      ``1 - max(-c, 0) min(|velocity| / yield_speed, 1)``: moving away from the goal yields.
    """
    if belief is None:
        return _none("no belief", memory)
    d = config.n_axes
    t_belief = _scalar(getattr(belief, "t", None), math.nan)
    now = _scalar(t, math.nan) if t is not None else t_belief

    # the jump memory first: a jump counts even when there is nothing to assist
    memory = _jump_memory(belief, config, memory, t_belief)
    if memory.depth == 0:
        jump_factor = 1.0
    elif math.isfinite(now):
        since = now - memory.t
        since = 0.0 if 0.0 > since else since  # max(since, 0.0)
        jump_factor = 1.0 - memory.depth * math.exp(-since / config.jump_recovery_s)
    else:  # no clock: take the jump as just happened
        jump_factor = 1.0 - memory.depth

    goal_list = _finite(getattr(belief, "goal", None), d)
    if goal_list is None:
        return _none("goal not finite", memory)
    lo, hi = config.workspace
    for x, a, b in zip(goal_list, lo, hi, strict=True):
        if not a <= x <= b:
            return _none("goal outside the workspace", memory)
    goal = np.array(goal_list)
    settled = _scalar(getattr(belief, "settled", None), math.nan)
    confidence, ramp, reason = _confidence(belief, config, settled)
    if ramp == 0:
        return _none(reason, memory, confidence)

    velocity = _finite(getattr(belief, "velocity", None), d)
    speed = math.hypot(*velocity) if velocity is not None else 0.0
    unsettled = 1.0 - _clamp01(settled) if math.isfinite(settled) else 1.0
    fast = speed / config.fast_speed
    motion_factor = 1.0 - config.motion_depth * unsettled * (1.0 if 1.0 < fast else fast)  # min(fast, 1)

    yield_factor = 1.0
    origin = _finite(robot, d) if robot is not None else None
    if origin is None:
        origin = _finite(hand, d) if hand is not None else None
    if origin is not None and velocity is not None and speed > 0:
        to_goal = list(map(operator.sub, goal_list, origin))
        dist = math.hypot(*to_goal)
        if dist > 0:
            against = -sum(map(operator.mul, velocity, to_goal)) / (speed * dist)  # -cos
            quick = speed / config.yield_speed
            # 1 - max(-cos, 0) min(speed / yield_speed, 1)
            yield_factor = 1.0 - (0.0 if 0.0 > against else against) * (1.0 if 1.0 < quick else quick)
            if not math.isfinite(yield_factor):  # speed or distance beyond float range: no direction
                yield_factor = 0.0  # and no assistance

    alpha = config.alpha_max * ramp * jump_factor * motion_factor * yield_factor
    if math.isfinite(alpha):  # min(max(alpha, 0.0), alpha_max)
        alpha = 0.0 if 0.0 > alpha else alpha
        alpha = config.alpha_max if config.alpha_max < alpha else alpha
    else:
        alpha = 0.0
    if alpha == 0:
        why = (
            "alpha_max is 0" if config.alpha_max == 0 else "yielded" if yield_factor == 0 else "after a jump"
        )
        return Arbitration(0.0, None, confidence, ramp, jump_factor, motion_factor, yield_factor, why, memory)
    return Arbitration(alpha, goal, confidence, ramp, jump_factor, motion_factor, yield_factor, "", memory)
