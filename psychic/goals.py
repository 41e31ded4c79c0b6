"""Goal detection and discovery (paper eq 11–13): nearest goal, goal-det and goal-disc.

Settledness (eq 11–12). Over a causal window of ``window`` seconds the drift signal-to-noise
ratio ``R = |mean(v)| / std(v)`` of the hand velocity ``v`` is large while the hand travels and
small while it lingers. With a robust centre and spread (median and MAD, the MAD floored) of the
steps that look settled, ``S_settled = (1 + erf((c - R) / (sqrt(2) MAD))) / 2`` where ``c`` is the
pure-diffusion null's 95th percentile of ``R`` plus two MADs; ``S_move = 1 - S_settled``.
``S_jump`` is the jump detector's flag.

The dynamic goal (eq 13), integrated at the sample rate from ``g_0 = X_0``::

    g' = xi1 S_settled (X - g) + xi2 S_move v_dir + xi3 S_jump sigma_b v_dir δ(t - t_jump)
         + xi4 S_move sum_k w_k (g_k - g),        w = softmax(-|g - g_k| / proximity)

settles on the hand where it lingers (xi1, 1/s), runs ahead along the motion direction ``v_dir``
(xi2, m/s), is pushed along the motion by the estimated jump size over a step with a detected
jump (xi3, 1/s; ``S_jump`` is 1 on that step), and is drawn toward the known
goals it approaches (xi4, 1/s). The two linear pulls are integrated exactly over each step
(:func:`goal_step`), so no choice of xi overshoots. Strategies: ``"nn"`` is the known goal
nearest to the hand (the baseline); ``"det"`` the known goal nearest to the dynamic goal;
``"disc"`` the dynamic goal itself, labelled with a known goal within ``match_radius`` and
``-1`` (discovered) otherwise.

:func:`goal_step` and :class:`SettledScore` are the per-sample core that the offline
:class:`GoalTracker` and the streaming :class:`psychic.OnlineInference` share.
:func:`psychic.goal_dynamics.fit_goal_dynamics` fits the xi by SINDy (paper Table II).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np
from scipy.special import chdtri, erf

from ._base import Estimator
from ._validation import as_array, as_choice, as_positive, check_fitted
from .exceptions import ValidationError
from .trajectory import Trajectory, check_trajectory, nearest_goal_index

__all__ = [
    "DEFAULT_XI",
    "GOAL_MODES",
    "GoalTracker",
    "Settled",
    "SettledScore",
    "SortedWindow",
    "goal_features",
    "goal_step",
    "settledness",
]

GOAL_MODES = ("nn", "det", "disc")
DEFAULT_XI = (8.0, 8.0, 8.0, 8.0)  # equal weights; the common value chosen on validation seeds (README)
_MAD = 1.482602218505602
_NULL95_1D = float(np.sqrt(chdtri(1, 0.05)))


def _check_xi(xi: Any) -> np.ndarray:
    xi = as_array("xi", xi, shape=(4,))
    if np.any(xi < 0):
        raise ValidationError(f"xi: expected four non-negative weights, got {xi.tolist()}")
    return xi


# ----------------------------------------------------------------------------- settledness
def _snr(mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drift signal-to-noise ratios: combined over axes (...,) and per axis (..., D)."""
    speed = np.linalg.norm(mean, axis=-1)
    spread = np.sqrt(var.sum(axis=-1) / var.shape[-1])
    tiny = 1e-12 + 1e-9 * np.max(spread, initial=0.0)
    per_axis = np.abs(mean) / (np.sqrt(var) + tiny)
    return speed / (spread + tiny), per_axis


def _robust(ref: np.ndarray, mad_floor: float) -> tuple[float, float]:
    med = float(np.median(ref))
    mad = _MAD * float(np.median(np.abs(ref - med)))
    return med, max(mad, mad_floor * max(med, 1e-12), 1e-12)


def _s_settled(r: Any, null95: Any, mad: Any) -> np.ndarray:
    """Eq 12 with its centre at the null's 95th percentile plus two MADs (module docstring)."""
    centre = np.asarray(null95) + 2.0 * np.asarray(mad)
    return 0.5 * (1.0 + erf((centre - np.asarray(r)) / (np.sqrt(2.0) * np.asarray(mad))))


