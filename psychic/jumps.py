"""Jump detection: ECOD-ranked, model-calibrated, per axis and synchronous; and the Q-ratio.

How a step is flagged on an axis:

1. The increment is detrended (leave-one-out local drift, :class:`KramersMoyal`) and
   standardised by its diffusion-only scale, so fast reaching motion is not mistaken for jumps.
2. pyod's ECOD scores the standardised residuals one window at a time (per axis and jointly).
   ECOD's tail surprise ranks points within a window but is bounded by ``log(n)``; its fixed
   10 % contamination would flag 10 % of any record. We use neither its labels nor its
   ``decision_function``.
3. The threshold is calibrated from the expected jump rate: in a window of duration ``T_w`` the
   fitted jump rate ``lambda`` predicts ``lambda T_w`` jumps, so only the ECOD-top
   ``lambda T_w + budget_z sqrt(lambda T_w) + 1`` points of the window are candidates, and a
   candidate is a jump when its residual exceeds ``threshold`` robust standard deviations
   (windowed MAD, so jumps do not inflate the scale), or, with ``threshold="model"``, when
   its posterior jump probability under the fitted jump-diffusion law exceeds
   ``min_posterior``. The budget bounds false alarms where the noise is heavier-tailed than
   Gaussian; the threshold bounds them where it is not.
4. A jump changes both sides of its step, a drift kink (a goal switched on abruptly, a
   hesitation) only one: a candidate must also stand ``side_z`` robust standard deviations out
   against the mean velocity of the ``side_steps`` steps before it and of those after it
   (:mod:`psychic.jump_sides`), so the approach after an abrupt switch is not flagged.

Synchronous (all-axes) jumps are steps flagged on every axis, or steps whose joint ECOD score
is in the window's budget and whose residuals are jointly significant (chi-square on D dof at
``sync_alpha``) with every axis at least ``sync_z`` standard deviations out (and past the side
test).

The Q-ratio ``Q(tau) = M6(tau) / (5 M4(tau))`` of detrended increments over lags ``tau`` (1 to
5 steps by default): flat (log-log slope near 0) when jumps dominate, growing like
``sigma**2 tau`` (slope 1) when the record is diffusive. Longer lags are avoided: at lags near
``1/theta`` a mean-reverting drift feeds each lag's own noise back into its detrending and
steepens the slope of even a jumpy record.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy.special import chdtri, ndtr

from ._base import Estimator
from ._ecod import ecod_window_scores
from ._mixture import jump_posterior
from ._validation import as_fraction, as_int, as_positive, check_fitted
from .exceptions import ValidationError
from .jump_sides import robust_z, side_residuals, side_support
from .kramers_moyal import KramersMoyal
from .trajectory import Trajectory, check_trajectory

__all__ = ["JumpDetector", "JumpMetrics", "QRatio", "jump_metrics", "q_ratio"]


class QRatio(NamedTuple):
    """Q-ratio per lag and axis, with the log-log slope and verdict per axis."""

    lags: np.ndarray  # (L,) in steps
    tau: np.ndarray  # (L,) in seconds
    q: np.ndarray  # (L, D) in m²
    slope: np.ndarray  # (D,)
    verdict: tuple[str, ...]  # "jumpy" | "diffusive" per axis


def q_ratio(
    traj: Trajectory,
    lags: Sequence[int] = tuple(range(1, 6)),
    *,
    slope_threshold: float = 0.5,
) -> QRatio:
    """Q-ratio test that classifies each axis of a record as jumpy or diffusive.

    The lag-k increment ``x[i+k] - x[i]`` is detrended by the mean velocity of the segments of
    ``m = max(k, 4)`` steps on either side of it, so the drift of a reach does not grow Q; that
    estimate's own noise only adds diffusion (slope stays 1 for a diffusive record).
    """
    traj = check_trajectory(traj, min_samples=12)
    lag_arr = np.unique(np.asarray([as_int("lags[i]", int(k), minimum=1) for k in lags]))
    if lag_arr.size < 2:
        raise ValidationError(f"lags: expected at least two distinct positive lags, got {list(lags)}")
    n = traj.n_samples
    if 2 * max(int(lag_arr.max()), 4) + int(lag_arr.max()) >= n - 2:
        raise ValidationError(f"lags: largest lag {lag_arr.max()} too long for a record of {n} samples")
    x, t = traj.x, traj.t
    q = np.empty((lag_arr.size, traj.n_axes))
    tau = np.empty(lag_arr.size)
    for i, k in enumerate(lag_arr):
        m = max(int(k), 4)
        lo = np.arange(m, n - k - m)
        hi = lo + k
        span = t[hi] - t[lo]
        v = (x[lo] - x[lo - m] + x[hi + m] - x[hi]) / (t[lo] - t[lo - m] + t[hi + m] - t[hi])[:, None]
        r = x[hi] - x[lo] - v * span[:, None]
        m4 = np.sum(r**4, axis=0)
        m6 = np.sum(r**6, axis=0)
        q[i] = np.where(m4 > 0, m6 / (5.0 * np.maximum(m4, 1e-300)), 0.0)
        tau[i] = float(np.mean(span))
    with np.errstate(divide="ignore"):
        logq = np.log(np.maximum(q, 1e-300))
    lt = np.log(tau)
    lt_c = lt - lt.mean()
    slope = (lt_c @ (logq - logq.mean(axis=0))) / (lt_c @ lt_c)
    slope = np.where(np.all(q > 0, axis=0), slope, 1.0)  # no fourth moment: nothing jumps
    verdict = tuple("jumpy" if s < slope_threshold else "diffusive" for s in slope)
    return QRatio(lag_arr, tau, q, slope, verdict)


class JumpDetector(Estimator):
    """Per-axis and synchronous jump detection (module docstring for the method).

    Parameters
    ----------
    window_steps : int
        Steps per ECOD window.
    threshold : float or "model"
        A float (default 3.25): flag residuals beyond it in robust (windowed MAD) standard
        deviations. ``"model"``: flag where the posterior jump probability under the fitted
        jump-diffusion law exceeds ``min_posterior`` — optimal when jumps are Gaussian as eq 3
        assumes, over-eager when they are not (fixed-size jumps inflate the fitted rate).
    min_posterior : float
        Posterior probability above which a candidate is a jump (``threshold="model"``).
    budget_z : float
        Slack, in Poisson standard deviations, on the expected jump count per window.
    sync_alpha : float
        Significance of the joint (all-axes) test for synchronous jumps.
    sync_z : float
        A synchronous jump must move every axis at least this many standard deviations.
    side_steps : int
        Steps on each side whose mean velocity is that side's drift (kinks against jumps).
    side_z : float
        A jump must stand at least this many robust standard deviations out against the drift
        on each side of it, with the same sign: a drift kink (an abrupt goal switch or
        hesitation) is explained by one side and is not a jump. 0 turns the test off.
    km : KramersMoyal, optional
        The estimator (its parameters) for detrending and the jump model; a default one if None.
        It is cloned and fitted on the record; the fitted copy is ``km_``.

    Attributes
    ----------
    jumps_ : (T-1, D) bool, a jump in that step on that axis.
    synchronous_ : (T-1,) bool, a jump on all axes at once.
    scores_ : (T-1, D) ECOD per-axis tail surprise within the step's window.
    joint_scores_ : (T-1,) ECOD joint score.
    posterior_ : (T-1, D) posterior jump probability under the fitted law.
    z_ : (T-1, D) standardised residuals.
    q_ratio_ : QRatio; ``verdict_`` its per-axis verdicts.
    km_ : the fitted KramersMoyal.
    """

    def __init__(
        self,
        window_steps: int = 200,
        *,
        threshold: str | float = 3.25,
        min_posterior: float = 0.5,
        budget_z: float = 3.0,
        sync_alpha: float = 1e-3,
        sync_z: float = 2.0,
        side_steps: int = 2,
        side_z: float = 0.75,
        km: KramersMoyal | None = None,
    ) -> None:
        self.window_steps = window_steps
        self.threshold = threshold
        self.min_posterior = min_posterior
        self.budget_z = budget_z
        self.sync_alpha = sync_alpha
        self.sync_z = sync_z
        self.side_steps = side_steps
        self.side_z = side_z
        self.km = km

    def _check_params(self) -> None:
        as_int("window_steps", self.window_steps, minimum=10)
        if self.threshold != "model":
            as_positive("threshold", self.threshold)
        as_fraction("min_posterior", self.min_posterior, open_low=True, open_high=True)
        as_positive("budget_z", self.budget_z, allow_zero=True)
        as_fraction("sync_alpha", self.sync_alpha, open_low=True, open_high=True)
        as_positive("sync_z", self.sync_z, allow_zero=True)
        as_int("side_steps", self.side_steps, minimum=1)
        as_positive("side_z", self.side_z, allow_zero=True)
        if self.km is not None and not isinstance(self.km, KramersMoyal):
            raise ValidationError(f"km: expected a KramersMoyal or None, got {type(self.km).__name__}")

    def fit(self, traj: Trajectory) -> JumpDetector:
        self._check_params()
        traj = check_trajectory(traj, min_samples=_MIN_SAMPLES)
        km = self.km if self.km is not None else KramersMoyal()
        km = km.clone().fit(traj)
        g = km.global_
        e = km.residuals_
        n, dim = e.shape
        dt = traj.dt
        # Standardise by a robust (MAD) scale per window: the residual per unit diffusion
        # weight is N(0, sigma**2) off the jumps, and jumps are a few per cent of steps.
        blocks = _blocks(n, self.window_steps)
        floor = 1e-6 * np.sqrt(np.maximum(g.diffusion, 1e-300)) + 1e-300
        z = robust_z(e / np.sqrt(km.step_weight_), blocks, floor)
        post = np.column_stack(
            [
                jump_posterior(
                    e[:, k], dt, km.step_weight_[:, k], g.diffusion[k], g.jump_rate[k], g.jump_var[k]
                )
                for k in range(dim)
            ]
        )
        # A drift kink is explained by one side of the step, a jump by neither (jump_sides.py).
        sides = side_residuals(traj.increments, dt, 1.0 - post, self.side_steps)
        side_z, side_chi = side_support(z, sides, blocks, floor)
        support = side_z >= self.side_z
        # jointly, at the level the per-axis side_z stands for
        joint_support = side_chi >= chdtri(dim, min(2.0 * ndtr(-self.side_z), 1.0))
        z_cand = np.where(support, z, 0.0)
        # The joint budget uses the total rate over axes: any axis may carry the event.
        lam = np.maximum(g.jump_rate, 0.0)

        scores = np.zeros((n, dim))
        joint = np.zeros(n)
        in_budget = np.zeros((n, dim), dtype=bool)
        joint_budget = np.zeros(n, dtype=bool)
        for lo, hi in blocks:
            per_axis, js = ecod_window_scores(z_cand[lo:hi])
            scores[lo:hi], joint[lo:hi] = per_axis, js
            t_w = float(dt[lo:hi].sum())
            for k in range(dim):
                in_budget[lo:hi, k] = _top(per_axis[:, k], self._budget(lam[k] * t_w))
            joint_budget[lo:hi] = _top(js, self._budget(float(lam.max()) * t_w))

        if self.threshold == "model":
            passed = post > self.min_posterior
        else:
            passed = np.abs(z) > float(self.threshold)
        jumps = in_budget & passed & support
        if dim >= 2:
            chi = np.sum(z**2, axis=1) > chdtri(dim, self.sync_alpha)
            partial = np.all(np.abs(z) >= self.sync_z, axis=1) & joint_support
            sync = np.all(jumps, axis=1) | (joint_budget & chi & partial)
            jumps = jumps | sync[:, None]
        else:
            sync = jumps[:, 0].copy()

        self.km_ = km
        self.z_ = z
        self.posterior_ = post
        self.scores_ = scores
        self.joint_scores_ = joint
        self.jumps_ = jumps
        self.synchronous_ = sync
        self.q_ratio_ = q_ratio(traj, lags=tuple(range(1, _max_lag(traj.n_samples) + 1)))
        self.verdict_ = self.q_ratio_.verdict
        self.n_features_in_ = dim
        return self

    def _budget(self, expected: float) -> int:
        return jump_budget(expected, self.budget_z)

    @property
    def jump_std_(self) -> np.ndarray:
        """Estimated jump size sigma_b (D,) in metres: the root of the fitted jump variance."""
        check_fitted(self, "km_")
        return np.sqrt(np.maximum(self.km_.global_.jump_var, 0.0))

    @property
    def jump_times_(self) -> np.ndarray:
        """End times (s) of the steps with a jump on any axis."""
        check_fitted(self, "jumps_")
        return self.km_.t_[np.any(self.jumps_, axis=1)]


_MIN_SAMPLES = 13  # the shortest record whose Q-ratio has two lags


def jump_budget(expected: float, budget_z: float) -> int:
    """Most candidates a window may flag: the expected jump count plus ``budget_z`` Poisson
    standard deviations, plus one."""
    return math.ceil(expected + budget_z * math.sqrt(expected) + 1.0)


def _max_lag(n_samples: int, cap: int = 5) -> int:
    """Longest Q-ratio lag (<= cap) whose two-sided detrending fits in the record."""
    k = cap
    while k > 2 and 2 * max(k, 4) + k >= n_samples - 2:
        k -= 1
    return k


def _blocks(n: int, width: int) -> list[tuple[int, int]]:
    """Non-overlapping windows of ``width`` steps; a short tail joins the last window."""
    edges = [*range(0, n, width), n]
    if len(edges) > 2 and edges[-1] - edges[-2] < width // 2:
        edges.pop(-2)
    return list(itertools.pairwise(edges))


def _top(scores: np.ndarray, k: int) -> np.ndarray:
    """Boolean mask of the ``k`` highest scores (ties at the cut included)."""
    n = scores.shape[0]
    if k >= n:
        return np.ones(n, dtype=bool)
    if k <= 0:
        return np.zeros(n, dtype=bool)
    cut = np.partition(scores, n - k)[n - k]
    return scores >= cut


class JumpMetrics(NamedTuple):
    """Jump detection scored against ground truth: ``precision = tp / (tp + fp)``,
    ``recall = tp / (tp + fn)``, ``f1 = 2 tp / (2 tp + fp + fn)``; a ratio with nothing to count
    (0 / 0) is 0. ``tp``, ``fp``, ``fn``: true, false and missed jumps (axis-steps)."""

    precision: float
    recall: float
    f1: float
    tp: int
    fp: int
    fn: int


def jump_metrics(predicted: np.ndarray, truth: np.ndarray, *, tolerance_steps: int = 0) -> JumpMetrics:
    """Precision, recall and F1 of detected jumps against the true ones.

    Parameters
    ----------
    predicted, truth : bool array, (T-1,) or (T-1, D)
        A jump flagged / true at each step (and axis), e.g. ``JumpDetector().jumps_`` and
        ``simulate_operator(...).truth.jumps``. Columns (axes) are scored separately and the
        counts pooled. To pool several records, concatenate their arrays.
    tolerance_steps : int
        A flag counts as found when a true jump on the same axis lies within this many steps of
        it; flags and true jumps are paired one to one (the most pairs there can be). 0 scores
        each cell on its own.

    Returns
    -------
    JumpMetrics
    """
    pred, true = _as_flags("predicted", predicted), _as_flags("truth", truth)
    if pred.shape != true.shape:
        raise ValidationError(f"predicted, truth: shapes differ, {pred.shape} and {true.shape}")
    k = as_int("tolerance_steps", tolerance_steps, minimum=0)
    if k == 0:
        tp = int(np.sum(pred & true))
    else:
        tp = sum(
            _paired(np.flatnonzero(pred[:, j]), np.flatnonzero(true[:, j]), k) for j in range(pred.shape[1])
        )
    fp, fn = int(pred.sum()) - tp, int(true.sum()) - tp
    return JumpMetrics(_ratio(tp, tp + fp), _ratio(tp, tp + fn), _ratio(2 * tp, 2 * tp + fp + fn), tp, fp, fn)


def _as_flags(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype != bool:
        if arr.dtype.kind not in "iu" or not np.isin(arr, (0, 1)).all():
            raise ValidationError(f"{name}: expected a boolean array of jump flags, got dtype {arr.dtype}")
        arr = arr.astype(bool)
    if arr.ndim not in (1, 2):
        raise ValidationError(
            f"{name}: expected a 1-D (steps) or 2-D (steps, axes) array, got shape {arr.shape}"
        )
    return arr.reshape(arr.shape[0], -1)


def _paired(flags: np.ndarray, jumps: np.ndarray, k: int) -> int:
    """Most one-to-one pairs of sorted flags and jumps within ``k`` steps: a greedy sweep in time
    order is optimal because every pairing window has the same width."""
    i = j = pairs = 0
    while i < flags.size and j < jumps.size:
        if flags[i] < jumps[j] - k:
            i += 1  # too early for this and every later jump
        elif flags[i] > jumps[j] + k:
            j += 1  # this jump has no flag left near it
        else:
            pairs, i, j = pairs + 1, i + 1, j + 1
    return pairs


def _ratio(num: int, den: int) -> float:
    return num / den if den else 0.0
