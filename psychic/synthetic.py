"""Simulated operators with ground truth: the project's test and demo data source.

Each axis of the hand follows the jump-drift-diffusion model of Bowman & Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm",

    dX = theta (g - X) dt + sigma dW + beta dP,

toward the operator's currently intended goal ``g`` (parameters in :class:`OperatorParams`, with
``diffusion = sigma**2``). ``beta`` is drawn from ``N(0, jump_var)`` (``jump_dist="normal"``,
the form eq 8-9 assume) or is ``±sqrt(jump_var)`` (``"fixed"``, useful to test detection at a
known jump size). Jumps arrive per axis at ``jump_rate`` and synchronously on all axes at
``sync_rate`` (sudden starts), so the per-axis jump rate is ``jump_rate + sync_rate``.
Hesitations switch the drift off for ``hesitation_s`` seconds; after reaching a goal the
operator dwells (settles) for ``dwell_s`` seconds before the next one.

:func:`simulate_operator` steps a :class:`psychic.HandProcess` open loop (the operator steers the
hand itself) and records what it did. The integration is Euler-Maruyama with ``substeps`` steps
per sample; with ``substeps=1`` the sampled increments have exactly the moments the parameters
state (drift held over the step, as eq 3 does), which the tests check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import (
    RNGLike,
    as_array,
    as_choice,
    as_fraction,
    as_int,
    as_positive,
    check_rng,
)
from .exceptions import ValidationError
from .hand import SCENARIOS, HandProcess, default_start, draw_step_noise
from .operator_params import OperatorParams
from .trajectory import Trajectory

__all__ = ["SCENARIOS", "GroundTruth", "Simulated", "default_goals", "simulate_operator"]


_GOALS_3D = np.array([[0.30, 0.25, 0.05], [-0.25, -0.20, 0.12], [0.10, -0.30, 0.20]])


def default_goals(n_axes: int = 3) -> np.ndarray:
    """Three known goals (metres) on a table-top workspace, distinct on every axis."""
    if not 1 <= n_axes <= 3:
        raise ValidationError(f"n_axes: default goals exist for 1 to 3 axes, got {n_axes}; pass goals=")
    return _GOALS_3D[:, :n_axes].copy()


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """What the simulated operator really did, aligned with the trajectory's samples.

    Attributes
    ----------
    goal : (T, D) intended goal at each sample (metres).
    goal_index : (T,) index of the intended goal in ``trajectory.goals``.
    jumps : (T-1, D) bool, a jump happened on that axis during the step.
    jump_displacement : (T-1, D) the realised jump displacement in the step, all jumps summed
        (metres); not sigma_b, which is ``sqrt(params.jump_var)``.
    drift : (T-1, D) the drift mu (m/s) the hand followed during the step (its mean over substeps).
    synchronous : (T-1,) bool, a synchronous (all-axes) jump event happened in the step.
    hesitating : (T,) bool, drift switched off (the operator lingers mid-reach).
    dwelling : (T,) bool, settled at the intended goal.
    params : the generating :class:`OperatorParams`. Its ``jump_rate`` counts independent
        per-axis jumps only; ``params.total_jump_rate`` adds the synchronous ones.
    scenario : the scenario simulated.
    dt : nominal sampling interval (s).
    goal_sequence : the goals (indices into ``trajectory.goals``) the operator intended, in order.
    substeps : Euler-Maruyama steps per sample.
    jitter : relative jitter of the sampling intervals.
    dropout : probability that a sample was dropped.
    """

    goal: np.ndarray
    goal_index: np.ndarray
    jumps: np.ndarray
    jump_displacement: np.ndarray
    drift: np.ndarray
    synchronous: np.ndarray
    hesitating: np.ndarray
    dwelling: np.ndarray
    params: OperatorParams
    scenario: str
    dt: float
    goal_sequence: tuple[int, ...]
    substeps: int = 1
    jitter: float = 0.0
    dropout: float = 0.0


@dataclass(frozen=True, eq=False)
class Simulated:
    trajectory: Trajectory
    truth: GroundTruth


def simulate_operator(
    scenario: str = "two-goal",
    *,
    rng: RNGLike = None,
    n_axes: int = 3,
    dt: float = 0.05,
    duration: float | None = None,
    goals: Any = None,
    start: Any = None,
    goal_sequence: Sequence[int] | None = None,
    theta: Any = 2.5,
    diffusion: Any = 4e-4,
    jump_rate: Any = 0.3,
    sync_rate: float = 0.1,
    jump_var: Any = 9e-4,
    jump_dist: str = "normal",
    hesitation_rate: float = 0.2,
    hesitation_s: float = 0.4,
    onset_s: float = 0.2,
    dwell_s: float = 1.0,
    reach_tol: float = 0.03,
    switch_fraction: float = 0.5,
    substeps: int = 1,
    jitter: float = 0.0,
    dropout: float = 0.0,
    name: str | None = None,
) -> Simulated:
    """Simulate an operator's hand with known intent.

    Parameters
    ----------
    scenario : {"single-goal", "two-goal", "change-of-mind", "tour"}
        ``two-goal`` is pick then place; ``change-of-mind`` heads for one goal and switches to
        another once ``switch_fraction`` of the way there; ``tour`` visits goals in random order
        until ``duration`` (default 60 s).
    rng : None, int or Generator
        All randomness comes from here.
    n_axes : int
        Number of Cartesian axes D (1 to 3 with the default goals).
    dt : float
        Nominal sampling interval in seconds (0.05 s = 20 Hz, the MediaPipe rate).
    duration : float, optional
        Record length in seconds. By default the scenario ends after the last dwell.
    goals : (K, D), optional
        Known goals in metres; :func:`default_goals` by default.
    theta, diffusion, jump_rate, jump_var : float or (D,)
        Drift rate (1/s), diffusion sigma**2 (m**2/s), per-axis jump rate (1/s), jump variance
        sigma_b**2 (m**2).
    sync_rate, jump_dist, hesitation_rate, hesitation_s, onset_s, dwell_s, reach_tol, switch_fraction
        The rest of the operator's parameters, as :class:`OperatorParams` defines them.
    jitter : float in [0, 0.9]
        Relative jitter of each sampling interval (irregular sampling).
    dropout : float in [0, 0.5]
        Probability that a sample is dropped (as a tracker drops frames).
    """
    scenario = as_choice("scenario", scenario, SCENARIOS)
    gen = check_rng(rng)
    d = as_int("n_axes", n_axes, minimum=1)
    dt = as_positive("dt", dt)
    known = default_goals(d) if goals is None else as_array("goals", goals, ndim=2)
    if known.shape[1] != d:
        raise ValidationError(f"goals: expected shape (K, {d}) for n_axes={d}, got {known.shape}")
    x0 = default_start(d) if start is None else as_array("start", start, shape=(d,))
    params = OperatorParams.make(
        d,
        theta=theta,
        diffusion=diffusion,
        jump_rate=jump_rate,
        sync_rate=sync_rate,
        jump_var=jump_var,
        jump_dist=jump_dist,
        hesitation_rate=hesitation_rate,
        hesitation_s=hesitation_s,
        onset_s=onset_s,
        dwell_s=dwell_s,
        reach_tol=reach_tol,
        switch_fraction=switch_fraction,
    )
    substeps = as_int("substeps", substeps, minimum=1)
    jitter = as_fraction("jitter", jitter)
    if jitter > 0.9:
        raise ValidationError(f"jitter: expected a number in [0, 0.9], got {jitter}")
    dropout = as_fraction("dropout", dropout)
    if dropout > 0.5:
        raise ValidationError(f"dropout: expected a number in [0, 0.5], got {dropout}")
    if duration is not None:
        duration = as_positive("duration", duration)
    if scenario == "tour" and duration is None:
        duration = 60.0

    # The goal sequence is drawn first, then every step's randomness in blocks (draw_step_noise),
    # then the tour's later goals as it goes, then the dropped samples: the order of the draws,
    # hence the record a seed gives, is fixed.
    hand = HandProcess(params, known, goal_sequence, scenario=scenario, rng=gen, substeps=substeps, start=x0)
    if duration is not None:
        n_steps = int(np.ceil(duration / dt))
    else:
        n_steps = int(np.ceil((len(hand.goal_sequence) * (hand.max_reach_s + params.dwell_s) + 1.0) / dt))
    n_steps = max(n_steps, 2)
    steps = dt * (1.0 + jitter * gen.uniform(-1.0, 1.0, n_steps)) if jitter > 0 else np.full(n_steps, dt)
    noise = draw_step_noise(params, steps, substeps=substeps, rng=gen)

    x = np.empty((n_steps + 1, d))
    x[0] = x0
    goal_idx = np.empty(n_steps + 1, dtype=int)
    hesitating = np.zeros(n_steps + 1, dtype=bool)
    dwelling = np.zeros(n_steps + 1, dtype=bool)
    jump_displacement = np.zeros((n_steps, d))
    drift = np.zeros((n_steps, d))
    jumped = np.zeros((n_steps, d), dtype=bool)
    sync_mask = np.zeros(n_steps, dtype=bool)
    last = n_steps
    for i in range(n_steps):
        intent = hand.observe()
        if intent.done and duration is None:
            last = i
            break
        goal_idx[i], hesitating[i], dwelling[i] = intent.goal_index, intent.hesitating, intent.dwelling
        step = hand.step(steps[i], noise=noise[i])
        x[i + 1], drift[i], jump_displacement[i] = step.x, step.drift, step.jump_displacement
        jumped[i], sync_mask[i] = step.jumped, step.synchronous
    intent = hand.observe()
    goal_idx[last], hesitating[last], dwelling[last] = intent.goal_index, intent.hesitating, intent.dwelling

    n = last + 1
    t = np.concatenate([[0.0], np.cumsum(steps[:last])])
    x, goal_idx, hesitating, dwelling = x[:n], goal_idx[:n], hesitating[:n], dwelling[:n]
    jump_displacement, sync_mask, drift, jumped = (
        jump_displacement[:last],
        sync_mask[:last],
        drift[:last],
        jumped[:last],
    )

    if dropout > 0:
        keep = gen.uniform(size=n) >= dropout
        keep[0] = keep[-1] = True
        idx = np.flatnonzero(keep)
        # Merge the per-step truth over the dropped samples between kept ones.
        jumped = np.logical_or.reduceat(jumped, idx[:-1], axis=0) if len(idx) > 1 else jumped[:0]
        jump_displacement = (
            np.add.reduceat(jump_displacement, idx[:-1], axis=0) if len(idx) > 1 else jump_displacement[:0]
        )
        # mean drift over each merged interval, weighted by the sub-interval lengths
        w = steps[:last, None]
        drift = np.add.reduceat(drift * w, idx[:-1], axis=0) / np.add.reduceat(w, idx[:-1], axis=0)
        sync_mask = np.logical_or.reduceat(sync_mask, idx[:-1]) if len(idx) > 1 else sync_mask[:0]
        t, x, goal_idx, hesitating, dwelling = t[idx], x[idx], goal_idx[idx], hesitating[idx], dwelling[idx]

    traj = Trajectory(
        t,
        x,
        goals=known,
        name=name if name is not None else scenario,
        meta={"source": "psychic.simulate_operator", "scenario": scenario},
    )
    truth = GroundTruth(
        goal=known[goal_idx],
        goal_index=goal_idx,
        jumps=jumped,
        jump_displacement=jump_displacement,
        drift=drift,
        synchronous=sync_mask,
        hesitating=hesitating,
        dwelling=dwelling,
        params=params,
        scenario=scenario,
        dt=dt,
        goal_sequence=tuple(hand.goal_sequence[: hand.stage + 1]),
        substeps=substeps,
        jitter=jitter,
        dropout=dropout,
    )
    return Simulated(traj, truth)
