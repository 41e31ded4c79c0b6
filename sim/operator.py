"""The simulated operator of the loop: a closed-loop hand that steers the robot toward its goal.

:class:`SimulatedOperator` runs a :class:`psychic.HandProcess` in closed loop: at every control
step the operator looks at the robot's end-effector (``seen``) and moves the hand so as to
bring the *robot* to the intended goal, with the scenario's intent (reaches, hesitations,
dwells, the goal sequence, a change of mind). The hand is in the robot's workspace frame (the
identity mapping). Its kinds:

``"jdd"``
    The jump-drift-diffusion hand of the inference core, ``dX = gain theta (g - seen) dt +
    sigma dW + beta dP``: diffusion, independent and synchronous jumps, hesitations.
``"proportional"``
    The simulated user of the shared-autonomy literature: a velocity command ``gain theta
    (g - seen)`` with its norm clipped to ``max_speed``; no noise, no jumps.
``"noisy"``
    The proportional user with a Gaussian perturbation of standard deviation ``noise_speed``
    (m/s per axis) added to each command.
``"laggy"``
    The proportional user who, with probability ``lag_prob`` per step, repeats the last command.

Samples reach the controller at the control rate with an optional ``latency_s`` (the newest
sample at least that old) and ``dropout`` (a lost sample leaves the controller with the last
one delivered, so it turns stale). Ground truth (the intended goal, jumps, hesitations, dwells)
is recorded by the episode loop from :class:`OperatorStep`.

Parameters are drawn per episode as :func:`psychic.make_cohort` draws its operators (lognormal
drift rate, diffusion, jump rate and size about their medians; uniform hesitation rate, onset
and dwell) unless fixed ``params`` are given.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from psychic import HandProcess, OperatorParams, draw_step_noise
from psychic._validation import RNGLike, as_choice, as_fraction, as_positive, check_rng
from psychic.exceptions import ValidationError
from psychic.operator_params import draw_cohort_operator

from .scenes import Scene

__all__ = ["OPERATOR_KINDS", "OperatorStep", "SimulatedOperator", "draw_operator_params"]

OPERATOR_KINDS = ("jdd", "proportional", "noisy", "laggy")
# The hand's noise is drawn for this many steps at a time (one draw_step_noise call instead of
# one per step: a few microseconds per step instead of ~100).
_NOISE_BLOCK = 256


def draw_operator_params(rng: RNGLike = None, *, n_axes: int = 3) -> OperatorParams:
    """One operator's parameters, drawn as :func:`psychic.make_cohort` draws its operators."""
    gen = check_rng(rng)
    return OperatorParams.make(n_axes, **draw_cohort_operator(gen))


def noiseless_params(params: OperatorParams) -> OperatorParams:
    """``params`` without diffusion, jumps or hesitations (the deterministic reaching part)."""
    return OperatorParams.make(
        params.n_axes,
        **{
            **params.to_dict(),
            "diffusion": 0.0,
            "jump_rate": 0.0,
            "sync_rate": 0.0,
            "hesitation_rate": 0.0,
        },
    )


class OperatorStep(NamedTuple):
    """One control step of the operator.

    ``hand`` (3,) the true hand position (m) at the end of the step; ``sample`` the hand the
    controller receives (None: nothing delivered yet) and ``sample_t`` its time stamp (s);
    ``fresh`` a new sample arrived this step (the online inference is updated only then);
    ``goal_index`` the intended goal (index into ``scene.operator_goals``); ``jumped`` (3,) a jump
    per axis; ``synchronous``; ``hesitating``; ``dwelling``; ``done`` the scenario is over.
    """

    hand: np.ndarray
    sample: np.ndarray | None
    sample_t: float
    fresh: bool
    goal_index: int
    jumped: np.ndarray
    synchronous: bool
    hesitating: bool
    dwelling: bool
    done: bool


