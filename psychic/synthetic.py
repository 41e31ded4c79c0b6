"""Simulated operators with ground truth: the project's test and demo data source.

Each axis of the hand follows the jump-drift-diffusion process of eq 1 of Bowman & Zhang,

    dX = theta (g - X) dt + sigma dW + beta dP,

toward the operator's currently intended goal ``g`` (parameters in :class:`OperatorParams`, with
``diffusion = sigma**2``). ``beta`` is drawn from ``N(0, jump_var)`` (``jump_dist="normal"``,
the form eq 8-9 assume) or is ``±sqrt(jump_var)`` (``"fixed"``, useful to test detection at a
known jump size). Jumps arrive per axis at ``jump_rate`` and synchronously on all axes at
``sync_rate`` (sudden starts), so the per-axis jump rate is ``jump_rate + sync_rate``.
Hesitations switch the drift off for ``hesitation_s`` seconds; after reaching a goal the
operator dwells (settles) for ``dwell_s`` seconds before the next one.

The integration is Euler-Maruyama with ``substeps`` steps per sample; with ``substeps=1`` the
sampled increments have exactly the moments the parameters state (drift held over the step,
as eq 3 does), which the tests check.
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
from .operator_params import OperatorParams
from .trajectory import Trajectory

__all__ = ["SCENARIOS", "GroundTruth", "Simulated", "default_goals", "simulate_operator"]

SCENARIOS = ("single-goal", "two-goal", "change-of-mind", "tour")

_GOALS_3D = np.array([[0.30, 0.25, 0.05], [-0.25, -0.20, 0.12], [0.10, -0.30, 0.20]])
_START_3D = np.array([0.0, 0.0, 0.25])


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


def _goal_sequence(scenario: str, n_goals: int, rng: np.random.Generator) -> list[int]:
    if scenario == "single-goal":
        return [int(rng.integers(n_goals))]
    if n_goals < 2:
        raise ValidationError(f"goals: scenario {scenario!r} needs at least 2 known goals, got {n_goals}")
    first, second = (int(i) for i in rng.choice(n_goals, size=2, replace=False))
    return [first, second]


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
    x0 = (
        (_START_3D[:d].copy() if d <= 3 else np.zeros(d))
        if start is None
        else as_array("start", start, shape=(d,))
    )
    op = OperatorParams.make(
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
    theta_, sigma_, lam_, sb_ = op.theta, np.sqrt(op.diffusion), op.jump_rate, np.sqrt(op.jump_var)
    sync, jump_dist, hes_rate, hes_dur = op.sync_rate, op.jump_dist, op.hesitation_rate, op.hesitation_s
    onset, dwell, reach_tol, switch_fraction = op.onset_s, op.dwell_s, op.reach_tol, op.switch_fraction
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

    if goal_sequence is not None:
        seq = [
            as_int("goal_sequence[i]", int(i) if isinstance(i, np.integer) else i, minimum=0)
            for i in goal_sequence
        ]
        if not seq or max(seq) >= known.shape[0]:
            raise ValidationError(
                f"goal_sequence: expected indices into {known.shape[0]} goals, got {list(goal_sequence)}"
            )
    elif scenario == "tour":
        seq = [int(gen.integers(known.shape[0]))]
    else:
        seq = _goal_sequence(scenario, known.shape[0], gen)

    # A hard cap so a scenario that never completes (huge noise, tiny theta) still ends.
    max_reach = 8.0 / max(float(theta_.min()), 1e-3)
    if duration is not None:
        n_steps = int(np.ceil(duration / dt))
    else:
        n_steps = int(np.ceil((len(seq) * (max_reach + dwell) + 1.0) / dt))
    n_steps = max(n_steps, 2)

    # Sampling intervals (irregular with jitter) and everything random, drawn up front.
    steps = dt * (1.0 + jitter * gen.uniform(-1.0, 1.0, n_steps)) if jitter > 0 else np.full(n_steps, dt)
    noise = gen.standard_normal((n_steps, substeps, d))
    hes_u = gen.uniform(size=n_steps)

    def jump_sizes_from(counts: np.ndarray) -> np.ndarray:
        """Total jump per (substep, axis) from Poisson counts, in units of jump_std."""
        if jump_dist == "normal":
            return np.sqrt(counts) * gen.standard_normal(counts.shape)
        return (2.0 * gen.binomial(counts, 0.5) - counts).astype(float)  # sum of random signs

    h_sub = np.repeat(steps / substeps, substeps)[:, None]
    axis_counts = gen.poisson(lam_ * h_sub)  # (n_steps*substeps, D)
    sync_counts = gen.poisson(sync * h_sub)  # (n_steps*substeps, 1), one event hits every axis
    axis_j = (jump_sizes_from(axis_counts) * sb_).reshape(n_steps, substeps, d)
    sync_j = (jump_sizes_from(np.broadcast_to(sync_counts, axis_counts.shape).copy()) * sb_).reshape(
        n_steps, substeps, d
    )
    sync_count = (sync_counts > 0).reshape(n_steps, substeps)
    axis_any = (axis_counts > 0).reshape(n_steps, substeps, d)

    x = np.empty((n_steps + 1, d))
    x[0] = x0
    goal_idx = np.empty(n_steps + 1, dtype=int)
    hesitating = np.zeros(n_steps + 1, dtype=bool)
    dwelling = np.zeros(n_steps + 1, dtype=bool)
    jump_sizes = np.zeros((n_steps, d))
    drift = np.zeros((n_steps, d))
    gain = lead = 0.0  # drift gain through a critically damped (second-order) filter
    sync_mask = np.zeros(n_steps, dtype=bool)

    stage = 0  # index into seq
    phase = "reach"
    phase_left = 0.0  # seconds left in a dwell or hesitation
    reach_start = x0.copy()
    reach_time = 0.0
    switched = scenario != "change-of-mind"
    last = n_steps
    for i in range(n_steps):
        g = known[seq[stage]]
        goal_idx[i] = seq[stage]
        hesitating[i] = phase == "hesitate"
        dwelling[i] = phase == "dwell"
        h = steps[i] / substeps
        target = 0.0 if phase == "hesitate" else 1.0
        relax = 1.0 - np.exp(-h / onset) if onset > 0 else 1.0
        xi = x[i].copy()
        for s in range(substeps):
            lead += (target - lead) * relax
            gain += (lead - gain) * relax
            mu = gain * theta_ * (g - xi)
            drift[i] += mu / substeps
            xi = xi + mu * h + sigma_ * np.sqrt(h) * noise[i, s] + axis_j[i, s] + sync_j[i, s]
        x[i + 1] = xi
        jump_sizes[i] = (axis_j[i] + sync_j[i]).sum(axis=0)
        sync_mask[i] = bool(sync_count[i].any())

        # Scenario logic, decided at the end of each sample interval.
        reach_time += steps[i]
        dist = float(np.linalg.norm(xi - g))
        if phase == "reach":
            if not switched and scenario == "change-of-mind":
                total = float(np.linalg.norm(g - reach_start))
                if total == 0 or dist <= (1.0 - switch_fraction) * total:
                    stage, switched = 1, True
                    reach_start, reach_time, gain, lead = xi.copy(), 0.0, 0.0, 0.0
                    continue
            if dist < reach_tol or reach_time > max_reach:
                phase, phase_left = "dwell", dwell
            elif hes_rate > 0 and hes_u[i] < 1.0 - np.exp(-hes_rate * steps[i]):
                phase, phase_left = "hesitate", hes_dur
        elif phase == "hesitate":
            phase_left -= steps[i]
            if phase_left <= 0:
                phase = "reach"
        elif phase == "dwell":
            phase_left -= steps[i]
            if phase_left <= 0:
                if stage + 1 < len(seq):
                    stage += 1
                elif scenario == "tour":
                    options = [k for k in range(known.shape[0]) if k != seq[stage]] or [seq[stage]]
                    seq.append(int(gen.choice(options)))
                    stage += 1
                elif duration is None:
                    last = i + 1
                    break
                else:
                    continue  # stay settled until the record ends
                phase, reach_start, reach_time, gain, lead = "reach", xi.copy(), 0.0, 0.0, 0.0
    goal_idx[last] = seq[stage]
    hesitating[last] = phase == "hesitate"
    dwelling[last] = phase == "dwell"

    n = last + 1
    t = np.concatenate([[0.0], np.cumsum(steps[:last])])
    x, goal_idx, hesitating, dwelling = x[:n], goal_idx[:n], hesitating[:n], dwelling[:n]
    jump_sizes, sync_mask, drift = jump_sizes[:last], sync_mask[:last], drift[:last]
    jumped = np.any(axis_any[:last], axis=1) | np.any(sync_count[:last], axis=1)[:, None]

    if dropout > 0:
        keep = gen.uniform(size=n) >= dropout
        keep[0] = keep[-1] = True
        idx = np.flatnonzero(keep)
        # Merge the per-step truth over the dropped samples between kept ones.
        jumped = np.logical_or.reduceat(jumped, idx[:-1], axis=0) if len(idx) > 1 else jumped[:0]
        jump_sizes = np.add.reduceat(jump_sizes, idx[:-1], axis=0) if len(idx) > 1 else jump_sizes[:0]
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
        jump_displacement=jump_sizes,
        drift=drift,
        synchronous=sync_mask,
        hesitating=hesitating,
        dwelling=dwelling,
        params=op,
        scenario=scenario,
        dt=dt,
        goal_sequence=tuple(seq[: stage + 1]),
        substeps=substeps,
        jitter=jitter,
        dropout=dropout,
    )
    return Simulated(traj, truth)
