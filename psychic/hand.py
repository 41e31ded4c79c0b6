"""The simulated operator's hand, a process stepped in time with known intent.

Each axis of the hand follows the jump-drift-diffusion model of Bowman & Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm",

    dX = theta (g - X) dt + sigma dW + beta dP,

with the parameters of :class:`psychic.OperatorParams`. :class:`HandProcess` advances such a hand
one step at a time, open loop (the operator steers the hand itself toward the goal) or closed
loop (the operator steers what they see, e.g. a robot's end-effector, toward the goal), with the
scenario's intent: reaches, hesitations, dwells at reached goals, a goal sequence and a change of
mind.

The integration is Euler-Maruyama with ``substeps`` steps per call, the drift held over each
substep (as eq 3 does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from ._validation import RNGLike, as_array, as_choice, as_int, as_positive, check_rng
from .exceptions import ValidationError
from .operator_params import OperatorParams

__all__ = [
    "SCENARIOS",
    "HandProcess",
    "HandStep",
    "Intent",
    "StepNoise",
    "default_start",
    "draw_step_noise",
]

SCENARIOS = ("single-goal", "two-goal", "change-of-mind", "tour")
_START_3D = np.array([0.0, 0.0, 0.25])


def default_start(n_axes: int = 3) -> np.ndarray:
    """Where the simulated hand starts (metres): above the table centre, or the origin beyond 3 axes."""
    d = as_int("n_axes", n_axes, minimum=1)
    return _START_3D[:d].copy() if d <= 3 else np.zeros(d)


class StepNoise(NamedTuple):
    """The randomness of one step of ``substeps`` Euler-Maruyama substeps on D axes.

    ``normal`` (substeps, D) standard normals of the Wiener increments; ``axis_jump`` and
    ``sync_jump`` (substeps, D) the displacement (m) of the independent and the synchronous jumps
    in each substep; ``axis_jumped`` (substeps, D) and ``sync_jumped`` (substeps,) bool, at least
    one jump arrived; ``hesitation_u`` a uniform in [0, 1) that decides whether a reach pauses
    after the step.
    """

    normal: np.ndarray
    axis_jump: np.ndarray
    sync_jump: np.ndarray
    axis_jumped: np.ndarray
    sync_jumped: np.ndarray
    hesitation_u: float


def _jump_units(counts: np.ndarray, jump_dist: str, rng: np.random.Generator) -> np.ndarray:
    """Total jump per cell from Poisson counts, in units of sqrt(jump_var)."""
    if jump_dist == "normal":
        return np.sqrt(counts) * rng.standard_normal(counts.shape)
    return (2.0 * rng.binomial(counts, 0.5) - counts).astype(float)  # a sum of random signs


def draw_step_noise(
    params: OperatorParams, steps: Any, *, substeps: int = 1, rng: RNGLike = None
) -> list[StepNoise]:
    """Draw the randomness of a whole record up front, one :class:`StepNoise` per step.

    The draws come in blocks, in a fixed order (Wiener normals, hesitation uniforms, per-axis
    then synchronous Poisson counts, per-axis then synchronous jump sizes), which is the order
    :func:`psychic.simulate_operator` has always used: a seed gives the same record as before.

    Parameters
    ----------
    params : the operator's parameters.
    steps : (n,) length of each step in seconds.
    substeps : Euler-Maruyama substeps per step.
    rng : None, int or Generator.
    """
    gen = check_rng(rng)
    h = as_array("steps", steps, ndim=1)
    if np.any(h <= 0):
        raise ValidationError(f"steps: expected positive step lengths in seconds, got minimum {h.min()!r}")
    substeps = as_int("substeps", substeps, minimum=1)
    n, d = h.shape[0], params.n_axes
    sb = np.sqrt(params.jump_var)
    normal = gen.standard_normal((n, substeps, d))
    hes_u = gen.uniform(size=n)
    h_sub = np.repeat(h / substeps, substeps)[:, None]
    axis_counts = gen.poisson(params.jump_rate * h_sub)  # (n*substeps, D)
    sync_counts = gen.poisson(params.sync_rate * h_sub)  # (n*substeps, 1): one event hits every axis
    axis_j = (_jump_units(axis_counts, params.jump_dist, gen) * sb).reshape(n, substeps, d)
    sync_units = _jump_units(np.broadcast_to(sync_counts, axis_counts.shape).copy(), params.jump_dist, gen)
    sync_j = (sync_units * sb).reshape(n, substeps, d)
    axis_any = (axis_counts > 0).reshape(n, substeps, d)
    sync_any = (sync_counts > 0).reshape(n, substeps)
    # Iterating the arrays gives the rows normal[i], ... (views) for less than indexing each.
    rows = zip(normal, axis_j, sync_j, axis_any, sync_any, hes_u.tolist(), strict=True)
    return list(map(StepNoise._make, rows))


class Intent(NamedTuple):
    """The operator's intent: the goal (index into the known goals) and what they are doing."""

    goal_index: int
    hesitating: bool
    dwelling: bool
    done: bool


