"""Goal discovery (goal-disc): where the hand comes to rest, away from every known goal.

A discovered goal is the median hand position of a settled stretch (``S_settled > 0.5``, flickers
of motion shorter than 0.1 s bridged) that lasts ``min_dwell`` seconds, that the hand arrived at
and does not leave the way it came: the start of a record (no arrival) and a pause mid-reach
(the hand carries on in the same direction) are not goals.
"""

from __future__ import annotations

import numpy as np

from .trajectory import Trajectory

__all__ = ["arrives_to_stay", "discover_goals"]


def discover_goals(
    traj: Trajectory,
    settled: np.ndarray,
    goals: np.ndarray | None,
    radius: float,
    min_dwell: float,
    window: float,
) -> np.ndarray:
    """Discovered goals (M, D) (m) of ``traj`` (module docstring).

    ``settled`` (T,) is S_settled; a stretch within ``radius`` (m) of a known goal (``goals``
    (K, D) or None) or of a goal already discovered is not new; ``min_dwell`` (s) the shortest
    stretch; ``window`` (s) how far before and after a stretch arrival and departure are read.
    """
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
            k = j  # a flicker of motion shorter than 0.1 s does not end the stretch
            while k < n and not on[k] and traj.t[k] - traj.t[j - 1] < 0.1:
                k += 1
            if j < k < n and on[k]:
                j = k
        if traj.t[j - 1] - traj.t[i] >= min_dwell and arrives_to_stay(traj, i, j, window, radius):
            centre = np.median(traj.x[i:j], axis=0)
            known = goals is not None and np.min(np.linalg.norm(goals - centre, axis=1)) <= radius
            seen = any(np.linalg.norm(c - centre) <= radius for c in out)
            if not known and not seen:
                out.append(centre)
        i = j
    return np.array(out).reshape(-1, traj.n_axes)


def arrives_to_stay(traj: Trajectory, i: int, j: int, window: float, radius: float) -> bool:
    """The hand arrives at the stretch [i, j) (it moved more than ``radius`` over the ``window``
    seconds before it) and does not carry on the way it came (over the ``window`` after it, it
    moves less than ``radius`` or more than 60 degrees away from its arrival direction)."""
    t, x = traj.t, traj.x
    before = x[i] - x[max(int(np.searchsorted(t, t[i] - window)), 0)]
    after = x[min(int(np.searchsorted(t, t[j - 1] + window)), traj.n_samples - 1)] - x[j - 1]
    a, b = float(np.linalg.norm(before)), float(np.linalg.norm(after))
    return a > radius and (b <= radius or float(before @ after) <= 0.5 * a * b)
