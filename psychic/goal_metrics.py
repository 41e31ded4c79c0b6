"""Goal-inference baseline and metrics: the Bayesian goal posterior of shared autonomy, and scores
(accuracy, latency, false switches, discovery distance) against ground truth.

The posterior (Dragan & Srinivasa 2013, "A policy-blending formalism for shared control"; Javdani et
al. 2015) takes the cost of a path to be
``beta`` times its Euclidean length, so the optimal cost-to-go is ``C*(a -> g) = beta |g - a|`` and

    P(g | xi_{0->t}) ∝ P(g) exp(-C(xi_{0->t}) - C*(x_t -> g)) / exp(-C*(x_0 -> g)).

``C(xi)`` is common to every goal and cancels in the normalisation, leaving the log-posterior
``log P(g) - beta (|g - x_t| - |g - x_0|)``: the progress made toward each goal, in units of 1/beta.
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

import numpy as np
from scipy.special import logsumexp

from ._base import Estimator
from ._validation import as_array, as_int, as_positive, as_time, check_fitted, check_positions
from .exceptions import InsufficientDataError, ValidationError
from .trajectory import Trajectory, check_trajectory

__all__ = [
    "AccuracyCurve",
    "BayesianGoalFilter",
    "BayesianGoalPosterior",
    "DiscoveryDistance",
    "GoalMetrics",
    "accuracy_curve",
    "discovery_distance",
    "goal_log_posterior",
    "goal_metrics",
]

_EPS_T = 1e-9  # seconds: tolerance on time comparisons of sums of sampling intervals


def _check_goals(goals: Any, n_axes: int | None) -> np.ndarray:
    g = as_array("goals", goals, ndim=2)
    if g.shape[0] < 1 or g.shape[1] < 1 or (n_axes is not None and g.shape[1] != n_axes):
        want = "D" if n_axes is None else f"{n_axes}, to match x's axes"
        raise ValidationError(f"goals: expected shape (K >= 1, {want}), got {g.shape}")
    return g


def _log_prior(prior: Any, n_goals: int) -> np.ndarray:
    if prior is None:
        return np.full(n_goals, -np.log(n_goals))
    p = as_array("prior", prior, shape=(n_goals,))
    if np.any(p < 0) or p.sum() <= 0:
        raise ValidationError(f"prior: expected {n_goals} non-negative weights with a positive sum, got {p}")
    with np.errstate(divide="ignore"):  # a zero prior is log 0 = -inf: that goal is ruled out
        return np.log(p / p.sum())


def goal_log_posterior(
    x: np.ndarray, origin: np.ndarray, goals: np.ndarray, beta: float, log_prior: np.ndarray
) -> np.ndarray:
    """Normalised log-posterior (n, K) of the goals (K, D) given the hand at ``x`` (n, D) that
    started from ``origin`` (n, D): ``log P(g) - beta (|g - x| - |g - origin|) - logsumexp``.
    Trusts its inputs (validated by the callers)."""
    dist = np.linalg.norm(x[:, None, :] - goals[None], axis=2)
    dist0 = np.linalg.norm(origin[:, None, :] - goals[None], axis=2)
    logp = log_prior[None] - beta * (dist - dist0)
    return logp - logsumexp(logp, axis=1, keepdims=True)


class BayesianGoalPosterior(Estimator):
    """Goal posterior of shared autonomy (module docstring) over a whole record.

    Parameters
    ----------
    beta : float
        Rationality in 1/m: log-odds gained per metre of progress toward one goal rather than
        another. The default 20 /m suits a table-top workspace whose goals lie 0.3-0.5 m apart:
        10 cm of discriminating progress gives odds e^2 ≈ 7:1, 25 cm (about half a reach) e^5 ≈ 150:1
        (0.998 at half the 0.44 m reach to the simulator's goal 0), while a 2 cm wobble of the hand
        moves any log-odds by at most 2 beta 0.02 = 0.8. With a uniform prior the argmax, hence
        ``goal_index_`` and every metric on it, does not depend on beta; the probabilities do.
    prior : (K,) array, optional
        Goal prior weights (normalised here); uniform by default.
    window_s : float, optional
        Seconds. None: ``x_0`` is the record's first sample (the published form). Otherwise ``x_0``
        is the hand position ``window_s`` seconds earlier (the latest sample at or before
        ``t - window_s``; the first sample while less than ``window_s`` has elapsed). This sliding origin
        is *our variant*: it forgets the path before a change of mind or a pick, so it recovers
        faster, but a hand at rest for ``window_s`` seconds carries no evidence and returns the prior.

    Attributes
    ----------
    posterior_ : (T, K) goal posterior at each sample.
    goal_index_ : (T,) its argmax; goal_ : (T, D) that goal (metres).
    n_switches_ : number of changes of ``goal_index_``.
    """

    def __init__(self, beta: float = 20.0, prior: Any = None, window_s: float | None = None) -> None:
        self.beta = beta
        self.prior = prior
        self.window_s = window_s

    def fit(self, traj: Trajectory, goals: Any = None) -> BayesianGoalPosterior:
        traj = check_trajectory(traj, min_samples=1)  # the domain, where every exponent is finite
        goals = traj.goals if goals is None else goals
        if goals is None:
            raise ValidationError("goals: the posterior needs known goals; pass goals= or a traj with goals")
        g = check_positions("goals", _check_goals(goals, traj.n_axes), record=True)
        beta = as_positive("beta", self.beta)
        log_prior = _log_prior(self.prior, g.shape[0])
        if self.window_s is None:
            j = np.zeros(traj.n_samples, dtype=int)
        else:
            w = as_positive("window_s", self.window_s)
            j = np.maximum(np.searchsorted(traj.t, traj.t - w, side="right") - 1, 0)
        self.posterior_ = np.exp(goal_log_posterior(traj.x, traj.x[j], g, beta, log_prior))
        self.goal_index_ = np.argmax(self.posterior_, axis=1)
        self.goal_ = g[self.goal_index_]
        self.n_switches_ = int(np.count_nonzero(np.diff(self.goal_index_)))
        return self

    def accuracy(self, true_index: Any) -> float:
        """Share of samples whose argmax equals ``true_index`` (T,)."""
        check_fitted(self, "goal_index_")
        true = _as_index("true_index", true_index, self.goal_index_.shape[0])
        return float(np.mean(self.goal_index_ == true))


class BayesianGoalFilter:
    """Streaming form of :class:`BayesianGoalPosterior`: ``update(t, x)`` per sample, O(1) amortised
    (with a window, a deque holds the samples of the last ``window_s`` seconds). Its posteriors equal
    the batch ones on the same samples."""

    def __init__(
        self, goals: Any, *, beta: float = 20.0, prior: Any = None, window_s: float | None = None
    ) -> None:
        self.goals = check_positions("goals", _check_goals(goals, None), record=True)
        self.beta = as_positive("beta", beta)
        self._log_prior = _log_prior(prior, self.goals.shape[0])
        self.window_s = None if window_s is None else as_positive("window_s", window_s)
        self.reset()

    def reset(self) -> None:
        """Forget the samples seen: the next ``update`` starts a new record."""
        self._buf: deque[tuple[float, np.ndarray]] = deque()
        self._first: np.ndarray | None = None
        self._t: float | None = None

    def update(self, t: float, x: Any) -> np.ndarray:
        """Add the sample ``x`` (D,) in metres at time ``t`` (s); return the posterior (K,)."""
        t = float(as_array("t", t, ndim=0))
        if self._t is not None and not t > self._t:
            raise ValidationError(f"t: must be strictly increasing, got {t!r} after {self._t!r}")
        x = check_positions("x", as_array("x", x, shape=(self.goals.shape[1],)), record=True).copy()
        # (a copy: the caller may reuse its buffer)
        self._t = t
        if self._first is None:
            self._first = x
        if self.window_s is None:
            origin = self._first
        else:
            # Keep the latest sample at or before t - window at the front: it is the origin.
            self._buf.append((t, x))
            cutoff = t - self.window_s
            while len(self._buf) >= 2 and self._buf[1][0] <= cutoff:
                self._buf.popleft()
            origin = self._buf[0][1]
        logp = goal_log_posterior(x[None], origin[None], self.goals, self.beta, self._log_prior)
        return np.exp(logp[0])


# ------------------------------------------------------------------------------------------ metrics
def _as_index(name: str, value: Any, n: int) -> np.ndarray:
    a = as_array(name, value, ndim=1)
    if a.shape[0] != n:
        raise ValidationError(f"{name}: expected {n} goal indices (one per sample of t), got {a.shape[0]}")
    if np.any(a != np.round(a)) or np.any(a < -1):
        raise ValidationError(f"{name}: expected integer goal indices >= -1 (-1 = unknown/discovered)")
    return a.astype(int)


class GoalMetrics(NamedTuple):
    """Goal-inference scores against ground truth (see :func:`goal_metrics`).

    accuracy : share of scored samples with predicted == true.
    n_scored : samples scored (those at least ``settle`` s after the start of their segment).
    latencies : (n_changes + 1,) seconds from the record start and from each true goal change until
        the prediction locks on the new goal; censored entries are the time to the end of the segment.
    censored : (n_changes + 1,) bool, the prediction never locked on within that segment.
    mean_latency : mean of ``latencies``, censored ones included (then a lower bound).
    n_missed : number of censored latencies.
    n_changes : number of true goal changes (the record start not counted).
    n_switches : number of changes of the predicted index.
    false_switches : the switches that land on a goal other than the current true one.
    """

    accuracy: float
    n_scored: int
    latencies: np.ndarray
    censored: np.ndarray
    mean_latency: float
    n_missed: int
    n_changes: int
    n_switches: int
    false_switches: int


def goal_metrics(
    t: Any, predicted_index: Any, true_index: Any, *, settle: float = 0.0, hold: float = 0.25
) -> GoalMetrics:
    """Score a predicted goal index sequence (T,) against the true one (T,) at times ``t`` (s).

    Index -1 means "unknown / discovered goal": it matches only a true -1.

    Parameters
    ----------
    settle : float
        Seconds after the record start and after each true change left out of ``accuracy`` (a
        grace period; 0 scores every sample). Raises if it leaves no sample to score.
    hold : float
        Seconds the prediction must stay on the new true goal to count as locked on: the latency
        of a segment (a run of constant true goal) is ``t[i] - t[start]`` for the first sample ``i``
        of the segment from which the prediction equals the true goal on every sample up to
        ``t[i] + hold``, that span lying inside the segment. If there is none, the latency is
        censored at the segment's end (the next change, or the record's last sample).
    """
    t = as_time("t", t, min_len=1)
    n = t.shape[0]
    pred = _as_index("predicted_index", predicted_index, n)
    true = _as_index("true_index", true_index, n)
    settle = as_positive("settle", settle, allow_zero=True)
    hold = as_positive("hold", hold, allow_zero=True)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(true)) + 1])  # segments of constant truth
    ends = np.append(starts[1:], n)  # exclusive
    seg_start_t = np.repeat(t[starts], ends - starts)
    scored = t - seg_start_t >= settle - _EPS_T
    if not scored.any():
        raise ValidationError(f"settle: {settle} s leaves no sample to score (longest segment is shorter)")
    hit = pred == true
    latencies, censored = np.empty(len(starts)), np.zeros(len(starts), dtype=bool)
    for k, (a, b) in enumerate(zip(starts, ends, strict=True)):
        edges = np.diff(np.concatenate([[0], hit[a:b].astype(int), [0]]))
        first, last = a + np.flatnonzero(edges == 1), a + np.flatnonzero(edges == -1) - 1  # runs of hits
        locked = first[t[last] - t[first] >= hold - _EPS_T]
        censored[k] = locked.size == 0
        latencies[k] = ((t[b] if b < n else t[-1]) if censored[k] else t[locked[0]]) - t[a]
    switch = np.flatnonzero(np.diff(pred)) + 1
    return GoalMetrics(
        accuracy=float(np.mean(hit[scored])),
        n_scored=int(scored.sum()),
        latencies=latencies,
        censored=censored,
        mean_latency=float(latencies.mean()),
        n_missed=int(censored.sum()),
        n_changes=len(starts) - 1,
        n_switches=len(switch),
        false_switches=int(np.count_nonzero(pred[switch] != true[switch])),
    )


class AccuracyCurve(NamedTuple):
    centre: np.ndarray  # (n_bins,) bin centres in normalised time, 0 = record start, 1 = end
    accuracy: np.ndarray  # (n_bins,) share of the bin's samples with predicted == true


def accuracy_curve(t: Any, predicted_index: Any, true_index: Any, n_bins: int = 10) -> AccuracyCurve:
    """Accuracy over normalised time ``(t - t[0]) / (t[-1] - t[0])`` in ``n_bins`` equal bins, so
    records of different lengths can be averaged bin by bin. Every bin must hold a sample: an
    empty bin raises :class:`InsufficientDataError` (dropping it would misalign the average)."""
    t = as_time("t", t)
    pred = _as_index("predicted_index", predicted_index, t.shape[0])
    true = _as_index("true_index", true_index, t.shape[0])
    n_bins = as_int("n_bins", n_bins, minimum=1)
    u = (t - t[0]) / (t[-1] - t[0])
    b = np.minimum((u * n_bins).astype(int), n_bins - 1)
    count = np.bincount(b, minlength=n_bins)
    if np.any(count == 0):
        raise InsufficientDataError(
            f"n_bins: {n_bins} bins leave {int(np.sum(count == 0))} empty on {t.shape[0]} samples; use fewer"
        )
    acc = np.bincount(b, weights=(pred == true).astype(float), minlength=n_bins) / count
    return AccuracyCurve((np.arange(n_bins) + 0.5) / n_bins, acc)


class DiscoveryDistance(NamedTuple):
    """Distances (metres) between discovered goals (M, D) and the true settled goals (J, D).

    to_discovered : (J,) from each true goal to its nearest discovered goal. With no discovered
        goal (M = 0) there is no such distance: the entries are 0.0 placeholders, ``found`` is all
        False and ``n_missed = J``; read them together with ``found``.
    found : (J,) bool, a discovered goal lies within ``radius`` of the true goal.
    to_true : (M,) from each discovered goal to its nearest true goal.
    n_missed : true goals not found; n_spurious : discovered goals farther than ``radius``
        from every true goal.
    """

    to_discovered: np.ndarray
    found: np.ndarray
    to_true: np.ndarray
    n_missed: int
    n_spurious: int


def discovery_distance(discovered: Any, true_goals: Any, *, radius: float = 0.05) -> DiscoveryDistance:
    """Match discovered goals (M, D) to the true settled goals (J >= 1, D) by nearest distance,
    in both directions; ``radius`` (m) decides found / spurious. Every value returned is finite."""
    true = as_array("true_goals", true_goals, ndim=2)
    if true.shape[0] < 1:
        raise ValidationError(f"true_goals: expected at least one goal, got shape {true.shape}")
    disc = as_array("discovered", discovered, ndim=(1, 2))
    disc = disc.reshape(-1, true.shape[1]) if disc.size == 0 else disc
    if disc.ndim != 2 or disc.shape[1] != true.shape[1]:
        raise ValidationError(f"discovered: expected shape (M, {true.shape[1]}), got {disc.shape}")
    radius = as_positive("radius", radius)
    if disc.shape[0] == 0:
        return DiscoveryDistance(
            np.zeros(len(true)), np.zeros(len(true), dtype=bool), np.zeros(0), len(true), 0
        )
    dist = np.linalg.norm(true[:, None, :] - disc[None], axis=2)  # (J, M)
    to_disc, to_true = dist.min(axis=1), dist.min(axis=0)
    found = to_disc <= radius
    return DiscoveryDistance(to_disc, found, to_true, int((~found).sum()), int((to_true > radius).sum()))
