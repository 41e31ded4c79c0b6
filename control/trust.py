"""How far the MPC trusts the operator's predicted hand: the prediction's own variance, the
errors its past predictions actually made, and the workspace.

The operator model behind the rollout is identified online from a few seconds of data, and in
closed loop the hand moves in response to the robot, which no hand model sees. Its predicted
variance (process noise and jumps) says nothing about either. So :class:`RolloutTrust` also
scores the predictions against what happened: every new hand sample is compared with what
each stored rollout predicted for its time, ``k`` steps ahead, and per horizon step and axis an
exponentially weighted mean of the squared error ``mse_k`` (time constant ``trust_memory_s``)
is kept. It starts at ``trust_prior_var``, and squared errors are clipped to it (the prior is
"not trusted at all"): a model earns trust by predicting well.

The trust of step k on axis d is

    tau_kd = s / (s + max(var_kd, mse_kd)),        s = config.track_var_scale,

and 0 from the first step at which the predicted mean leaves the workspace (a rollout that
leaves the box is not tracked beyond it: the operator steers the robot, which cannot follow).

Scoring runs on every control step. With ``native=True`` the regular case (every stored rollout
due at its age: samples at a steady rate) is one native function (:mod:`psychic.control.native`)
on the stored rollouts' times and due means (gathered by precomputed indices), the same IEEE
operations as the numpy code, which stays the reference and takes every other case.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .config import MPCConfig
from .function_cache import FunctionCache
from .native import native_function

__all__ = ["RolloutTrust"]


class RolloutTrust:
    """Empirical trust in the operator rollout (module docstring).

    Parameters
    ----------
    config : MPCConfig
        ``horizon``, ``dt``, ``workspace``, ``track_var_scale``, ``trust_prior_var`` and
        ``trust_memory_s``.
    native : bool
        Score regular samples with native code when it can be built here (module docstring;
        :attr:`native` says whether it was).
    """

    def __init__(self, config: MPCConfig, *, native: bool = False) -> None:
        self.n = config.horizon
        self.dt = config.dt
        self.scale = config.track_var_scale
        self.prior = config.trust_prior_var
        self.rate = 1.0 - math.exp(-config.dt / config.trust_memory_s)
        self.lo, self.hi = config.workspace_lo, config.workspace_hi
        self.d = config.n_axes
        # per ring position of the next rollout: the slots of the rollouts made 1..N samples ago
        ages = np.arange(1, self.n + 1)
        self._by_age = (np.arange(self.n)[:, None] - ages) % self.n
        self._ages, self._ages_f = ages, ages.astype(float)
        # row k holds mse_k (row 0 unused): a k-step error updates row k without an index shift
        self._mse = np.full((self.n + 1, self.d), self.prior)
        # the last N rollouts in a ring: their sample times (NaN: empty, never scored) and means
        # (filled in place by reset: the native scorer reads them where they are)
        self._times = np.full(self.n, np.nan)
        self._means = np.zeros((self.n, self.n + 1, self.d))
        self._scorer: _NativeScorer | None = None
        self.native_reason = "native=False"
        if native:
            self._use_native()
        self.reset()

    def _use_native(self) -> None:
        scorer = _NativeScorer(self)
        self._scorer, self.native_reason = (scorer, "") if scorer.native else (None, scorer.reason)

    @property
    def native(self) -> bool:
        """Whether regular samples are scored by native code (``native_reason`` says why not)."""
        return self._scorer is not None

    def __getstate__(self) -> dict:
        """Pickles and copies without the native scorer (bound to this object's arrays); it is
        formed again for the copy."""
        state = self.__dict__.copy()
        state["_scorer"] = None
        state["_wants_native"] = self._scorer is not None
        return state

    def __setstate__(self, state: dict) -> None:
        wants = state.pop("_wants_native", False)
        self.__dict__.update(state)
        if wants:
            self._use_native()

    def reset(self) -> None:
        """Forget the stored rollouts and the errors (back to the prior)."""
        self._mse.fill(self.prior)
        self._times.fill(np.nan)
        self._means.fill(0.0)
        self._next = 0
        self._last_t = -math.inf

    @property
    def mse(self) -> np.ndarray:
        """The scored mean squared errors ``mse_k`` (N, D) (m²), k = 1..N (a read-only view)."""
        view = self._mse[1:]
        view.flags.writeable = False
        return view

    def observe(self, t: float, hand: np.ndarray) -> None:
        """Score the stored rollouts against the hand sample ``hand`` (D,) taken at ``t`` (s).

        A sample is scored once (a repeated or older time stamp is ignored); a rollout made at
        ``t0`` is scored at step ``k = round((t - t0) / dt)`` when ``t`` is within a quarter step
        of ``t0 + k dt``.
        """
        if not math.isfinite(t) or t <= self._last_t:
            return
        self._last_t = t
        if self._scorer is not None and self._scorer.score(t, hand, self._next):
            return
        # The regular case: the rollout made k samples ago is due at its k-th step, for every k.
        # Then the rule below selects exactly these (|s - k| < 1/4 rounds s to k), each k once.
        slots = self._by_age[self._next]
        steps = (t - self._times[slots]) / self.dt
        if (np.abs(steps - self._ages_f) < 0.25).all():
            err = hand - self._means[slots, self._ages]
            rows = self._mse[1:]
            rows += self.rate * (np.minimum(err * err, self.prior) - rows)
            return
        steps = (t - self._times) / self.dt
        k = np.rint(steps)
        slots = ((np.abs(steps - k) < 0.25) & (k >= 1) & (k <= self.n)).nonzero()[0]
        if slots.size == 0:
            return
        k = k[slots].astype(np.intp)
        err = hand - self._means[slots, k]
        rows = self._mse[k]
        # an error beyond the prior's is no more untrusted than the prior: clipped, one wild
        # rollout of an unidentified model does not outlive the memory
        self._mse[k] = rows + self.rate * (np.minimum(err * err, self.prior) - rows)

    def remember(self, t: float, mean: np.ndarray) -> None:
        """Store the rollout ``mean`` (N+1, D) made from the hand sample taken at ``t`` (s)."""
        last = self._times[self._next - 1]
        if math.isfinite(t) and not t <= last:  # the first, or a newer sample (NaN compares False)
            self._times[self._next] = t
            self._means[self._next] = mean
            self._next = (self._next + 1) % self.n

    def trust(self, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
        """tau (N, D) in [0, 1] for the rollout ``mean``, ``var`` (N+1, D) (module docstring)."""
        tau = self.scale / (self.scale + np.maximum(var[1:], self._mse[1:]))
        m = mean[1:]
        # the row indices of the out-of-box entries, ascending (C order): the first is the step
        rows = ((m < self.lo) | (m > self.hi)).nonzero()[0]
        if rows.size:
            tau[rows[0] :] = 0.0
        return tau


def _score_function(n: int, d: int, dt: float, rate: float, prior: float) -> Any:
    """``trust_score(t, hand, times, due, mse) -> (regular, rows)``: the regular case of
    :meth:`RolloutTrust.observe` on the rollouts' times (N,) and due means (N, D) by age."""
    import casadi as ca

    sym = ca.SX.sym
    t, hand = sym("t"), sym("hand", d)
    times, due = sym("times", n), sym("due", d, n)  # column-major (D, N): C-ordered (N, D)
    mse = sym("mse", d, n)
    ages = ca.DM(np.arange(1.0, n + 1.0))
    # numpy's |(t - t_k) / dt - k| < 1/4 for every k, element by element
    regular = ca.sum1(ca.fabs((t - times) / dt - ages) < 0.25) == n
    err = ca.repmat(hand, 1, n) - due
    e2 = err * err
    # np.minimum(e2, prior): NaN stays NaN (fmin would give the prior)
    rows = mse + rate * (ca.if_else(e2 > prior, prior, e2) - mse)
    return ca.Function("trust_score", [t, hand, times, due, mse], [regular, rows])


# (N, D, dt, rate, prior) -> the native build of the scorer
_SCORERS = FunctionCache()


class _NativeScorer:
    """The regular case of :meth:`RolloutTrust.observe` as one native function: ``score(t, hand,
    next)`` updates the trust's errors in place and returns True when every stored rollout is
    due at its age, else changes nothing and returns False. The rollouts' times and due means
    are gathered by precomputed flat indices per ring position (one ``take`` each)."""

    def __init__(self, trust: RolloutTrust) -> None:
        n, d = trust.n, trust.d
        key = (n, d, trust.dt, trust.rate, trust.prior)
        build = _SCORERS.get(key, lambda: native_function(_score_function(*key)))
        self.native, self.reason = build.native, build.reason
        # per ring position: the slots of the rollouts made 1..N samples ago, and the flat
        # indices of their due means (slot s, step k: s * (N+1) * D + k * D + j)
        slots = trust._by_age
        steps = trust._ages[None, :, None] * d + np.arange(d)[None, None, :]
        self._slots = slots
        self._flat_due = (slots[:, :, None] * (n + 1) * d + steps).reshape(n, n * d)
        self._means = trust._means.view()  # a flat view (raises if it would need a copy):
        self._means.shape = (-1,)  # reset fills the ring in place
        self._times = trust._times
        self._inputs = [np.zeros(1), np.zeros(d), np.zeros(n), np.zeros(n * d)]
        self._regular, self._rows = np.zeros(1), np.zeros((n, d))
        self._target = trust._mse[1:]
        buffer, self._eval = build.function.buffer()
        for i, arr in enumerate([*self._inputs, self._target]):
            buffer.set_arg(i, memoryview(arr))
        buffer.set_res(0, memoryview(self._regular))
        buffer.set_res(1, memoryview(self._rows))
        self._buffer = buffer  # keeps the bound views alive

    def score(self, t: float, hand: np.ndarray, next_slot: int) -> bool:
        x = self._inputs
        x[0][0] = t
        x[1][:] = hand
        x[2][:] = self._times[self._slots[next_slot]]
        x[3][:] = self._means.take(self._flat_due[next_slot])
        self._eval()
        if not self._regular[0]:
            return False
        self._target[:] = self._rows
        return True