def settledness(
    traj: Trajectory, window: float = 0.5, mad_floor: float = 0.05, *, per_axis: bool = False
) -> np.ndarray:
    """``S_settled`` (T,) in [0, 1] (or (T, D) per axis) from the windowed drift SNR (eq 11–12).

    The robust centre and spread are those of the steps that look settled under a
    pure-diffusion null (``R`` below its null 95th percentile ``sqrt(chi2_D(0.95) / n_window)``)
    over the whole record, so a record that is mostly dwelling does not put half of its
    dwelling below ``S_settled = 0.5``; with fewer than five such steps, of all steps.
    """
    from ._windows import window_bounds, window_sum

    v = traj.increments / traj.dt[:, None]
    a, b = window_bounds(traj.t[1:], window, "causal", min_count=3)
    n_w = (b - a)[:, None].astype(float)
    mean = window_sum(v, a, b) / n_w
    var = np.maximum(window_sum(v**2, a, b) / n_w - mean**2, 0.0)
    r, r_axes = _snr(mean, var)
    if per_axis:
        null95 = _NULL95_1D / np.sqrt(n_w)
        out = np.empty_like(r_axes)
        for k in range(r_axes.shape[1]):
            calm = r_axes[:, k] <= null95[:, 0]
            _, mad = _robust(r_axes[calm, k] if calm.sum() >= 5 else r_axes[:, k], mad_floor)
            out[:, k] = _s_settled(r_axes[:, k], float(np.median(null95)), mad)
        return np.vstack([out[:1], out])
    null95 = np.sqrt(chdtri(traj.n_axes, 0.05) / n_w[:, 0])
    calm = r <= null95
    _, mad = _robust(r[calm] if calm.sum() >= 5 else r, mad_floor)
    s = _s_settled(r, float(np.median(null95)), mad)
    return np.concatenate([[s[0]], s])  # sample 0 inherits the first step's value


