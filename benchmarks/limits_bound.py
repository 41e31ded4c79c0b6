"""What the robot's limits alone allow: the least time to goal of any command sequence.

A controller that knew the goal from t = 0 and ignored the operator could do no better than
the time-optimal command sequence under the limits every controller's gate enforces
(``psychic.control.limits.clip_command``): per axis ``|u| <= max_accel``, ``|v| <= max_speed``
after each step and, optionally, ``|u_k - u_{k-1}| <= max_jerk dt`` (from ``u_{-1} = 0``), on
the double integrator the controllers model (zero-order hold of ``dt``, start at rest).

Success is scored as the tasks score it: the robot within ``radius`` of the goal at ``hold + 1``
consecutive control instants (``hold_s`` = 0.1 s at 20 Hz: the instants N, N+1, N+2, success at
N+2); for pick and place, held at the pick goal (the grasp), then at the place goal (not
before the instant after the grasp) with a speed below the release speed at the last of
those instants (the release), and the object at rest one control period later at the
earliest. For a given N the question is a linear feasibility problem (HiGHS through
``scipy.optimize.linprog``); feasibility is monotone in N (waiting one step at rest first keeps
a sequence feasible), so the least N is found by bisection.

Two relaxations keep the figure a lower bound rather than an estimate:

- the ball ``||p - g|| <= radius`` is replaced by the 26-face polytope around it
  (``n . (p - g) <= radius`` for the unit vectors n toward the faces, edges and corners of a
  cube), which contains it; the release speed likewise;
- the workspace box is left out (the goals lie inside it).

``jerk=False`` also drops the jerk limit. ``clip_command`` gives the jerk the lowest priority:
when the speed limit cannot be met within the jerk it meets the speed limit, so a real command
sequence may change its acceleration faster than ``max_jerk`` on the step that reaches the speed
limit. Only the jerk-free figure is a bound for every sequence ``clip_command`` can emit; the
jerk-limited one is what a profile that respects all three limits needs.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np
from scipy.optimize import linprog

__all__ = [
    "DIRECTIONS",
    "Bound",
    "continuous_reach_floor",
    "feasible_profile",
    "pick_place_bound",
    "reach_bound",
]


def _directions() -> np.ndarray:
    d = np.array([v for v in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(v)])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


#: (26, 3) unit normals of the polytope that contains the ball (faces, edges, corners of a cube).
DIRECTIONS = _directions()


class Bound(NamedTuple):
    """The least time to goal (s), its control steps, and a witness command sequence.

    ``accels`` (M, D) m/s² is one time-optimal sequence and ``positions`` (M+1, D) m the
    positions it passes through at the control instants (``positions[0]`` the start).
    """

    time: float
    steps: int
    accels: np.ndarray
    positions: np.ndarray


def _lower(m: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(S, L), each (m, m): ``v_{k+1} = v_0 + S[k] @ u`` and ``p_{k+1} = p_0 + (k+1) dt v_0 + L[k] @ u``."""
    k = np.arange(m)[:, None]
    j = np.arange(m)[None, :]
    past = j <= k
    return np.where(past, dt, 0.0), np.where(past, dt * dt * (k - j + 0.5), 0.0)


