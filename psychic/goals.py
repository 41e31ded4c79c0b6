"""Goal detection and discovery (paper eq 11–13): nearest goal, goal-det and goal-disc.

Settledness ``S_settled`` (eq 11–12) comes from :mod:`psychic.settle`; ``S_move = 1 - S_settled``;
``S_jump`` is the jump detector's flag.

The dynamic goal (eq 13), integrated at the sample rate from ``g_0 = X_0``::

    g' = xi1 S_settled (X - g) + xi2 S_move v_dir + xi3 S_jump sigma_b v_dir δ(t - t_jump)
         + xi4 S_move sum_k w_k (g_k - g),        w = softmax(-|g - g_k| / proximity)

settles on the hand where it lingers (xi1, 1/s), runs ahead along the motion direction ``v_dir``
(xi2, m/s), is pushed along the motion by the estimated jump size over a step with a detected
jump (xi3, 1/s; ``S_jump`` is 1 on that step), and is drawn toward the known
goals it approaches (xi4, 1/s). The two linear pulls are integrated exactly over each step
(:func:`goal_step`), so no choice of xi overshoots. Left alone, the run-ahead at equal xi would
carry the goal metres beyond the hand; it is bounded by what the operator model says is
reachable: for a linear drift the velocity ``v`` implies the goal ``X + v / theta``, so the
dynamic goal stays within ``max(|v|, speed_floor) / theta`` of the hand (on the hand, to a
centimetre, during a dwell), and inside the ``workspace`` box when one is given.

Strategies: ``"nn"`` is the known goal nearest to the hand (the baseline); ``"det"`` the known
goal of the calibrated goal belief (:mod:`psychic.goal_belief`: the implied goal's evidence,
filtered; the label moves to a goal once it holds the majority of the probability); ``"disc"``
the dynamic goal itself, labelled with a known goal within ``match_radius`` and ``-1``
(discovered) otherwise. Every mode reports the belief's probabilities (``goal_probs_``).

:func:`goal_step` (:mod:`psychic.goal_motion`), :class:`psychic.goal_belief.GoalBelief` and
:class:`psychic.settle.SettledScore` are the per-sample core that the offline :class:`GoalTracker`
and the streaming :class:`psychic.OnlineInference` share.
:func:`psychic.goal_dynamics.fit_goal_dynamics` fits the xi by SINDy (paper Table II).

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ._base import Estimator
from ._validation import as_array, as_choice, as_positive, check_fitted
from .exceptions import ValidationError
from .goal_belief import BELIEF_DEFAULTS, BeliefTrack, belief_track
from .goal_discovery import discover_goals
from .goal_motion import PROXIMITY, goal_features, goal_step, goal_weights
from .settle import SETTLE_WINDOW_S, settledness
from .trajectory import Trajectory, check_trajectory, nearest_goal_index

__all__ = [
    "DEFAULT_XI",
    "GOAL_MODES",
    "MATCH_RADIUS",
    "GoalInputs",
    "GoalTracker",
    "belief_params",
    "check_workspace",
    "check_xi",
    "goal_features",
    "goal_inputs",
    "goal_label",
    "goal_step",
    "goal_weights",
    "integrate_goal",
]

GOAL_MODES = ("nn", "det", "disc")
DEFAULT_XI = (8.0, 8.0, 8.0, 8.0)  # equal weights; the common value chosen on validation seeds (README)
#: How near a known goal (m) the dynamic goal is labelled with it (goal-det), the default everywhere.
MATCH_RADIUS = 0.05


def check_xi(xi: Any) -> np.ndarray:
    """The four eq-13 weights as a validated (4,) array."""
    xi = as_array("xi", xi, shape=(4,))
    if np.any(xi < 0):
        raise ValidationError(f"xi: expected four non-negative weights, got {xi.tolist()}")
    return xi


def check_workspace(workspace: Any, n_axes: int) -> np.ndarray | None:
    """A workspace box ``(lo, hi)`` (m) as a validated (2, D) array with ``lo < hi``, or None."""
    if workspace is None:
        return None
    box = as_array("workspace", workspace)
    box = box.reshape(2, 1) if box.shape == (2,) and n_axes == 1 else box
    if box.shape != (2, n_axes) or np.any(box[0] >= box[1]):
        raise ValidationError(
            f"workspace: expected (lo, hi), each {n_axes} values in metres with lo < hi, got {box.tolist()}"
        )
    return box


def belief_params(theta: Any, hazard: Any, evidence_s: Any, speed_floor: Any) -> dict[str, float]:
    """The goal belief's parameters (:class:`psychic.goal_belief.GoalBelief`), validated."""
    return {
        "theta": as_positive("theta", theta),
        "hazard": as_positive("hazard", hazard),
        "evidence_s": as_positive("evidence_s", evidence_s),
        "speed_floor": as_positive("speed_floor", speed_floor),
    }


