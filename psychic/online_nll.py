"""The NLL baseline refitted on a growing stream (:class:`psychic.OnlineInference`, ``model="nll"``).

The paper refits on all data at every sample. Here the :class:`psychic.NLLOperator` is refitted
every ``refit_every`` samples, warm-started from the previous fit (at most ``max_iter`` EM
iterations), with a cold fit beside it whenever the record has doubled (the better likelihood
is kept); the cost of a refit grows with the record, which is the baseline's nature.
"""

from __future__ import annotations

import numpy as np

from .exceptions import InsufficientDataError
from .linear import LinearOperator
from .nll import NLLOperator
from .trajectory import Trajectory

__all__ = ["StreamingNLL"]


class StreamingNLL:
    """Buffer the stream and refit the NLL baseline on it (module docstring).

    ``model`` is the latest fit as a :class:`psychic.LinearOperator`, or None before the first;
    ``estimator`` the :class:`psychic.NLLOperator` behind it; ``n_buffered`` the samples held.
    """

    def __init__(self, goals: np.ndarray, *, refit_every: int, max_iter: int, warm_start: bool) -> None:
        self.goals, self.refit_every, self.warm_start = goals, refit_every, warm_start
        self._nll = NLLOperator(warm_start=warm_start, max_iter=max_iter)
        self._cold_n = 0
        self._t: list[float] = []
        self._x: list[np.ndarray] = []
        self.model: LinearOperator | None = None

    @property
    def estimator(self) -> NLLOperator | None:
        return None if self.model is None else self._nll

    @property
    def n_buffered(self) -> int:
        return len(self._t)

    def update(self, t: float, x: np.ndarray) -> None:
        self._t.append(t)
        self._x.append(x.copy())
        if (len(self._t) - 1) % self.refit_every == 0 and len(self._t) > 1:
            self._refit()

    def _refit(self) -> None:
        if len(self._t) < max(self._nll.min_samples, 5 * self.goals.shape[0] + 1):
            return
        traj = Trajectory(np.asarray(self._t), np.asarray(self._x), goals=self.goals)
        try:
            self._nll.fit(traj)
            # A warm start can stay in the basin of an early, short-prefix fit: whenever the
            # record has doubled since the last cold fit, fit from scratch too and keep the
            # better likelihood (log2(T) cold fits in all).
            if self.warm_start and traj.n_samples >= 2 * self._cold_n:
                cold = NLLOperator(warm_start=True, max_iter=self._nll.max_iter).fit(traj)
                self._cold_n = traj.n_samples
                if cold.loglik_ > self._nll.loglik_:
                    self._nll = cold
            self.model = self._nll.to_linear()
        except InsufficientDataError:  # pragma: no cover - guarded by the length check
            pass