def feasible_profile(
    start: np.ndarray,
    windows: list[tuple[np.ndarray, list[int]]],
    n_steps: int,
    config,
    *,
    radius: float,
    jerk: bool = True,
    slow: tuple[int, float] | None = None,
) -> np.ndarray | None:
    """A command sequence (n_steps, D) from rest at ``start`` that meets the limits, or None.

    ``windows``: (goal (D,), instants k >= 1) at which ``p_k`` lies within the polytope of
    ``radius`` about ``goal``; ``slow`` = (instant, speed): ``v_k`` within that speed's polytope.
    """
    d, m, dt = start.shape[0], int(n_steps), config.dt
    S, L = _lower(m, dt)
    n = d * m  # u is axis-major: u[i * m + k]
    rows, rhs = [], []

    def axis_rows(block: np.ndarray, i: int) -> np.ndarray:
        out = np.zeros((block.shape[0], n))
        out[:, i * m : (i + 1) * m] = block
        return out

    for i in range(d):
        for sign in (1.0, -1.0):
            rows.append(axis_rows(sign * S, i))
            rhs.append(np.full(m, config.max_speed))
        if jerk:
            diff = np.eye(m) - np.eye(m, k=-1)  # u_k - u_{k-1}, u_{-1} = 0
            for sign in (1.0, -1.0):
                rows.append(axis_rows(sign * diff, i))
                rhs.append(np.full(m, config.max_jerk * dt))
    for goal, instants in windows:
        for k in instants:
            # n . (p_k - g) <= radius for every normal n, with p_k = start + L[k-1] @ u (at rest)
            block = np.zeros((len(DIRECTIONS), n))
            for i in range(d):
                block[:, i * m : (i + 1) * m] = DIRECTIONS[:, i : i + 1] * L[k - 1][None, :]
            rows.append(block)
            rhs.append(radius - DIRECTIONS @ (start - goal))
    if slow is not None:
        k, speed = slow
        block = np.zeros((len(DIRECTIONS), n))
        for i in range(d):
            block[:, i * m : (i + 1) * m] = DIRECTIONS[:, i : i + 1] * S[k - 1][None, :]
        rows.append(block)
        rhs.append(np.full(len(DIRECTIONS), speed))
    res = linprog(
        np.zeros(n),
        A_ub=np.vstack(rows),
        b_ub=np.concatenate(rhs),
        bounds=[(-config.max_accel, config.max_accel)] * n,
        method="highs",
    )
    if res.status != 0:
        return None
    return res.x.reshape(d, m).T.copy()


def _positions(start: np.ndarray, accels: np.ndarray, dt: float) -> np.ndarray:
    _, L = _lower(accels.shape[0], dt)
    return np.vstack([start, start + L @ accels])


def _least(lo: int, feasible) -> tuple[int, np.ndarray]:
    """The least n >= lo with ``feasible(n)`` not None (monotone), by doubling and bisection."""
    hi = max(lo, 1)
    found = feasible(hi)
    while found is None:
        lo, hi = hi + 1, 2 * hi
        if hi > 4000:
            raise RuntimeError("limits_bound: no feasible sequence within 4000 steps")
        found = feasible(hi)
    best = (hi, found)
    while lo < best[0]:
        mid = (lo + best[0]) // 2
        got = feasible(mid)
        if got is None:
            lo = mid + 1
        else:
            best = (mid, got)
    return best


def reach_bound(start, goal, config, *, radius: float, hold_steps: int = 2, jerk: bool = True) -> Bound:
    """Least time (s) from rest at ``start`` to ``goal`` held within ``radius`` for ``hold_steps``."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)

    def feasible(n: int):
        inst = list(range(n, n + hold_steps + 1))
        return feasible_profile(start, [(goal, inst)], n + hold_steps, config, radius=radius, jerk=jerk)

    n, accels = _least(1, feasible)
    steps = n + hold_steps
    return Bound(steps * config.dt, steps, accels, _positions(start, accels, config.dt))


def pick_place_bound(
    start, pick, place, config, *, radius: float, release_speed: float, hold_steps: int = 2, jerk: bool = True
) -> Bound:
    """Least time (s) to grasp at ``pick`` (held), release at ``place`` (held, slow) and see the
    object at rest one control period later (module docstring)."""
    start, pick, place = (np.asarray(a, float) for a in (start, pick, place))
    first = reach_bound(start, pick, config, radius=radius, hold_steps=hold_steps, jerk=jerk)
    a_lo = first.steps - hold_steps  # the pick window cannot open earlier than a reach alone allows

    def feasible(c: int):  # c: the release instant
        b = c - hold_steps
        for a in range(a_lo, b - hold_steps):  # the place window opens after the grasp instant
            wins = [(pick, list(range(a, a + hold_steps + 1))), (place, list(range(b, c + 1)))]
            got = feasible_profile(start, wins, c, config, radius=radius, jerk=jerk, slow=(c, release_speed))
            if got is not None:
                return got
        return None

    c, accels = _least(a_lo + 2 * hold_steps + 1, feasible)
    steps = c + 1
    return Bound(steps * config.dt, steps, accels, _positions(start, accels, config.dt))


def continuous_reach_floor(distance: float, config) -> float:
    """A cruder floor (s): the time to cover ``distance`` (m) on one axis under the speed and
    acceleration limits alone, without stopping (accelerate, then cruise)."""
    a, v = config.max_accel, config.max_speed
    if distance <= 0:
        return 0.0
    if distance <= v * v / (2 * a):
        return math.sqrt(2 * distance / a)
    return v / a + (distance - v * v / (2 * a)) / v
