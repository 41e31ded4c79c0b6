"""The calibrated goal belief: which known goal the hand is heading for, as probabilities.

Under the linear drift of the operator model, ``v = theta (g - X)``, a hand moving with velocity
``v`` implies the goal ``X + v / theta``, and a hand still on its way (the drift's gain rising,
a hesitation) implies a point between itself and the goal. So, given goal ``g_k``, the hand's
mean velocity over the last ``evidence_s`` seconds is modelled as ``u e_k + noise``: ``e_k`` the
unit vector from the hand to ``g_k``, the speed ``u`` uniform on ``[0, theta |g_k - X|]``
(with probability 0.1 on four times that, for hands faster than a linear drift), and the noise
isotropic Gaussian with the variance of a window mean of the hand's diffusion (estimated
causally from squared second differences, robustly) plus ``speed_floor**2``, the wander of a
hand that heads nowhere. Integrated over ``u`` the density is a difference of normal CDFs
(:func:`log_evidence`). Three things follow from it:

- motion toward a goal is evidence for it, and motion that noise explains counts little (the
  floor keeps postural sway from counting; a tremor averages out over the window: 5 mm to 2 cm
  at 5-8 Hz moves no goal's probability above 0.6);
- a hand at rest *at* a goal is evidence for that goal: only there is "no motion" the one speed
  the goal allows, while a distant goal spreads its density over a wide range of speeds;
- a hand held still away from every goal is little evidence (a slight preference for the
  nearer goals). A hand whose position wanders is moving, though, and its wander counts: 2 s
  of rest between the goals with diffusion sigma = 0.02 m/sqrt(s) take the most probable goal
  to 0.75 (median over seeds; 0.94 at most).

Overlapping windows are not independent, so each step adds ``dt / evidence_s`` of its window's
log-likelihood. Steps the jump detector flags are left out of the window (a jump is not
motion toward anything). The goal may change at any time: a hidden Markov model with a switch
rate ``hazard`` (1/s) to a uniformly drawn goal (its forward filter, O(K) per step) bounds the
confidence and lets the belief move on after a switch. ``evidence_s``, ``speed_floor`` and
``hazard`` were chosen on validation cohorts (seeds other than the study's) and on real recorded
hand motion (GunPoint's train split); on the study's cohort (``make_cohort(600)``, its 240
two-goal records) the expected calibration error over 10 bins is 0.013 offline, 0.014 online.

The strategy's label ``index`` moves to another goal only when that goal is the most probable
and holds more than half the probability (it starts at the goal nearest the hand), so three
nearly equal probabilities do not flip it. :class:`GoalBelief` is the per-sample core that the
offline :class:`psychic.GoalTracker` and the streaming :class:`psychic.OnlineInference` share;
:func:`belief_track` runs it over a whole record.
"""

from __future__ import annotations

import math
from collections import deque
from operator import add, sub
from typing import Any, NamedTuple

import numpy as np
from scipy.special import log_ndtr

try:  # numpy's einsum without its Python wrapper: the same computation (optimize is off)
    from numpy._core.multiarray import c_einsum
except ImportError:  # numpy < 2
    from numpy.core.multiarray import c_einsum

from .settle import SortedWindow, sum_like_numpy

__all__ = [
    "BELIEF_DEFAULTS",
    "BeliefDefaults",
    "BeliefTrack",
    "GoalBelief",
    "GoalEvidence",
    "belief_track",
    "log_evidence",
    "log_evidence_floats",
    "logaddexp",
]

_TAIL, _TAIL_FACTOR = 0.1, 4.0  # the share of hands faster than a linear drift, and how much
_CHI2_1_MEDIAN = 0.454936423119572  # median of chi-square with 1 dof: sigma^2 from a median
_MIN_EVIDENCE = 3  # second differences seen before motion counts as evidence
_MIN_NOISE = 5  # ... and before their median is the noise (until then the floor alone)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_NEAR, _LOG_FAST = math.log1p(-_TAIL), math.log(_TAIL)
_LOG2 = 0.693147180559945309417232121458176568  # numpy's NPY_LOGE2
_LOG_HALF = math.log(0.5)


def _log_ndtr_diff(hi: np.ndarray, lo: np.ndarray) -> np.ndarray:
    """``log(Phi(hi) - Phi(lo))`` for ``hi > lo``, accurate in both tails."""
    flip = lo > 0  # both in the upper tail: use the survival functions
    a = np.where(flip, log_ndtr(-lo), log_ndtr(hi))
    b = np.where(flip, log_ndtr(-hi), log_ndtr(lo))
    return a + np.log(-np.expm1(np.minimum(b - a, -1e-300)))


