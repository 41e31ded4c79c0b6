"""The belief of the online inference after a sample: the controller's input."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .kramers_moyal import KMSummary
from .operator import OperatorModel

__all__ = ["Belief"]


@dataclass(frozen=True, eq=False)
class Belief:
    """What the online inference believes after a sample: the controller's input.

    Attributes
    ----------
    t : float
        Time of the sample (s).
    n_samples : int
        Samples seen so far, this one included.
    goal : (D,)
        The strategy's goal (m): the known goal nearest the hand (``"nn"``), the known goal
        nearest the dynamic goal (``"det"``), the dynamic goal itself (``"disc"``).
    goal_index : int
        Index of ``goal`` among the known goals; -1 for a discovered goal or no known goals.
    goal_weights : (K,)
        Eq 13's softmax proximity weights over the known goals (of the dynamic goal; of the hand
        for ``"nn"``), summing to 1; shape (0,) without known goals. They rank the goals by
        distance; they are not a calibrated posterior (``goal_probs`` is).
    jump : (D,) bool
        A jump in the last step, per axis; ``synchronous``: on all axes at once.
    settled : float
        The combined settledness ``S_settled`` in [0, 1] that drives eq 13 (1: at rest), as
        :attr:`psychic.GoalTracker.settled_`; ``settled_axes`` (D,) the per-axis scores.
    velocity : (D,)
        Mean hand velocity over the settledness window (m/s).
    dynamic_goal : (D,)
        Eq 13's dynamic goal (m).
    km : KMSummary
        Causal windowed Kramers–Moyal moments and their eq 8–9 parameters, each (D,).
    model : OperatorModel
        The streamed operator model as a fitted model (:class:`psychic.SindyOperator` from the
        online coefficients, or the NLL baseline's law as a :class:`psychic.LinearOperator`):
        it can ``rollout``, ``predict`` and ``to_casadi``; every snapshot of one stream has the
        same ``casadi_structure()``, so a controller feeds its ``parameter_vector()`` to one
        parametric CasADi function.
    prediction : (D,)
        The model's MAP position ``horizon`` seconds ahead toward ``goal`` (m).
    horizon : float
        Prediction horizon (s).
    goal_probs : (K,)
        The calibrated goal probabilities over the known goals, the confidence a controller
        thresholds (:mod:`psychic.goal_belief`): evidence comes from motion toward a goal
        (beyond the hand's noise and sway) and from rest at a goal; when it says p the goal is
        right with frequency p (expected calibration error 0.014 over 10 bins on the study
        cohort's two-goal records).
        The same in every mode; goal-det's label is its majority goal. Shape (0,) without known
        goals (and by default, for a belief built by hand).
    km_moments : (4, D), optional
        The raw windowed moments ``M1, M2, M4, M6`` that ``km`` is computed from (eq 8–9), for
        code that collects them in bulk (:func:`psychic.online_km.km_summary` gives ``km`` from
        them); None for a belief built by hand.

    The online inference computes ``km``, ``model`` and ``prediction`` when they are first read
    (:meth:`deferred`), from the values of the sample's update: a loop that never reads them
    does not pay for them, and what it reads is what an eager belief would hold.
    """

    t: float
    n_samples: int
    goal: np.ndarray
    goal_index: int
    goal_weights: np.ndarray
    jump: np.ndarray
    synchronous: bool
    settled: float
    settled_axes: np.ndarray
    velocity: np.ndarray
    dynamic_goal: np.ndarray
    km: KMSummary = field(repr=False)
    model: OperatorModel = field(repr=False)
    prediction: np.ndarray = field(repr=False)
    horizon: float = 0.0
    goal_probs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    km_moments: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def deferred(cls, lazy: dict[str, Callable[[], Any]], values: dict[str, Any]) -> Belief:
        """A belief with the fields in ``lazy`` computed by their callables on first access
        (then kept), the others given in the dict ``values`` (trusted: no checks; a dict rather
        than keywords, which a call would pack into one first)."""
        obj = object.__new__(cls)
        state = obj.__dict__  # frozen: no __setattr__
        state.update(values)
        state["_lazy"] = dict(lazy)
        return obj

    def parts(self) -> tuple[dict[str, Callable[[], Any]], dict[str, Any]]:
        """(the callables of the fields not computed yet, the values): ``Belief.deferred(*b.parts())``
        is the same belief. The online inference's callables can be pickled, so a belief can be
        sent to another process without computing what the receiver may never read."""
        state = dict(self.__dict__)
        return dict(state.pop("_lazy", {})), state

    def __getstate__(self) -> dict[str, Any]:
        """Pickle and copy the computed values, never the callables."""
        for name in list(self.__dict__.get("_lazy", ())):
            getattr(self, name)
        return {k: v for k, v in self.__dict__.items() if k != "_lazy"}


class _Deferred:
    """A field that :meth:`Belief.deferred` may leave to a callable: computed on first read and
    kept in the belief's ``__dict__``. A non-data descriptor, so a value in the ``__dict__`` (an
    eager belief's, or one computed before) is found first and this is not called again: a
    belief needs no ``__getattr__``, whose failed lookup first would cost every read."""

    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, obj: Belief | None, cls: type | None = None) -> Any:
        if obj is None:
            return self
        name, state = self.name, obj.__dict__
        factory = state.get("_lazy", {}).get(name)
        if factory is None:
            if name in state:  # computed by another thread in the meantime
                return state[name]
            raise AttributeError(f"{type(obj).__name__!r} object has no attribute {name!r}")
        # Kept until the value is stored, so a concurrent reader computes it too (the same
        # value) instead of finding neither; the first stored value is the one every reader sees.
        value = state.setdefault(name, factory())
        state["_lazy"].pop(name, None)
        return value


for _name in ("km", "model", "prediction"):  # the fields a deferred belief computes when read
    setattr(Belief, _name, _Deferred(_name))