class SortedWindow:
    """The last ``size`` values kept sorted: median, MAD and tail counts by bisection.

    Each :meth:`push` is O(size) at most (a list insertion), independent of how many values
    have passed through; the streaming jump detector and :class:`SettledScore` use it.
    """

    __slots__ = ("_robust", "order", "size", "srt")

    def __init__(self, size: int) -> None:
        self.size = size
        self.order: deque[float] = deque()
        self.srt: list[float] = []
        self._robust: tuple[float, float] | None = None

    def __len__(self) -> int:
        return len(self.srt)

    def push(self, v: float) -> None:
        self.order.append(v)
        bisect.insort(self.srt, v)
        if len(self.order) > self.size:
            self.srt.pop(bisect.bisect_left(self.srt, self.order.popleft()))
        self._robust = None

    def median_mad(self) -> tuple[float, float]:
        """Median and normal-consistent MAD (``1.4826 median|v - median|``) of the window."""
        if self._robust is None:
            self._robust = self._median_mad()
        return self._robust

    def _median_mad(self) -> tuple[float, float]:
        a = np.asarray(self.srt)
        n = a.size
        med = 0.5 * (a[(n - 1) // 2] + a[n // 2])
        dev = np.abs(a - med)
        lo, hi = (n - 1) // 2, n // 2
        part = np.partition(dev, (lo, hi))
        return float(med), _MAD * 0.5 * float(part[lo] + part[hi])

    def tail_count(self, v: float) -> int:
        """Window values at least as extreme as ``v`` on its side (``v`` itself included)."""
        left = bisect.bisect_right(self.srt, v)
        right = len(self.srt) - bisect.bisect_left(self.srt, v)
        return min(left, right)


class Settled(NamedTuple):
    """One streaming settledness reading: ``score`` the combined ``S_settled`` (1 = at rest),
    ``axes`` (D,) the per-axis scores, ``direction`` (D,) the unit motion direction and
    ``velocity`` (D,) the window's mean velocity (m/s)."""

    score: float
    axes: np.ndarray
    direction: np.ndarray
    velocity: np.ndarray


class SettledScore:
    """Causal, constant-cost settledness: the streaming form of :func:`settledness`.

    The streaming protocol of :class:`psychic.OnlineInference`: ``reset()`` and
    ``update(t, x) -> Settled`` with the hand position ``x`` (D,) at time ``t`` (s). Keeps the
    velocity sums of the last ``window`` seconds and a sorted history of the last ``history``
    calm SNR values (their median and MAD), so each update costs O(history) at most,
    independent of the stream's length. The first sample reads as settled.
    """

    def __init__(self, n_axes: int, window: float = 0.5, mad_floor: float = 0.05, history: int = 400):
        self.n_axes, self.window, self.mad_floor, self.history = n_axes, window, mad_floor, history
        self._null_d = float(np.sqrt(chdtri(n_axes, 0.05)))
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        d = self.n_axes
        self._steps: deque[tuple[float, np.ndarray]] = deque()
        self._sum = np.zeros(d)
        self._sum2 = np.zeros(d)
        self._calm = SortedWindow(self.history)  # calm SNR values, combined
        self._calm_axes = [SortedWindow(self.history) for _ in range(d)]
        self._last: tuple[float, np.ndarray] | None = None

    def _mad(self, store: SortedWindow, fallback: float) -> float:
        if len(store) < 5:
            return max(self.mad_floor * max(fallback, 1e-12), 1e-12)
        med, mad = store.median_mad()
        return max(mad, self.mad_floor * max(med, 1e-12), 1e-12)

    def update(self, t: float, x: np.ndarray) -> Settled:
        """Add the hand position ``x`` (D,) (m) at time ``t`` (s), after the previous sample."""
        last, self._last = self._last, (t, x)
        if last is None:
            zero = np.zeros(self.n_axes)
            return Settled(1.0, np.ones(self.n_axes), zero, zero)
        v = (x - last[1]) / (t - last[0])
        self._steps.append((t, v))
        self._sum += v
        self._sum2 += v * v
        # Same window as window_bounds(..., "causal", min_count=3): within `window`, at least 3.
        while len(self._steps) > 3 and self._steps[0][0] <= t - self.window + 1e-9:
            _, old = self._steps.popleft()
            self._sum -= old
            self._sum2 -= old * old
        n = len(self._steps)
        mean = self._sum / n
        var = np.maximum(self._sum2 / n - mean**2, 0.0)
        r, r_axes = _snr(mean, var)
        r = float(r)
        root_n = math.sqrt(n)
        null95 = self._null_d / root_n
        if r <= null95:
            self._calm.push(r)
        s = _s_settled_scalar(r, null95, self._mad(self._calm, r))
        null1 = _NULL95_1D / root_n
        s_axes = np.empty_like(r_axes)
        for k, (store, rk) in enumerate(zip(self._calm_axes, r_axes.tolist(), strict=True)):
            if rk <= null1:
                store.push(rk)
            s_axes[k] = _s_settled_scalar(rk, null1, self._mad(store, rk))
        speed = math.sqrt(float(mean @ mean))
        v_dir = mean / speed if speed > 0 else np.zeros_like(mean)
        return Settled(s, s_axes, v_dir, mean)


def _s_settled_scalar(r: float, null95: float, mad: float) -> float:
    """:func:`_s_settled` for one value, in Python floats."""
    return 0.5 * (1.0 + math.erf((null95 + 2.0 * mad - r) / (math.sqrt(2.0) * mad)))


# ----------------------------------------------------------------------------- eq 13
def _softmax_weights(g: np.ndarray, goals: np.ndarray, proximity: float) -> np.ndarray:
    dist = np.linalg.norm(g - goals, axis=1)
    w = np.exp(-(dist - dist.min()) / proximity)
    return w / w.sum()


def goal_features(
    g: np.ndarray, x: np.ndarray, v_dir: np.ndarray, s_set: float, leap: float, goals: Any, proximity: float
) -> np.ndarray:
    """The four eq-13 terms (D, 4) at the dynamic goal ``g``: the rate is ``features @ xi``.

    Columns: ``S_settled (X - g)``, ``S_move v_dir``, ``S_jump sigma_b v_dir`` (``leap`` is
    ``S_jump sigma_b``, m) and ``S_move sum_k w_k (g_k - g)``.
    """
    s_move = 1.0 - s_set
    pull = np.zeros_like(g)
    if goals is not None:
        w = _softmax_weights(g, goals, proximity)
        pull = w @ goals - g
    return np.column_stack([s_set * (x - g), s_move * v_dir, leap * v_dir, s_move * pull])


def goal_step(
    g: np.ndarray,
    x: np.ndarray,
    v_dir: np.ndarray,
    s_set: float,
    leap: float,
    goals: np.ndarray | None,
    xi: np.ndarray,
    proximity: float,
    dt: float,
) -> np.ndarray:
    """One sample of eq 13: the dynamic goal after ``dt`` seconds.

    ``leap`` is ``S_jump sigma_b`` (m): the estimated jump size on a step with a jump, else 0.
    The linear pulls toward the hand (``a = xi1 S_settled``) and toward the weighted known goals
    (``b = xi4 S_move``) are integrated exactly with the rest held over the step:
    ``g + phi(k dt) (a (X - g) + b (gbar - g) + (xi2 S_move + xi3 S_jump sigma_b) v_dir)`` with
    ``k = a + b`` and ``phi = (1 - exp(-k dt)) / k``.
    """
    f = goal_features(g, x, v_dir, s_set, leap, goals, proximity)
    k = xi[0] * s_set + (xi[3] * (1.0 - s_set) if goals is not None else 0.0)
    phi = -np.expm1(-k * dt) / k if k * dt > 1e-12 else dt
    return g + phi * (f @ xi)


def _label(mode: str, x: np.ndarray, g: np.ndarray, goals: np.ndarray | None, radius: float) -> np.ndarray:
    """Goal indices of the strategy for points x (n, D) and dynamic goals g (n, D)."""
    if mode == "nn":
        return nearest_goal_index(x, goals)
    if mode == "det":
        return nearest_goal_index(g, goals)
    if goals is None:
        return np.full(g.shape[0], -1)
    near = nearest_goal_index(g, goals)
    return np.where(np.linalg.norm(g - goals[near], axis=1) <= radius, near, -1)


class GoalTracker(Estimator):
    """Goal strategies of the paper: NN, goal-det, goal-disc (module docstring).

    Parameters
    ----------
    mode : {"nn", "det", "disc"}
    xi : sequence of 4 floats
        ``(xi1, xi2, xi3, xi4)`` of eq 13: settling pull (1/s), run-ahead speed (m/s), jump push
        (1/s), known-goal attraction (1/s). Equal by default; :func:`fit_goal_dynamics`
        fits them.
    window : float
        Window (s) of the settledness statistic and of the motion direction.
    proximity : float
        Length scale (m) of the softmax proximity weights.
    match_radius : float
        ``"disc"``: a dynamic goal within this distance (m) of a known goal takes its label.
    min_dwell : float
        ``"disc"``: shortest settled stretch (s) that makes a discovered goal.
    jumps : (T-1, D) bool, optional
        Precomputed jump flags; by default a :class:`psychic.JumpDetector` is fitted.
    jump_size : (D,) float, optional
        Jump sizes sigma_b (m) with precomputed ``jumps``; from the detector's fit otherwise.

    Attributes
    ----------
    goal_ : (T, D) inferred goal per sample (m).
    goal_index_ : (T,) index into the known goals, -1 for a discovered goal.
    dynamic_goal_ : (T, D) the eq-13 dynamic goal.
    settled_ : (T,) S_settled.
    direction_ : (T-1, D) unit motion direction per step.
    jumps_ : (T-1, D) the jump flags used.
    n_switches_ : number of changes of ``goal_index_``.
    discovered_ : (M, D) settled goals not in the known set (``"disc"``; else empty).
    """

    def __init__(
        self,
        mode: str = "det",
        *,
        xi: Any = DEFAULT_XI,
        window: float = 0.5,
        proximity: float = 0.1,
        match_radius: float = 0.05,
        min_dwell: float = 0.5,
        jumps: Any = None,
        jump_size: Any = None,
    ) -> None:
        self.mode = mode
        self.xi = xi
        self.window = window
        self.proximity = proximity
        self.match_radius = match_radius
        self.min_dwell = min_dwell
        self.jumps = jumps
        self.jump_size = jump_size

    def fit(self, traj: Trajectory) -> GoalTracker:
        mode = as_choice("mode", self.mode, GOAL_MODES)
        xi = _check_xi(self.xi)
        window = as_positive("window", self.window)
        proximity = as_positive("proximity", self.proximity)
        radius = as_positive("match_radius", self.match_radius)
        min_dwell = as_positive("min_dwell", self.min_dwell, allow_zero=True)
        traj = check_trajectory(traj, min_samples=13)
        goals = traj.goals
        if mode in ("nn", "det") and goals is None:
            raise ValidationError(f"traj: mode {mode!r} needs known goals (traj.goals); 'disc' works without")
        jumps, jump_size = self._jumps(traj)
        inp = _inputs(traj, window, jumps, jump_size)
        settled, direction = inp.settled, inp.direction
        g = _integrate(inp, xi, proximity)
        idx = _label(mode, traj.x, g, goals, radius)
        self.dynamic_goal_ = g
        self.settled_ = settled
        self.direction_ = direction
        self.jumps_ = jumps
        self.goal_ = g.copy() if mode == "disc" else goals[idx]
        self.goal_index_ = idx
        self.n_switches_ = int(np.count_nonzero(np.diff(idx)))
        self.discovered_ = (
            _discover(traj, settled, goals, radius, min_dwell)
            if mode == "disc"
            else np.zeros((0, traj.n_axes))
        )
        self.n_features_in_ = traj.n_axes
        return self

    def _jumps(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        if self.jumps is None:
            from .jumps import JumpDetector

            det = JumpDetector().fit(traj)
            return det.jumps_, det.jump_size_
        jumps = as_array("jumps", self.jumps, shape=(traj.n_samples - 1, traj.n_axes)) > 0
        if self.jump_size is None:
            raise ValidationError("jump_size: needed with precomputed jumps (the sigma_b per axis, m)")
        size = as_array("jump_size", self.jump_size, shape=(traj.n_axes,))
        if np.any(size < 0):
            raise ValidationError(f"jump_size: expected non-negative sizes, got {size.tolist()}")
        return jumps, size

    def accuracy(self, goal_index: Any) -> float:
        """Share of samples whose inferred known-goal index equals ``goal_index`` (T,)."""
        check_fitted(self, "goal_index_")
        truth = np.asarray(goal_index)
        if truth.shape != self.goal_index_.shape:
            raise ValidationError(f"goal_index: expected shape {self.goal_index_.shape}, got {truth.shape}")
        return float(np.mean(self.goal_index_ == truth))


def _direction(traj: Trajectory, window: float) -> np.ndarray:
    """Unit motion direction per step: the causal windowed mean velocity (the drift's direction)."""
    from ._windows import window_bounds, window_sum

    a, b = window_bounds(traj.t[1:], window, "causal", min_count=3)
    v = window_sum(traj.increments, a, b) / window_sum(traj.dt, a, b)[:, None]
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, speed, out=np.zeros_like(v), where=speed > 0)


def _discover(traj, settled, goals, radius, min_dwell) -> np.ndarray:
    """Centres of settled stretches (S_settled > 0.5 for >= min_dwell) far from every known goal."""
    on = settled > 0.5
    out: list[np.ndarray] = []
    i, n = 0, traj.n_samples
    while i < n:
        if not on[i]:
            i += 1
            continue
        j = i
        while j < n and on[j]:
            j += 1
        if traj.t[j - 1] - traj.t[i] >= min_dwell:
            centre = np.median(traj.x[i:j], axis=0)
            known = goals is not None and np.min(np.linalg.norm(goals - centre, axis=1)) <= radius
            seen = any(np.linalg.norm(c - centre) <= radius for c in out)
            if not known and not seen:
                out.append(centre)
        i = j
    return np.array(out).reshape(-1, traj.n_axes)


# ----------------------------------------------------------------------------- Table II
class _Inputs(NamedTuple):
    """Per-step eq-13 inputs of one record (all but the dynamic goal itself)."""

    x: np.ndarray  # (T, D)
    dt: np.ndarray  # (T-1,)
    settled: np.ndarray  # (T,)
    direction: np.ndarray  # (T-1, D)
    leap: np.ndarray  # (T-1,) S_jump sigma_b per step (m)
    goals: np.ndarray | None


def _inputs(traj: Trajectory, window: float, jumps: np.ndarray, size: np.ndarray) -> _Inputs:
    leap = np.array([float(np.linalg.norm(size[j])) if j.any() else 0.0 for j in jumps])
    return _Inputs(traj.x, traj.dt, settledness(traj, window), _direction(traj, window), leap, traj.goals)


def _integrate(inp: _Inputs, xi: np.ndarray, proximity: float) -> np.ndarray:
    """The eq-13 dynamic goal (T, D) from ``g_0 = X_0``."""
    g = np.empty_like(inp.x)
    g[0] = inp.x[0]
    for i in range(inp.dt.shape[0]):
        g[i + 1] = goal_step(
            g[i], inp.x[i + 1], inp.direction[i], inp.settled[i + 1], inp.leap[i], inp.goals, xi, proximity,
            inp.dt[i],
        )  # fmt: skip
    return g