def _log_segment(v_par: np.ndarray, v_perp2: np.ndarray, c: np.ndarray, s: float) -> np.ndarray:
    """Log density (K,) of a velocity whose component along each goal's direction is ``v_par``
    and whose squared rest is ``v_perp2``, under ``u e_k + N(0, s^2 I)``, ``u ~ U[0, c_k]``; the
    constants shared by every goal are left out."""
    point = c <= 1e-6 * s  # the goal is (about) where the hand is: no motion allowed
    cc = np.where(point, 1.0, c)
    spread = _log_ndtr_diff(v_par / s, (v_par - cc) / s) - np.log(cc)
    still = -0.5 * (v_par / s) ** 2 - _HALF_LOG_2PI - math.log(s)
    return np.where(point, still, spread) - 0.5 * v_perp2 / s**2


def log_evidence(x: np.ndarray, v: np.ndarray, s: float, goals: np.ndarray, theta: float) -> np.ndarray:
    """Log-likelihood (K,) of the window mean velocity ``v`` (D,) (m/s) of a hand at ``x`` (D,)
    (m) under each known goal (K, D), with noise ``s`` (m/s) and drift rate ``theta`` (1/s);
    module docstring. Only differences between goals are meaningful."""
    r = goals - x
    dist = np.sqrt(np.einsum("kd,kd->k", r, r))
    e = np.divide(r, dist[:, None], out=np.zeros_like(r), where=dist[:, None] > 0)
    v_par = e @ v
    v_perp2 = np.maximum(float(v @ v) - v_par**2, 0.0)
    c = theta * dist
    k = c.shape[0]  # both speed ranges in one call: (near, fast) stacked
    both = _log_segment(np.tile(v_par, 2), np.tile(v_perp2, 2), np.concatenate([c, _TAIL_FACTOR * c]), s)
    return np.logaddexp(math.log1p(-_TAIL) + both[:k], math.log(_TAIL) + both[k:])


def logaddexp(x: float, y: float) -> float:
    """``np.logaddexp`` of two finite floats, bit for bit: numpy's formula, with the C library's
    ``exp`` and ``log1p`` that numpy's calls too."""
    if x == y:
        return x + _LOG2
    tmp = x - y
    if tmp > 0:
        return x + math.log1p(math.exp(-tmp))
    return y + math.log1p(math.exp(tmp))


def log_evidence_floats(
    x: np.ndarray, v: np.ndarray, vv: float, s: float, goals: np.ndarray, theta: float
) -> list[float]:
    """:func:`log_evidence` (``vv = float(v @ v)``) as a list, bit for bit, at a fraction of the
    cost: the elementwise steps in Python floats (each the same IEEE operation as numpy's), and
    each reduction or transcendental function (einsum, matmul, ``log_ndtr``, ``expm1``, ``log``)
    one numpy call over all goals and both speed ranges (their results do not depend on the
    batch an element is in)."""
    r = goals - x
    dist = np.sqrt(c_einsum("kd,kd->k", r, r))
    near = dist.tolist()
    if all(near):  # the hand on no goal (the where below leaves nothing out)
        e = r / dist[:, None]
    else:
        e = np.divide(r, dist[:, None], out=np.zeros_like(r), where=dist[:, None] > 0)
    v_par = e.dot(v).tolist()  # ndarray.dot: the BLAS call of @, without the matmul ufunc's overhead
    k = len(v_par)
    # Both speed ranges of every goal (near, then fast): _log_segment's steps element by element,
    # in one pass, with log_ndtr's arguments of _log_ndtr_diff (upper, then lower; both in the
    # upper tail, lo > 0, it takes the survival functions).
    c = [theta * dv for dv in near]
    c += [_TAIL_FACTOR * ci for ci in c]
    floor = 1e-6 * s  # c at most this: the goal is (about) where the hand is, no motion allowed
    cc, hi, upper, lower = [], [], [], []
    for i, vp in enumerate(v_par + v_par):  # (enumerate: zip's strict keyword costs more here)
        ci = c[i]
        cv = 1.0 if ci <= floor else ci
        h, lo = vp / s, (vp - cv) / s
        cc.append(cv)
        hi.append(h)
        if lo > 0:
            upper.append(-lo)
            lower.append(-h)
        else:
            upper.append(h)
            lower.append(lo)
    m = 2 * k
    # (the ufuncs take the lists as np.array would make them, without the extra call)
    ln = log_ndtr(upper + lower).tolist()
    gap = [d if d < -1e-300 else -1e-300 for d in map(sub, ln[m:], ln[:m])]  # b - a
    logs = np.log([-q for q in np.expm1(gap).tolist()] + cc).tolist()
    log_s, s2 = math.log(s), s**2
    out = []
    for i, vp in enumerate(v_par):  # each goal's near and fast range (i, j), and their logaddexp
        j = i + k
        h = hi[i]
        near_v = -0.5 * (h * h) - _HALF_LOG_2PI - log_s if c[i] <= floor else ln[i] + logs[i] - logs[m + i]
        h = hi[j]
        fast_v = -0.5 * (h * h) - _HALF_LOG_2PI - log_s if c[j] <= floor else ln[j] + logs[j] - logs[m + j]
        p2 = vv - vp * vp  # np.maximum(vv - v_par**2, 0.0) (the difference is never -0.0 here)
        rest = 0.5 * (p2 if p2 > 0.0 else 0.0) / s2
        out.append(logaddexp(_LOG_NEAR + (near_v - rest), _LOG_FAST + (fast_v - rest)))
    return out


