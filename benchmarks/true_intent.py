"""Telling a shared controller the simulated operator's TRUE intent, everything else as inferred.

:class:`TrueIntent` wraps a controller of ``psychic.control`` and hands it, at every step, the
online belief with its ``goal``, ``goal_index`` and ``goal_probs`` replaced by the operator's
intended goal (``goal_probs`` one-hot): the operator model, jumps, settledness, velocity and
time stamps stay the inferred ones (:class:`TrueIntentBelief` reads them from the belief).

The intent told at a step is the one that governs the operator's coming step. The simulated
operators judge their intent (reach, hesitate, dwell, the change of mind) at the start of each
step from the robot position they are shown; the wrapper makes that judgement first, with
``HandProcess.observe(p)`` on the very position ``p`` the loop is about to show the operator,
so the hand's own ``step`` finds it made and the operator's course is unchanged (direct
teleoperation wrapped is bitwise the same episode; tests/test_intent_oracle.py).

An unlisted goal (the ``unlisted-goal`` scene) is told as one more known goal, index K, with
probability 1: the controllers are told where the operator is going and that it is certain.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from psychic.sim import SimulatedOperator, make_controller, scene_config

import psychic

__all__ = [
    "TrueIntent", "TrueIntentBelief", "hand_truth", "noting", "operator_truth", "told", "told_controller",
    "true_intent_belief",
]  # fmt: skip


class TrueIntentBelief:
    """An online belief with ``goal``, ``goal_index`` and ``goal_probs`` replaced; every other
    attribute (``model``, ``jump``, ``settled``, ``velocity``, ``t``...) is read from ``inferred``
    (its deferred fields are computed only if a controller reads them, as before)."""

    __slots__ = ("goal", "goal_index", "goal_probs", "inferred")

    def __init__(self, inferred: Any, goal: np.ndarray, goal_index: int, goal_probs: np.ndarray) -> None:
        self.inferred, self.goal, self.goal_index, self.goal_probs = inferred, goal, goal_index, goal_probs

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inferred, name)


def true_intent_belief(belief: Any, goal: np.ndarray, index: int, n_goals: int) -> TrueIntentBelief:
    """``belief`` told the true goal: ``goal`` (D,) m, its ``index`` and a one-hot (n_goals,)."""
    probs = np.zeros(n_goals)
    probs[index] = 1.0
    return TrueIntentBelief(belief, np.array(goal, dtype=float), int(index), probs)


class TrueIntent:
    """A controller that steps ``build(first belief)`` on beliefs told the true intent.

    Parameters
    ----------
    build : callable
        ``build(belief) -> controller``, called at the first step (the MPC is built from the
        first belief's model, as the loops build it) and again after :meth:`reset`.
    truth : callable
        ``truth(p) -> (goal (D,), index)``: the operator's intended goal for the step about to
        run, given the robot position ``p`` (m) the operator will look at.
    n_goals : int
        Length of the one-hot ``goal_probs``.
    config : MPCConfig
        The inner controller's settings (the episode loop reads them before the first step).

    Attributes
    ----------
    told : list of TrueIntentBelief
        Every belief handed to the inner controller, in order (None where there was none).
    """

    def __init__(self, build: Callable, truth: Callable, n_goals: int, config: Any) -> None:
        self.build, self.truth, self.n_goals, self.config = build, truth, int(n_goals), config
        self.reset()

    def reset(self) -> None:
        self.inner: Any = None
        self.told: list[TrueIntentBelief | None] = []

    def step(self, robot_state, hand, belief=None, t=None, *, hand_t=None):
        p = np.asarray(robot_state, dtype=float)[: self.config.n_axes]
        goal, index = self.truth(p)
        told = None if belief is None else true_intent_belief(belief, goal, index, self.n_goals)
        self.told.append(told)
        if self.inner is None:
            self.inner = self.build(belief)
        return self.inner.step(robot_state, hand, told, t, hand_t=hand_t)

    @property
    def stats(self) -> dict[str, Any]:
        return {} if self.inner is None else self.inner.stats


def hand_truth(hand: psychic.HandProcess) -> Callable:
    """``truth(p)`` of a hand process: the goal it intends for the step it takes looking at ``p``."""

    def truth(p: np.ndarray) -> tuple[np.ndarray, int]:
        index = hand.observe(p).goal_index
        return hand.goals[index], index

    return truth


def operator_truth(operator: SimulatedOperator, scene: Any) -> Callable:
    """``truth(p)`` of the loop's simulated operator; the index is into ``scene.operator_goals``
    (the known goals first, an unlisted goal after them)."""

    def truth(p: np.ndarray) -> tuple[np.ndarray, int]:
        index = operator.process.observe(p).goal_index
        return scene.operator_goals[index], index

    return truth


def told_controller(name: str, scene: Any, operator: SimulatedOperator, config: Any = None) -> TrueIntent:
    """Controller ``name`` of the episode loop, told the true intent of ``operator`` in ``scene``
    (``config``: an ``MPCConfig`` whose other settings replace the defaults, as ``run_episode``'s)."""
    cfg = scene_config(scene, config)
    return TrueIntent(
        lambda belief: make_controller(name, cfg, None if belief is None else belief.model),
        operator_truth(operator, scene),
        scene.operator_goals.shape[0],
        cfg,
    )


def told(ctrl: Any, hand: psychic.HandProcess) -> TrueIntent:
    """The example's ``wrap`` hook: ``ctrl`` told the true intent of ``hand``."""
    return TrueIntent(lambda _: ctrl, hand_truth(hand), hand.goals.shape[0], ctrl.config)


def noting(hands: list) -> Callable:
    """A ``wrap`` hook that notes the run's hand process and changes nothing."""

    def wrap(ctrl: Any, hand: psychic.HandProcess) -> Any:
        hands.append(hand)
        return ctrl

    return wrap
