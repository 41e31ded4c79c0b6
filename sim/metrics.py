"""Episode metrics, computed from the record after the loop (metres, seconds).

- ``success``, ``time_to_goal`` (s to success: the last target reached, or for pick and place
  the object at rest on the place pedestal; NaN on failure) and ``target_times``;
- ``path_length`` of the end-effector (m) and ``jerk``, the RMS of the commanded jerk
  ``(u_k - u_{k-1}) / dt`` (m/s³);
- ``disagreement``: the RMS difference (m/s²) between the applied acceleration and the
  operator's own command (what direct teleoperation would apply from the same state and hand,
  computed beside the controller), over the steps with a valid hand: 0 for direct
  teleoperation by construction;
- ``assistance``: the mean arbitration level alpha (the share of assistance);
- ``fallbacks``: the gate's fallbacks per kind;
- goal inference: ``goal_accuracy``, the share of steps whose belief goal is within
  ``match_radius`` of the intended goal (the known goal for det/nn, the dynamic goal for disc),
  and ``goal_latency``, the mean time (s) from the start and from each change of intent until
  the belief locks on (``psychic.goal_metrics``; censored segments count to their end);
- ``yield_time`` after a change of mind: seconds from the operator's switch until the
  end-effector moves toward the new goal (speed >= 5 cm/s within 45 degrees of it); NaN when
  there is no switch or it never yields;
- ``solve_time_median`` / ``solve_time_max`` (s) of the controller.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from psychic import goal_metrics

__all__ = ["METRIC_NAMES", "EpisodeMetrics", "episode_metrics", "yield_time"]

_MATCH_RADIUS = 0.05  # m
_YIELD_COS = float(np.cos(np.deg2rad(45.0)))
_YIELD_SPEED = 0.05  # m/s


@dataclass(frozen=True)
class EpisodeMetrics:
    """The scores of one episode (module docstring); ``to_dict`` for tables and recordings."""

    success: bool
    time_to_goal: float
    target_times: tuple[float, ...]
    duration: float
    path_length: float
    jerk: float
    disagreement: float
    assistance: float
    fallbacks: dict[str, int]
    goal_accuracy: float
    goal_latency: float
    yield_time: float
    switch_time: float
    solve_time_median: float
    solve_time_max: float
    n_steps: int

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["target_times"] = list(self.target_times)
        return d


METRIC_NAMES = tuple(EpisodeMetrics.__dataclass_fields__)


def yield_time(
    t: np.ndarray, p: np.ndarray, v: np.ndarray, goal_index: np.ndarray, goals: np.ndarray
) -> tuple[float, float]:
    """(switch time, yield time) of the first change of intent in a reach; NaNs without one."""
    changes = np.flatnonzero(np.diff(goal_index)) + 1
    if changes.size == 0:
        return float("nan"), float("nan")
    i = int(changes[0])
    new = goals[goal_index[i]]
    to_goal = new - p[i:]
    dist = np.linalg.norm(to_goal, axis=1)
    speed = np.linalg.norm(v[i:], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", v[i:], to_goal) / (speed * dist)
    ok = np.flatnonzero((speed >= _YIELD_SPEED) & (cos >= _YIELD_COS))
    return float(t[i]), (float(t[i + ok[0]] - t[i]) if ok.size else float("nan"))


def episode_metrics(record: Any, scene: Any, task: Any, config: Any) -> EpisodeMetrics:
    """The metrics of a finished episode (module docstring)."""
    t, p, u = record.t, record.p, record.u
    dt = scene.control_dt
    path = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    jerk = float(np.sqrt(np.mean(np.sum((np.diff(u, axis=0) / dt) ** 2, axis=1)))) if len(u) > 1 else 0.0
    has_hand = np.all(np.isfinite(record.u_operator), axis=1)
    diff = record.u[has_hand] - record.u_operator[has_hand]
    disagreement = float(np.sqrt(np.mean(np.sum(diff**2, axis=1)))) if diff.size else float("nan")
    fallbacks = Counter(f for f in record.fallback.tolist() if f)
    goals = scene.operator_goals
    bg = record.belief_goal
    have = np.all(np.isfinite(bg), axis=1)
    pred = np.full(len(t), -1)
    if have.any():
        d = np.linalg.norm(bg[have][:, None, :] - goals[None], axis=2)
        near = np.argmin(d, axis=1)
        pred[have] = np.where(d[np.arange(len(near)), near] <= _MATCH_RADIUS, near, -1)
    if len(t) >= 1 and have.any():
        gm = goal_metrics(t, pred, record.goal_index)
        accuracy, latency = float(gm.accuracy), float(gm.mean_latency)
    else:
        accuracy, latency = float("nan"), float("nan")
    if scene.name == "change-of-mind":
        switch, yld = yield_time(t, p, record.v, record.goal_index, goals)
    else:
        switch, yld = float("nan"), float("nan")
    solves = record.solve_time[record.solve_time > 0]
    return EpisodeMetrics(
        success=bool(task.success),
        time_to_goal=float(task.success_time) if task.success else float("nan"),
        target_times=tuple(float(x) for x in task.target_times),
        duration=float(t[-1]),
        path_length=path,
        jerk=jerk,
        disagreement=disagreement,
        assistance=float(np.mean(record.alpha)),
        fallbacks={k: int(v) for k, v in sorted(fallbacks.items())},
        goal_accuracy=accuracy,
        goal_latency=latency,
        yield_time=yld,
        switch_time=switch,
        solve_time_median=float(np.median(solves)) if solves.size else 0.0,
        solve_time_max=float(np.max(solves)) if solves.size else 0.0,
        n_steps=len(t),
    )