class BeliefDefaults(NamedTuple):
    """The belief's parameters as chosen on validation cohorts and GunPoint's train split (module
    docstring); :class:`GoalBelief`, :class:`psychic.GoalTracker` and
    :class:`psychic.OnlineInference` take their defaults from :data:`BELIEF_DEFAULTS`."""

    theta: float = 4.0
    hazard: float = 1.0
    evidence_s: float = 0.25
    speed_floor: float = 0.05


BELIEF_DEFAULTS = BeliefDefaults()


class GoalEvidence(NamedTuple):
    """One reading of :class:`GoalBelief`: ``probs`` (K,) the calibrated goal probabilities,
    ``index`` the label (-1 without known goals), ``velocity`` (D,) the window mean velocity
    (m/s, jump steps left out) and ``reach`` (m) how far ahead of the hand the operator model
    allows a goal: ``max(|velocity|, speed_floor) / theta``."""

    probs: np.ndarray
    index: int
    velocity: np.ndarray
    reach: float


class GoalBelief:
    """The per-sample goal belief (module docstring): ``reset()``, then ``start(x)`` with the first
    hand position and ``update(x, d, dt, jump)`` after each step.

    Parameters
    ----------
    goals : (K, D) or None
        Known goals (m); None or K = 0 gives empty probabilities.
    n_axes : int
        D.
    theta : float
        Drift rate (1/s) of the linear drift that turns a velocity into the goal it implies.
    hazard : float
        Rate (1/s) at which the operator may switch to another goal.
    evidence_s : float
        Window (s) of the mean velocity; each step adds ``dt / evidence_s`` of its evidence.
    speed_floor : float
        Wander (m/s) of a hand that heads nowhere, added in quadrature to the noise.
    history : int
        Second differences per axis kept for the robust noise estimate.
    """

    def __init__(
        self,
        goals: np.ndarray | None,
        n_axes: int,
        *,
        theta: float = BELIEF_DEFAULTS.theta,
        hazard: float = BELIEF_DEFAULTS.hazard,
        evidence_s: float = BELIEF_DEFAULTS.evidence_s,
        speed_floor: float = BELIEF_DEFAULTS.speed_floor,
        history: int = 200,
    ) -> None:
        self.goals = np.zeros((0, n_axes)) if goals is None else goals
        self.n_axes, self.theta, self.hazard = n_axes, theta, hazard
        self.evidence_s, self.speed_floor, self.history = evidence_s, speed_floor, history
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        k = self.goals.shape[0]
        # Per-goal and per-axis state in Python floats: with a few goals and axes, numpy's
        # per-call overhead is most of the cost, and each elementwise operation is the same
        # IEEE one (reductions and transcendental functions stay numpy calls).
        self._logp = [-math.log(k)] * k if k else []
        self._steps: deque[tuple[float, float, list[float]]] = deque()  # (end time, dt, d)
        self._sum = [0.0] * self.n_axes
        self._time = 0.0
        self._noise = [SortedWindow(self.history) for _ in range(self.n_axes)]
        self._prev: tuple[list[float], float] | None = None  # the last non-jump step
        self._t = 0.0
        self.index = -1

    def _reading(self, velocity: np.ndarray, vv: float | None = None) -> GoalEvidence:
        vv = float(velocity @ velocity) if vv is None else vv
        speed = math.sqrt(vv)  # max(speed, speed_floor), as Python's max, without the call
        reach = (self.speed_floor if self.speed_floor > speed else speed) / self.theta
        # (np.exp takes the list as np.array would make it)
        return GoalEvidence(np.exp(self._logp), self.index, velocity, reach)

    def start(self, x: np.ndarray) -> GoalEvidence:
        """The first sample: the prior, labelled with the goal nearest the hand."""
        if self.goals.shape[0]:
            self.index = int(np.argmin(np.sum((self.goals - x) ** 2, axis=1)))
        return self._reading(np.zeros(self.n_axes))

    def noise_variance(self) -> float:
        """The hand's diffusion sigma^2 (m^2/s), averaged over axes (0 until it is known)."""
        n = len(self._noise[0].srt)  # (its list: SortedWindow's __len__ is a call)
        if n < _MIN_NOISE:
            return 0.0
        # np.mean of the medians (SortedWindow.median of each; the windows fill together, so they
        # share n): their numpy sum over the count
        lo, hi = (n - 1) // 2, n // 2
        medians = [0.5 * (w.srt[lo] + w.srt[hi]) for w in self._noise]
        return sum_like_numpy(medians) / len(self._noise) / _CHI2_1_MEDIAN

    def update(self, x: np.ndarray, d: np.ndarray | list[float], dt: float, jump: bool) -> GoalEvidence:
        """The hand at ``x`` (D,) (m) after the step ``d`` (D,) of ``dt`` seconds (an array, or a
        list of floats from a caller that has one); ``jump``: the jump detector flagged the step
        on some axis."""
        self._t += dt
        if not jump:
            ds = d if type(d) is list else d.tolist()
            if self._prev is not None:  # var(d_i - d_{i-1}) = sigma^2 (dt_i + dt_{i-1})
                last, last_dt = self._prev
                span = dt + last_dt
                for i, w in enumerate(self._noise):  # (enumerate and map: zip's strict keyword
                    diff = ds[i] - last[i]  # costs more than the arithmetic here)
                    w.push(diff * diff / span)
            self._prev = (ds, dt)
            self._steps.append((self._t, dt, ds))
            self._sum = list(map(add, self._sum, ds))
            self._time += dt
        # The window holds the steps that end within the last evidence_s seconds (the latest
        # non-jump step at least), whether or not the newest step was a jump.
        while len(self._steps) > 1 and self._steps[0][0] <= self._t - self.evidence_s + 1e-9:
            _, old_dt, old = self._steps.popleft()
            self._sum = list(map(sub, self._sum, old))
            self._time -= old_dt
        time = self._time
        velocity = np.array([a / time for a in self._sum]) if time > 0 else np.zeros(self.n_axes)
        vv = float(velocity.dot(velocity))  # the BLAS call of @, cheaper
        k = self.goals.shape[0]
        if not k:
            return self._reading(velocity, vv)
        h = -math.expm1(-self.hazard * dt)  # a switch within the step
        stay, switch = -self.hazard * dt, math.log(h / k)  # log(1 - h) = -hazard dt
        if time > 0 and len(self._noise[0].srt) >= _MIN_EVIDENCE:
            s = math.sqrt(self.noise_variance() / time + self.speed_floor**2)
            weight = dt / self.evidence_s
            weight = 1.0 if 1.0 < weight else weight  # min(weight, 1.0), as Python's min
            ev = log_evidence_floats(x, velocity, vv, s, self.goals, self.theta)
            logp = [logaddexp(stay + lp, switch) + weight * ev[i] for i, lp in enumerate(self._logp)]
        else:
            logp = [logaddexp(stay + lp, switch) for lp in self._logp]
        top = max(logp)  # normalise (scipy's logsumexp costs more than the rest here)
        total = sum_like_numpy(np.exp([lp - top for lp in logp]).tolist())
        norm = top + math.log(total)
        self._logp = logp = [lp - norm for lp in logp]
        top = max(logp)
        best = logp.index(top)  # the first largest, as np.argmax
        if best != self.index and top > _LOG_HALF:
            self.index = best
        return self._reading(velocity, vv)


