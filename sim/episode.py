"""One episode of the shared-control loop: physics, online inference and a controller.

Per control period (``scene.control_dt``, 20 Hz by default) the loop

1. hands the newest operator sample (if a fresh one arrived) to :class:`psychic.OnlineInference`;
2. asks the controller for a command from the robot state, the sample and the belief;
3. lets the simulated operator move its hand for one period, looking at the end-effector where
   the period started;
4. advances the physics by one period (``scene.n_substeps`` MuJoCo steps, 500 Hz by default)
   under that command, and lets the task grasp, release or score.

Steps 1 and 3, and the operator's own command beside step 2 (what direct teleoperation would
apply, for the disagreement), need only the robot state at the period's start:
:class:`~psychic.sim.stream.OperatorStream` computes them, with ``overlap=True`` one period
ahead in a second process while this one runs the controller and the physics.

Everything is recorded per step in an :class:`EpisodeRecord`; the metrics are computed from the
record afterwards (:mod:`psychic.sim.metrics`), and so is the Rerun recording
(:func:`psychic.sim.write_recording`): logging is not part of the loop. With the same seed an
episode is bitwise the same (wall-clock timings aside).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from psychic import OnlineInference, Trajectory
from psychic._validation import RNGLike, as_positive, check_rng
from psychic.exceptions import ValidationError
from psychic.online_km import km_summary

from .controllers import CONTROLLER_NAMES, controller_name, make_controller, scene_config
from .metrics import EpisodeMetrics, episode_metrics
from .operator import SimulatedOperator
from .physics import Physics
from .scenes import Scene
from .stream import OperatorStream
from .task import make_task

__all__ = ["INFERENCE_DEFAULTS", "INFERENCE_MODES", "Episode", "EpisodeRecord", "run_episode"]

INFERENCE_MODES = ("auto", "det", "disc", "nn")
#: Options of the loop's :class:`psychic.OnlineInference` (``inference_options`` override them):
#: SINDy's sparse selection every 10 samples (0.5 s at 20 Hz) instead of every sample. Measured
#: on validation episodes (run_experiment seed 1000, 20 per scenario), 1 against 10: the same
#: goal accuracy (det: 0.868 vs 0.868 single-goal, 0.876 vs 0.878 two-goal, 0.791 vs 0.790
#: change of mind under the MPC; identical under direct teleoperation, whose goal inference
#: does not use the model) and time to goal within 2 %; about a third of the update's cost.
INFERENCE_DEFAULTS: dict[str, Any] = {"refit_every": 10}
_KM_FIELDS = ("m1", "m2", "m4", "m6", "jump_var", "jump_rate", "diffusion")
_STAGES = ("physics", "inference", "control", "operator")


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """Per-step arrays of an episode (n steps; metres, seconds, m/s, m/s²).

    Robot: ``t``, ``p``, ``v`` (n, 3), ``u`` the applied command, ``u_operator`` the operator's
    own command (direct teleoperation's from the same state and hand; NaN without a valid hand).
    Operator: ``hand`` the true hand, ``sample`` what reached the controller (NaN: nothing yet),
    ``sample_t``, ``fresh``; truth ``goal_index`` (into ``scene.operator_goals``), ``jumped``,
    ``synchronous``, ``hesitating``, ``dwelling``, ``done``. Belief (NaN / -2 before the first):
    ``belief_goal``, ``belief_index`` (-1 discovered), ``goal_weights`` (n, K), ``belief_jump``,
    ``belief_sync``, ``settled``, ``dynamic_goal``, ``km`` (field -> (n, 3)). Command: ``alpha``,
    ``cmd_goal`` (NaN when none), ``status``, ``fallback`` ("" when none), ``solve_time``,
    ``step_time``, ``plan`` and ``rollout`` (n, N+1, 3). Task: ``object_p`` (n, 3) or None,
    ``grasped``, ``events`` [(step, text)]. ``stage_time`` (n, 4) wall seconds per step in
    physics, inference, control (the controller and the reference command of ``u_operator``)
    and operator (the step that made row k's sample; with overlap, inference, operator and
    reference are the second process's, spent beside the others). ``models`` {step: belief
    model} every ``model_every_s`` (for reachability sets in the recording).
    """

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    u: np.ndarray
    u_operator: np.ndarray
    hand: np.ndarray
    sample: np.ndarray
    sample_t: np.ndarray
    fresh: np.ndarray
    goal_index: np.ndarray
    jumped: np.ndarray
    synchronous: np.ndarray
    hesitating: np.ndarray
    dwelling: np.ndarray
    done: np.ndarray
    belief_goal: np.ndarray
    belief_index: np.ndarray
    goal_weights: np.ndarray
    belief_jump: np.ndarray
    belief_sync: np.ndarray
    settled: np.ndarray
    dynamic_goal: np.ndarray
    km: dict[str, np.ndarray]
    alpha: np.ndarray
    cmd_goal: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    solve_time: np.ndarray
    step_time: np.ndarray
    plan: np.ndarray
    rollout: np.ndarray
    object_p: np.ndarray | None
    grasped: np.ndarray
    events: list[tuple[int, str]]
    stage_time: np.ndarray
    models: dict[int, Any] = field(repr=False)

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, eq=False)
class Episode:
    """A finished episode: what ran, the full record and its metrics.

    ``hand_track`` is the hand as the inference received it (fresh samples only, known goals
    attached): what ``psychic km`` or ``psychic fit`` would analyse.
    """

    scene: Scene
    controller: str
    inference: str
    seed: int | None
    operator: dict[str, Any]
    record: EpisodeRecord
    metrics: EpisodeMetrics
    hand_track: Trajectory
    wall_time: float

    @property
    def name(self) -> str:
        return f"{self.scene.name}-{self.controller}-seed{self.seed}"


def _inference_mode(scene: Scene, inference: str | None) -> str | None:
    if inference is None:
        return None
    if inference not in INFERENCE_MODES:
        raise ValidationError(f"inference: expected one of {INFERENCE_MODES} or None, got {inference!r}")
    if inference == "auto":
        return "disc" if scene.name == "unlisted-goal" else "det"
    return inference


def run_episode(
    scene: Scene,
    operator: SimulatedOperator,
    controller: Any,
    *,
    inference: str | None = "auto",
    seed: RNGLike = None,
    config: Any = None,
    max_duration: float = 30.0,
    linger_s: float = 0.5,
    give_up_s: float = 3.0,
    model_every_s: float = 2.0,
    inference_options: dict[str, Any] | None = None,
    overlap: bool = False,
) -> Episode:
    """Run one episode (module docstring) and return it with its metrics.

    Parameters
    ----------
    scene : from :func:`psychic.sim.make_scene`.
    operator : SimulatedOperator
    controller : str or controller
        A name in ``CONTROLLER_NAMES`` (built for the scene; the MPC from the first belief's
        model), or a controller of ``psychic.control`` (reset at the start).
    inference : {"auto", "det", "disc", "nn"} or None
        The online inference's goal mode; ``"auto"``: det, disc for ``unlisted-goal``. None runs
        without inference (no belief: only direct teleoperation makes sense).
    seed : None, int or Generator
        All randomness of the episode (the operator's parameters, noise and dropouts).
    config : MPCConfig, optional
        Controller settings; the scene's control period and workspace replace its own.
    max_duration : float
        Hard stop (s).
    linger_s : float
        Seconds simulated after success (the object settles, the robot stops).
    give_up_s : float
        Seconds simulated after the operator's scenario is over without success (failure).
    model_every_s : float
        Period (s) at which belief models are kept for reachability sets in the recording.
    inference_options : dict, optional
        Keyword arguments of :class:`psychic.OnlineInference`, over ``INFERENCE_DEFAULTS``.
    overlap : bool
        Compute each period's operator step, belief and reference command one period ahead in
        a forked process (:mod:`psychic.sim.stream`; Linux on x86, two cores): the same episode
        bit for bit (no MPC solve reaching its deadline), in less wall time for episodes longer
        than a few seconds (the fork costs about 10 ms; a 30 s MPC episode took 0.72-0.76 of
        the time). ``operator`` itself is then left at its reset. Not for episodes already run
        in parallel (``run_experiment``'s workers use the cores), nor on a busy machine (with
        two other busy processes on two cores it took 1.1-1.5x the time).
    """
    if not isinstance(scene, Scene):
        raise ValidationError(f"scene: expected a psychic.sim.Scene, got {type(scene).__name__}")
    if not isinstance(operator, SimulatedOperator):
        raise ValidationError(f"operator: expected a SimulatedOperator, got {type(operator).__name__}")
    max_duration = as_positive("max_duration", max_duration)
    linger_s = as_positive("linger_s", linger_s, allow_zero=True)
    give_up_s = as_positive("give_up_s", give_up_s, allow_zero=True)
    model_every_s = as_positive("model_every_s", model_every_s)
    mode = _inference_mode(scene, inference)
    cfg = scene_config(scene, config if not hasattr(controller, "config") else controller.config)
    if isinstance(controller, str):
        name = controller
        if name not in CONTROLLER_NAMES:
            raise ValidationError(
                f"controller: expected one of {CONTROLLER_NAMES} or a controller, got {name!r}"
            )
        ctrl = None if name == "mpc" else make_controller(name, cfg)
    else:
        if not callable(getattr(controller, "step", None)):
            raise ValidationError(f"controller: expected a name or an object with step(), got {controller!r}")
        name, ctrl = controller_name(controller), controller
        ctrl.reset()
    if name == "mpc" and mode is None:
        raise ValidationError("inference: the MPC needs the online inference's belief; pass a mode")
    gen = check_rng(seed)
    seed_value = seed if isinstance(seed, int) else None
    wall0 = time.perf_counter()
    physics, task = Physics(scene), make_task(scene)
    op = operator.reset(scene, gen)
    inf = None
    if mode is not None:
        options = {**INFERENCE_DEFAULTS, **(inference_options or {})}
        inf = OnlineInference(scene.control_dt, scene.known_goals, mode, **options)
    rec = _Buffers(scene, int(np.ceil(max_duration / scene.control_dt)) + 1, cfg.horizon)
    belief = None
    # The operator's own command, for the disagreement: what direct teleoperation would apply.
    shadow = None if name == "direct" else make_controller("direct", cfg)
    t_end, done_at = max_duration, None
    model_next = 0.0
    k = 0
    with OperatorStream(operator, op, inf, scene.control_dt, overlap, shadow) as stream:
        while True:
            t = k * scene.control_dt
            p, v = physics.state
            # this period's operator step (from where the last one started) and belief, and the
            # last period's reference command
            got = stream.receive()
            op, belief = got.op, belief if got.belief is None else got.belief
            if k:  # the end of the last period, now that its operator step is known
                _reference(rec, k - 1, got)
                if task.success:
                    t_end = min(t_end, task.success_time + linger_s)
                elif op.done and done_at is None:  # the operator has finished; the robot gets give_up_s more
                    done_at = (k - 1) * scene.control_dt + scene.control_dt  # the last t + dt
                    t_end = min(t_end, done_at + give_up_s)
            last = t >= t_end - 1e-9
            state = np.concatenate([p, v])
            stream.request(state, t, more=not last)  # the next period's operator step sees p
            c1 = time.perf_counter()
            if ctrl is None and belief is not None:
                ctrl = make_controller("mpc", cfg, belief.model)
            cmd = None if ctrl is None else ctrl.step(state, op.sample, belief, t, hand_t=op.sample_t)
            u = np.zeros(3) if cmd is None else cmd.u
            c2 = time.perf_counter()  # control: the controller and the reference command (stream)
            rec.store(k, t, p, v, u, op, belief, cmd, physics, task)
            if name == "direct" and cmd is not None and cmd.hand_valid:  # its own reference
                rec.a["u_operator"][k] = cmd.u
            if belief is not None and t >= model_next - 1e-9:
                rec.models[k] = belief.model
                model_next = t + model_every_s
            rec.stage[k] = (0.0, got.inference_s, c2 - c1, got.operator_s)
            if last:
                _reference(rec, k, stream.receive())
                break
            c4 = time.perf_counter()
            physics.advance(u)
            for event in task.update(physics, (k + 1) * scene.control_dt):
                rec.events.append((k + 1, event))
            rec.stage[k, 0] = time.perf_counter() - c4
            k += 1
    record = rec.finish(k + 1)
    metrics = episode_metrics(record, scene, task, cfg)
    fresh = record.fresh
    hand_track = Trajectory(
        record.sample_t[fresh],
        record.sample[fresh],
        goals=scene.known_goals,
        name=f"{scene.name}-{name}-seed{seed_value}",
        meta={"source": "psychic.sim", "scene": scene.name, "controller": name, "seed": seed_value},
    )
    return Episode(
        scene=scene,
        controller=name,
        inference=mode or "none",
        seed=seed_value,
        operator=operator.describe(),
        record=record,
        metrics=metrics,
        hand_track=hand_track,
        wall_time=time.perf_counter() - wall0,
    )


class _Buffers:
    """Preallocated per-step arrays, trimmed by :meth:`finish`."""

    def __init__(self, scene: Scene, n: int, horizon: int) -> None:
        k = scene.known_goals.shape[0]
        nan3 = lambda: np.full((n, 3), np.nan)  # noqa: E731
        self.a: dict[str, np.ndarray] = {
            "t": np.zeros(n), "p": nan3(), "v": nan3(), "u": nan3(), "u_operator": nan3(), "hand": nan3(),
            "sample": nan3(), "sample_t": np.full(n, np.nan), "fresh": np.zeros(n, bool),
            "goal_index": np.zeros(n, int), "jumped": np.zeros((n, 3), bool),
            "synchronous": np.zeros(n, bool),
            "hesitating": np.zeros(n, bool), "dwelling": np.zeros(n, bool), "done": np.zeros(n, bool),
            "belief_goal": nan3(), "belief_index": np.full(n, -2), "goal_weights": np.full((n, k), np.nan),
            "belief_jump": np.zeros((n, 3), bool), "belief_sync": np.zeros(n, bool),
            "settled": np.full(n, np.nan), "dynamic_goal": nan3(), "alpha": np.zeros(n), "cmd_goal": nan3(),
            "status": np.full(n, "", dtype=object), "fallback": np.full(n, "", dtype=object),
            "solve_time": np.zeros(n), "step_time": np.zeros(n),
            "plan": np.full((n, horizon + 1, 3), np.nan), "rollout": np.full((n, horizon + 1, 3), np.nan),
            "object_p": nan3() if scene.task == "pick-place" else None, "grasped": np.zeros(n, bool),
        }  # fmt: skip
        # Beliefs' raw KM moments (n, 4, 3); their eq 8-9 terms are computed in one go by finish.
        self.km_moments = np.full((n, 4, 3), np.nan)
        self.km_given: dict[int, Any] = {}  # a belief without raw moments: its own km, per step
        self.stage = np.zeros((n, len(_STAGES)))
        self.events: list[tuple[int, str]] = []
        self.models: dict[int, Any] = {}

    def store(self, k, t, p, v, u, op, belief, cmd, physics, task) -> None:
        a = self.a
        a["t"][k], a["p"][k], a["v"][k], a["u"][k] = t, p, v, u
        a["hand"][k], a["fresh"][k], a["goal_index"][k] = op.hand, op.fresh, op.goal_index
        if op.sample is not None:
            a["sample"][k], a["sample_t"][k] = op.sample, op.sample_t
        a["jumped"][k], a["synchronous"][k] = op.jumped, op.synchronous
        a["hesitating"][k], a["dwelling"][k], a["done"][k] = op.hesitating, op.dwelling, op.done
        if belief is not None:
            a["belief_goal"][k], a["belief_index"][k] = belief.goal, belief.goal_index
            a["goal_weights"][k], a["belief_jump"][k] = belief.goal_weights, belief.jump
            a["belief_sync"][k], a["settled"][k] = belief.synchronous, belief.settled
            a["dynamic_goal"][k] = belief.dynamic_goal
            if belief.km_moments is None:  # before the online stream's first step, or built by hand
                self.km_given[k] = belief.km
            else:
                self.km_moments[k] = belief.km_moments
        if cmd is not None:
            a["alpha"][k], a["status"][k], a["fallback"][k] = cmd.alpha, cmd.status, cmd.fallback or ""
            a["solve_time"][k], a["step_time"][k] = cmd.solve_time, cmd.step_time
            a["plan"][k], a["rollout"][k] = cmd.plan, cmd.rollout
            if cmd.goal is not None:
                a["cmd_goal"][k] = cmd.goal
        else:
            a["status"][k] = "waiting"
        if a["object_p"] is not None:
            a["object_p"][k] = physics.object_pose()[0]
            a["grasped"][k] = physics.grasped

    def finish(self, n: int) -> EpisodeRecord:
        arrays = {key: (None if val is None else _frozen(val[:n])) for key, val in self.a.items()}
        return EpisodeRecord(
            **arrays,
            km={f: _frozen(v) for f, v in self._km(n).items()},
            events=list(self.events),
            stage_time=_frozen(self.stage[:n]),
            models=dict(self.models),
        )

    def _km(self, n: int) -> dict[str, np.ndarray]:
        """``Belief.km`` per step (NaN before the first belief), the same values each belief's
        own ``km`` holds (the eq 8-9 terms are elementwise)."""
        out = {f: np.full((n, 3), np.nan) for f in _KM_FIELDS}
        moments = self.km_moments[:n]
        have = np.all(np.isfinite(moments), axis=(1, 2))
        if have.any():
            for f, v in zip(_KM_FIELDS, km_summary(moments[have], 3), strict=True):
                out[f][have] = v
        for k, km in self.km_given.items():
            if k < n:
                for f in _KM_FIELDS:
                    out[f][k] = getattr(km, f)
        return out


def _reference(rec: _Buffers, k: int, got: Any) -> None:
    """Step ``k``'s reference command (the operator's own, NaN without a valid hand) and its time."""
    if got.u_ref is not None:
        rec.a["u_operator"][k] = got.u_ref
        rec.stage[k, 2] += got.reference_s


def _frozen(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.setflags(write=False)
    return a