class HandStep(NamedTuple):
    """One step of the hand.

    ``x`` (D,) hand position at the end of the step (m); ``jumped`` (D,) bool, a jump on that
    axis during the step; ``jump_displacement`` (D,) the step's jumps summed (m); ``drift`` (D,)
    the drift (m/s) the hand followed (its mean over substeps); ``synchronous``, an all-axes jump
    happened. ``goal_index``, ``hesitating``, ``dwelling`` and ``done`` (the scenario has finished:
    its last dwell is over) are the intent that governed the step, decided at its start.
    """

    x: np.ndarray
    goal_index: int
    jumped: np.ndarray
    jump_displacement: np.ndarray
    drift: np.ndarray
    synchronous: bool
    hesitating: bool
    dwelling: bool
    done: bool


def _check_sequence(scenario: str, goal_sequence: Sequence[int], n_goals: int) -> list[int]:
    seq = [
        as_int("goal_sequence[i]", int(i) if isinstance(i, np.integer) else i, minimum=0)
        for i in goal_sequence
    ]
    if not seq or max(seq) >= n_goals:
        raise ValidationError(
            f"goal_sequence: expected indices into {n_goals} goals, got {list(goal_sequence)}"
        )
    if scenario == "change-of-mind" and len(seq) < 2:
        raise ValidationError(
            f"goal_sequence: a change of mind needs 2 goals (first, then second), got {seq}"
        )
    return seq


def _draw_sequence(scenario: str, n_goals: int, rng: np.random.Generator) -> list[int]:
    if scenario in ("single-goal", "tour"):
        return [int(rng.integers(n_goals))]
    if n_goals < 2:
        raise ValidationError(f"goals: scenario {scenario!r} needs at least 2 known goals, got {n_goals}")
    first, second = (int(i) for i in rng.choice(n_goals, size=2, replace=False))
    return [first, second]