class BeliefTrack(NamedTuple):
    """:class:`GoalBelief` over a record: ``probs`` (T, K), ``index`` (T,), ``velocity`` (T, D)
    (m/s) and ``reach`` (T,) (m), one row per sample."""

    probs: np.ndarray
    index: np.ndarray
    velocity: np.ndarray
    reach: np.ndarray


def belief_track(x: np.ndarray, dt: np.ndarray, jumps: np.ndarray, goals: Any, **params: Any) -> BeliefTrack:
    """Run :class:`GoalBelief` (``params`` its keyword parameters) over positions ``x`` (T, D)
    (m) with steps ``dt`` (T-1,) (s) and jump flags ``jumps`` (T-1, D)."""
    n, dim = x.shape
    core = GoalBelief(goals, dim, **params)
    rows = [core.start(x[0])]
    d = np.diff(x, axis=0)
    flagged = np.any(jumps, axis=1)
    rows += [core.update(x[i + 1], d[i], float(dt[i]), bool(flagged[i])) for i in range(n - 1)]
    k = core.goals.shape[0]
    return BeliefTrack(
        np.array([r.probs for r in rows]).reshape(n, k),
        np.array([r.index for r in rows]),
        np.array([r.velocity for r in rows]),
        np.array([r.reach for r in rows]),
    )