class SimulatedOperator:
    """A closed-loop simulated operator (module docstring).

    Parameters
    ----------
    kind : one of ``OPERATOR_KINDS``.
    params : OperatorParams, optional
        Fixed parameters; drawn per episode (:func:`draw_operator_params`) when None.
    noiseless : bool
        Drop diffusion, jumps and hesitations (a deterministic operator; for ``"jdd"``).
    max_speed : float
        Speed clip (m/s) of the proportional kinds' command.
    noise_speed : float
        Per-axis standard deviation (m/s) of the noisy kind's command perturbation.
    lag_prob : float
        Probability per step that the laggy kind repeats its last command.
    latency_s : float
        Age (s) of the newest sample that reaches the controller.
    dropout : float
        Probability that a sample is lost, in [0, 1).
    """

    def __init__(
        self,
        kind: str = "jdd",
        *,
        params: OperatorParams | None = None,
        noiseless: bool = False,
        max_speed: float = 0.5,
        noise_speed: float = 0.1,
        lag_prob: float = 0.3,
        latency_s: float = 0.0,
        dropout: float = 0.0,
    ) -> None:
        self.kind = as_choice("kind", kind, OPERATOR_KINDS)
        if params is not None and not isinstance(params, OperatorParams):
            raise ValidationError(f"params: expected an OperatorParams or None, got {type(params).__name__}")
        if params is not None and params.n_axes != 3:
            raise ValidationError(f"params: the scenes have 3 axes, got {params.n_axes}-axis params")
        self.params = params
        self.noiseless = bool(noiseless)
        self.max_speed = as_positive("max_speed", max_speed)
        self.noise_speed = as_positive("noise_speed", noise_speed, allow_zero=True)
        self.lag_prob = as_fraction("lag_prob", lag_prob, open_high=True)
        self.latency_s = as_positive("latency_s", latency_s, allow_zero=True)
        self.dropout = as_fraction("dropout", dropout, open_high=True)
        self.process: HandProcess | None = None
        self.params_: OperatorParams | None = None

    def describe(self) -> dict[str, Any]:
        """The settings and this episode's parameters, JSON-ready."""
        return {
            "kind": self.kind,
            "noiseless": self.noiseless,
            "latency_s": self.latency_s,
            "dropout": self.dropout,
            "params": None if self.params_ is None else self.params_.to_dict(),
        }

    def reset(self, scene: Scene, rng: RNGLike = None) -> OperatorStep:
        """Start an episode in ``scene`` at the robot's start; returns the step at t = 0."""
        if not isinstance(scene, Scene):
            raise ValidationError(f"scene: expected a psychic.sim.Scene, got {type(scene).__name__}")
        gen = check_rng(rng)
        draw, hand_rng, self._rng = gen.spawn(3)
        params = draw_operator_params(draw) if self.params is None else self.params
        if self.noiseless or self.kind != "jdd":
            params = noiseless_params(params)
        self.params_ = params
        self.scene = scene
        self.process = HandProcess(
            params,
            scene.operator_goals,
            scene.goal_sequence,
            scenario=scene.hand_scenario,
            rng=hand_rng,
            start=scene.start,
        )
        self.hand = scene.start.copy()
        self._noise: list[Any] = []
        self._noise_dt = math.nan
        self._command = np.zeros(3)
        self._t = 0.0
        self._queue: deque[tuple[float, np.ndarray]] = deque([(0.0, self.hand.copy())])
        self._sample: tuple[float, np.ndarray] | None = None
        intent = self.process.intent
        no_jump = np.zeros(3, dtype=bool)
        return self._deliver(
            intent.goal_index, no_jump, False, intent.hesitating, intent.dwelling, intent.done
        )

    def step(self, dt: float, seen: Any) -> OperatorStep:
        """Advance by ``dt`` seconds looking at ``seen`` (3,) m, the robot's end-effector."""
        if self.process is None:
            raise ValidationError("SimulatedOperator: call reset(scene, rng) before step")
        hs = self.process.step(dt, seen, noise=self._next_noise(dt))
        # The hand, the process's x and the queued samples may share one array: each step binds a
        # new one and none is written into; what leaves the operator (OperatorStep) is a copy.
        self.hand = hs.x if self.kind == "jdd" else self.hand + self._velocity(hs.drift) * dt
        self._t += dt
        self._queue.append((self._t, self.hand))
        return self._deliver(hs.goal_index, hs.jumped, hs.synchronous, hs.hesitating, hs.dwelling, hs.done)

    def _next_noise(self, dt: float) -> Any:
        """This step's randomness, from blocks of ``_NOISE_BLOCK`` steps drawn from the hand's rng."""
        if not self._noise or dt != self._noise_dt:
            proc = self.process
            steps = np.full(_NOISE_BLOCK, dt)
            block = draw_step_noise(proc.params, steps, substeps=proc.substeps, rng=proc.rng)
            self._noise, self._noise_dt = block[::-1], dt  # popped from the end, in order
        return self._noise.pop()

    def _deliver(
        self, goal_index: int, jumped: np.ndarray, sync: bool, hesitating: bool, dwelling: bool, done: bool
    ) -> OperatorStep:
        """The sample that reaches the controller now, with the step's truth."""
        fresh = False
        # The newest sample at least latency_s old is the one that can arrive now.
        ready = self._t - self.latency_s + 1e-12
        queue = self._queue
        while len(queue) > 1 and queue[1][0] <= ready:
            queue.popleft()
        due_t, due_x = queue[0]
        if due_t <= ready and (self._sample is None or due_t > self._sample[0]):
            # random() is uniform() on [0, 1) (0 + 1 * the next double): the same draw, less overhead
            if self._rng.random() >= self.dropout:
                self._sample, fresh = (due_t, due_x), True
        sample_t, sample = (np.nan, None) if self._sample is None else self._sample
        # __new__ called directly: calling the class packs the keywords into a dict first.
        return OperatorStep.__new__(
            OperatorStep,
            hand=self.hand.copy(),
            sample=None if sample is None else sample.copy(),
            sample_t=float(sample_t),
            fresh=fresh,
            goal_index=int(goal_index),
            jumped=jumped,
            synchronous=sync,
            hesitating=bool(hesitating),
            dwelling=bool(dwelling),
            done=bool(done),
        )

    def _velocity(self, drift: np.ndarray) -> np.ndarray:
        """The proportional kinds' velocity command (m/s) from the process's noiseless drift."""
        if self.kind == "laggy" and self._rng.uniform() < self.lag_prob:
            return self._command
        speed = float(np.linalg.norm(drift))
        v = drift * (self.max_speed / speed) if speed > self.max_speed else drift.copy()
        if self.kind == "noisy":
            v = v + self.noise_speed * self._rng.standard_normal(3)
        self._command = v
        return v