class HandProcess:
    """A simulated operator's hand, stepped in time, with known intent.

    Each call of :meth:`step` first lets the operator look at ``seen`` and update their intent
    for the time elapsed since the last step (a reach ends within ``reach_tol`` of the goal, or
    after a cap of ``8 / min(theta)`` seconds, and turns into a dwell; a reach may pause for a
    hesitation; a dwell over moves on to the next goal; a change of mind switches goal after
    ``switch_fraction`` of the first reach), then advances the hand by ``dt`` with the drift
    ``gain * theta * (g - seen)``. ``gain`` rises through a critically damped filter of time
    constant ``onset_s`` after each new goal or hesitation and falls at a hesitation's start.

    Parameters
    ----------
    params : OperatorParams
    goals : (K, D) known goals (metres), D = ``params.n_axes``.
    goal_sequence : sequence of int, optional
        The goals to visit in order (indices into ``goals``); drawn from ``rng`` for the scenario
        when omitted. A ``tour`` extends it with random goals as it goes.
    scenario : {"single-goal", "two-goal", "change-of-mind", "tour"}
    rng : None, int or Generator
        The per-step noise when :meth:`step` is not given a :class:`StepNoise`, and the tour's goals.
    substeps : int
        Euler-Maruyama substeps per step.
    start : (D,), optional
        Start position (metres) for :meth:`reset`; :func:`default_start` by default.
    """

    def __init__(
        self,
        params: OperatorParams,
        goals: Any,
        goal_sequence: Sequence[int] | None = None,
        *,
        scenario: str = "two-goal",
        rng: RNGLike = None,
        substeps: int = 1,
        start: Any = None,
    ) -> None:
        if not isinstance(params, OperatorParams):
            raise ValidationError(f"params: expected an OperatorParams, got {type(params).__name__}")
        self.params = params
        self.scenario = as_choice("scenario", scenario, SCENARIOS)
        d = params.n_axes
        self.goals = as_array("goals", goals, ndim=2)
        if self.goals.shape[1] != d or self.goals.shape[0] < 1:
            raise ValidationError(
                f"goals: expected shape (K, {d}) for {d}-axis params, got {self.goals.shape}"
            )
        self.rng = check_rng(rng)
        self.substeps = as_int("substeps", substeps, minimum=1)
        if goal_sequence is None:
            self.goal_sequence = _draw_sequence(self.scenario, self.goals.shape[0], self.rng)
        else:
            self.goal_sequence = _check_sequence(self.scenario, goal_sequence, self.goals.shape[0])
        self.start = default_start(d) if start is None else as_array("start", start, shape=(d,))
        # A hard cap so a reach that never arrives (huge noise, tiny theta) still ends.
        self.max_reach_s = 8.0 / max(float(params.theta.min()), 1e-3)
        self._sigma = np.sqrt(params.diffusion)
        self._sigma_list = self._sigma.tolist()
        self._theta = params.theta.tolist()
        self._h = math.nan  # the substep length step() last derived its constants for
        self._initial_sequence = list(self.goal_sequence)
        self.reset()

    def reset(self, x0: Any = None) -> Intent:
        """Put the hand at ``x0`` (default ``start``) at the start of the goal sequence."""
        d = self.params.n_axes
        self.x = self.start.copy() if x0 is None else as_array("x0", x0, shape=(d,)).copy()
        self.goal_sequence = list(self._initial_sequence)  # a tour extends it as it goes
        self._stage = 0
        self._phase = "reach"
        self._phase_left = 0.0  # seconds left in a dwell or hesitation
        self._reach_start = self.x.copy()
        self._reach_time = 0.0
        self._switched = self.scenario != "change-of-mind"
        self._gain = self._lead = 0.0  # the drift gain's critically damped (second-order) filter
        self._done = False
        self._pending: tuple[float, float] | None = None  # (seconds, hesitation uniform) not yet judged
        return self.intent

    @property
    def intent(self) -> Intent:
        """The current intent (without judging the last step; see :meth:`observe`)."""
        return Intent(
            self.goal_sequence[self._stage], self._phase == "hesitate", self._phase == "dwell", self._done
        )

    @property
    def stage(self) -> int:
        """Position of the intended goal in ``goal_sequence``."""
        return self._stage

    @property
    def goal(self) -> np.ndarray:
        """(D,) the intended goal (metres)."""
        return self.goals[self.goal_sequence[self._stage]]

    def observe(self, seen: Any = None) -> Intent:
        """Let the operator judge the last step from ``seen`` (default: the hand) and return the intent."""
        return self._observe(None if seen is None else self._check_seen(seen))

    def _observe(self, seen: np.ndarray | None) -> Intent:
        """:meth:`observe` with ``seen`` already checked."""
        if self._pending is not None:
            seen_ = self.x if seen is None else seen
            elapsed, u = self._pending
            self._pending = None
            self._decide(seen_, elapsed, u)
        return self.intent

    def _check_seen(self, seen: Any) -> np.ndarray:
        s = np.asarray(seen, dtype=float)
        # math.isfinite over the D values costs less than a numpy reduction per step
        if s.shape != self.x.shape or not all(map(math.isfinite, s.tolist())):
            raise ValidationError(f"seen: expected {self.x.shape[0]} finite values (metres), got {seen!r}")
        return s

    def _decide(self, seen: np.ndarray, elapsed: float, u: float) -> None:
        p = self.params
        self._reach_time += elapsed
        if self._phase == "reach":  # the only phase that looks at the distance to the goal
            g = self.goal
            ahead = seen - g
            dist = math.sqrt(ahead.dot(ahead))  # np.linalg.norm's own formula for a vector
            if not self._switched:
                total = float(np.linalg.norm(g - self._reach_start))
                if total == 0 or dist <= (1.0 - p.switch_fraction) * total:
                    self._stage, self._switched = 1, True
                    self._new_reach(seen)
                    return
            if dist < p.reach_tol or self._reach_time > self.max_reach_s:
                self._phase, self._phase_left = "dwell", p.dwell_s
            elif p.hesitation_rate > 0 and u < 1.0 - np.exp(-p.hesitation_rate * elapsed):
                self._phase, self._phase_left = "hesitate", p.hesitation_s
        elif self._phase == "hesitate":
            self._phase_left -= elapsed
            if self._phase_left <= 0:
                self._phase = "reach"
        else:  # dwell
            self._phase_left -= elapsed
            if self._phase_left <= 0:
                seq = self.goal_sequence
                if self._stage + 1 < len(seq):
                    self._stage += 1
                elif self.scenario == "tour":
                    options = [k for k in range(self.goals.shape[0]) if k != seq[self._stage]] or [
                        seq[self._stage]
                    ]
                    seq.append(int(self.rng.choice(options)))
                    self._stage += 1
                else:
                    self._done = True  # stays settled at the last goal
                    return
                self._phase = "reach"
                self._new_reach(seen)

    def _new_reach(self, seen: np.ndarray) -> None:
        self._reach_start, self._reach_time = seen.copy(), 0.0
        self._gain = self._lead = 0.0

    def draw_noise(self, dt: float) -> StepNoise:
        """The randomness of one step of ``dt`` seconds, drawn from this process's ``rng``."""
        return draw_step_noise(self.params, [dt], substeps=self.substeps, rng=self.rng)[0]

    def step(self, dt: float, seen: Any = None, *, noise: StepNoise | None = None) -> HandStep:
        """Advance the hand by ``dt`` seconds.

        Parameters
        ----------
        dt : step length (s).
        seen : (D,), optional
            What the operator steers toward the goal (m): the robot's end-effector in closed
            loop, held over the step's substeps; None steers the hand itself (open loop), updated
            every substep. The intent (reach, dwell, ...) is judged on it as well.
        noise : StepNoise, optional
            This step's randomness (from :func:`draw_step_noise`); drawn from ``rng`` when omitted.
        """
        dt = as_positive("dt", dt)
        seen_ = None if seen is None else self._check_seen(seen)
        intent = self._observe(seen_)
        if noise is None:
            noise = self.draw_noise(dt)
        p = self.params
        n_sub = self.substeps
        h = dt / n_sub
        target = 0.0 if intent.hesitating else 1.0
        if h != self._h:  # the gain filter's relaxation and the noise scales, kept while h is the same
            self._relax = float(1.0 - np.exp(-h / p.onset_s)) if p.onset_s > 0 else 1.0
            self._h, self._noise_scale = h, [sd * math.sqrt(h) for sd in self._sigma_list]
        relax, noise_scale = self._relax, self._noise_scale
        # Per axis in Python floats: numpy's operations and order without its per-call overhead.
        g, theta, xi = self.goal.tolist(), self._theta, self.x.tolist()
        seen_list = None if seen_ is None else seen_.tolist()
        drift = [0.0] * len(xi)
        gain, lead = self._gain, self._lead
        for s in range(n_sub):
            lead += (target - lead) * relax
            gain += (lead - gain) * relax
            looked = xi if seen_list is None else seen_list
            # enumerate rather than zip: zip's strict keyword costs more than the arithmetic at D = 3
            mu = [gain * th * (g[i] - looked[i]) for i, th in enumerate(theta)]
            drift = [dr + mu[i] / n_sub for i, dr in enumerate(drift)]
            w, aj, sj = noise.normal[s].tolist(), noise.axis_jump[s].tolist(), noise.sync_jump[s].tolist()
            xi = [x + mu[i] * h + noise_scale[i] * w[i] + aj[i] + sj[i] for i, x in enumerate(xi)]
        xi, drift = np.array(xi), np.array(drift)
        self._gain, self._lead = gain, lead
        self.x = xi
        self._pending = (dt, noise.hesitation_u)
        one = n_sub == 1  # the reductions over a single substep, written out
        sync = bool(noise.sync_jumped[0] if one else noise.sync_jumped.any())
        axis_jumped = noise.axis_jumped[0] if one else noise.axis_jumped.any(axis=0)
        # axis_jumped | sync, without numpy's handling of a Python bool operand (dearer than a copy)
        jumped = np.ones_like(axis_jumped) if sync else axis_jumped.copy()
        jumps = noise.axis_jump + noise.sync_jump
        displacement = jumps[0] if one else jumps.sum(axis=0)
        # __new__ called directly: calling the class packs the keywords into a dict first.
        return HandStep.__new__(
            HandStep,
            x=xi,
            goal_index=intent.goal_index,
            jumped=jumped,
            jump_displacement=displacement,
            drift=drift,
            synchronous=sync,
            hesitating=intent.hesitating,
            dwelling=intent.dwelling,
            done=intent.done,
        )