def goal_label(
    mode: str, x: np.ndarray, g: np.ndarray, goals: np.ndarray | None, radius: float, belief: np.ndarray
) -> np.ndarray:
    """Goal indices of the strategy for points x (n, D), dynamic goals g (n, D) and the goal
    belief's labels ``belief`` (n,)."""
    if mode == "nn":
        return nearest_goal_index(x, goals)
    if mode == "det":
        return np.asarray(belief, dtype=int)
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
    window_s : float
        Window (s) of the settledness statistic and of the motion direction.
    proximity : float
        Length scale (m) of the softmax proximity weights.
    match_radius : float
        ``"disc"``: a dynamic goal within this distance (m) of a known goal takes its label.
    min_dwell_s : float
        ``"disc"``: shortest settled stretch (s) that makes a discovered goal.
    theta, hazard, evidence_s, speed_floor : float
        The goal belief (:class:`psychic.goal_belief.GoalBelief`): drift rate (1/s) that turns a
        velocity into the goal it implies (and bounds the dynamic goal), goal switch rate
        (1/s), evidence window (s), wander speed (m/s) of a hand that heads nowhere.
    workspace : (lo, hi), optional
        A box (each (D,), m) the dynamic goal stays in.
    jumps : (T-1, D) bool, optional
        Precomputed jump flags; by default a :class:`psychic.JumpDetector` is fitted.
    jump_std : (D,) float, optional
        Jump sizes sigma_b (m) with precomputed ``jumps``; from the detector's fit otherwise.

    Attributes
    ----------
    goal_ : (T, D) inferred goal per sample (m).
    goal_index_ : (T,) index into the known goals, -1 for a discovered goal.
    goal_probs_ : (T, K) the calibrated goal probabilities (K = 0 without known goals).
    dynamic_goal_ : (T, D) the eq-13 dynamic goal, bounded (module docstring).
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
        window_s: float = SETTLE_WINDOW_S,
        proximity: float = PROXIMITY,
        match_radius: float = MATCH_RADIUS,
        min_dwell_s: float = 0.4,
        theta: float = BELIEF_DEFAULTS.theta,
        hazard: float = BELIEF_DEFAULTS.hazard,
        evidence_s: float = BELIEF_DEFAULTS.evidence_s,
        speed_floor: float = BELIEF_DEFAULTS.speed_floor,
        workspace: Any = None,
        jumps: Any = None,
        jump_std: Any = None,
    ) -> None:
        self.mode = mode
        self.xi = xi
        self.window_s = window_s
        self.proximity = proximity
        self.match_radius = match_radius
        self.min_dwell_s = min_dwell_s
        self.theta = theta
        self.hazard = hazard
        self.evidence_s = evidence_s
        self.speed_floor = speed_floor
        self.workspace = workspace
        self.jumps = jumps
        self.jump_std = jump_std

    def fit(self, traj: Trajectory) -> GoalTracker:
        mode = as_choice("mode", self.mode, GOAL_MODES)
        xi = check_xi(self.xi)
        window = as_positive("window_s", self.window_s)
        proximity = as_positive("proximity", self.proximity)
        radius = as_positive("match_radius", self.match_radius)
        min_dwell = as_positive("min_dwell_s", self.min_dwell_s, allow_zero=True)
        params = belief_params(self.theta, self.hazard, self.evidence_s, self.speed_floor)
        traj = check_trajectory(traj, min_samples=13)
        workspace = check_workspace(self.workspace, traj.n_axes)
        goals = traj.goals
        if mode in ("nn", "det") and goals is None:
            raise ValidationError(f"traj: mode {mode!r} needs known goals (traj.goals); 'disc' works without")
        jumps, jump_std = self._jumps(traj)
        inp = goal_inputs(traj, window, jumps, jump_std, params, workspace)
        settled, direction = inp.settled, inp.direction
        g = integrate_goal(inp, xi, proximity)
        idx = goal_label(mode, traj.x, g, goals, radius, inp.belief.index)
        self.goal_probs_ = inp.belief.probs
        self.dynamic_goal_ = g
        self.settled_ = settled
        self.direction_ = direction
        self.jumps_ = jumps
        self.goal_ = g.copy() if mode == "disc" else goals[idx]
        self.goal_index_ = idx
        self.n_switches_ = int(np.count_nonzero(np.diff(idx)))
        self.discovered_ = (
            discover_goals(traj, settled, goals, radius, min_dwell, 2.0 * window)
            if mode == "disc"
            else np.zeros((0, traj.n_axes))
        )
        self.n_features_in_ = traj.n_axes
        return self

    def _jumps(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        if self.jumps is None:
            from .jumps import JumpDetector

            det = JumpDetector().fit(traj)
            return det.jumps_, det.jump_std_
        jumps = as_array("jumps", self.jumps, shape=(traj.n_samples - 1, traj.n_axes)) > 0
        if self.jump_std is None:
            raise ValidationError("jump_std: needed with precomputed jumps (the sigma_b per axis, m)")
        size = as_array("jump_std", self.jump_std, shape=(traj.n_axes,))
        if np.any(size < 0):
            raise ValidationError(f"jump_std: expected non-negative values, got {size.tolist()}")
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


# ----------------------------------------------------------------------------- Table II
class GoalInputs(NamedTuple):
    """Per-step eq-13 inputs of one record (all but the dynamic goal itself)."""

    x: np.ndarray  # (T, D)
    dt: np.ndarray  # (T-1,)
    settled: np.ndarray  # (T,)
    direction: np.ndarray  # (T-1, D)
    leap: np.ndarray  # (T-1,) S_jump sigma_b per step (m)
    goals: np.ndarray | None
    belief: BeliefTrack  # the goal belief per sample; its reach bounds the dynamic goal
    workspace: np.ndarray | None  # (2, D) box, m


def goal_inputs(
    traj: Trajectory,
    window: float,
    jumps: np.ndarray,
    size: np.ndarray,
    params: dict[str, float] | None = None,
    workspace: np.ndarray | None = None,
) -> GoalInputs:
    """The eq-13 inputs of ``traj``: settledness and direction over ``window`` s, the jump push
    from the flags ``jumps`` (T-1, D) and sizes ``size`` (D,), the goal belief with ``params``
    (:func:`belief_params`; the defaults when None) and the ``workspace`` box."""
    leap = np.array([float(np.linalg.norm(size[j])) if j.any() else 0.0 for j in jumps])
    belief = belief_track(traj.x, traj.dt, jumps, traj.goals, **(params or {}))
    settled, direction = settledness(traj, window), _direction(traj, window)
    return GoalInputs(traj.x, traj.dt, settled, direction, leap, traj.goals, belief, workspace)


def integrate_goal(inp: GoalInputs, xi: np.ndarray, proximity: float) -> np.ndarray:
    """The eq-13 dynamic goal (T, D) from ``g_0 = X_0``, bounded (:func:`goal_step`)."""
    g = np.empty_like(inp.x)
    reach, box = inp.belief.reach, inp.workspace
    g[0] = inp.x[0] if box is None else np.clip(inp.x[0], box[0], box[1])
    for i in range(inp.dt.shape[0]):
        g[i + 1] = goal_step(
            g[i], inp.x[i + 1], inp.direction[i], inp.settled[i + 1], inp.leap[i], inp.goals, xi, proximity,
            inp.dt[i], reach[i + 1], box,
        )  # fmt: skip
    return g
