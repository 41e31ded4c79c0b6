"""Table-top scenes for the shared-control loop, built in code with ``mujoco.MjSpec``.

Every scene has a table (its top at z = 0), goal markers at the goals (metres, the robot's frame,
the same frame and units as :func:`psychic.default_goals`) and a 3-DoF Cartesian end-effector:
three slide joints (x, y, z) whose joint positions *are* the end-effector position, each driven
by a force motor. The end-effector has no collision geometry (it is the gripper's grasp point);
the object it carries does collide.

How commands become motion: the controllers command an acceleration ``u`` (m/s²) per control
period. The physics holds the force ``F = m (u - gravity)`` over the period (zero-order hold),
with ``m`` the end-effector's mass plus the carried object's while one is grasped. With no
damping, no contact on the end-effector and the gravity term cancelled, the slide joints then
are the double integrator the MPC models. Measured against the exact double integrator per
50 ms period (tests/test_sim_scenes.py, random commands up to 4 m/s²): in free space the
position is off by at most 0.16 mm (the semi-implicit integrator's ``a h T / 2``) and the
velocity by 4e-16 m/s; carrying the box, after the period that lifts it off its pedestal
(0.5 mm, 9 mm/s), by at most 0.2 mm and 1 mm/s (the soft grasp weld).

Scenes (``SCENE_NAMES``):

``single-goal``
    Reach one known goal.
``two-goal``
    Pick and place: a box waits on a pedestal at the first goal; the gripper grasps it there
    (a weld equality switched on), carries it and releases it above the pedestal at the second
    goal, where it must come to rest.
``change-of-mind``
    The operator heads for one known goal and changes to another half-way.
``unlisted-goal``
    The operator's goal is not among the known goals the inference and controllers are given
    (the disc mode's case).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from psychic import default_goals
from psychic._validation import as_array, as_choice, as_int, as_positive
from psychic.exceptions import ValidationError

__all__ = ["SCENE_NAMES", "Scene", "make_scene", "place_drop"]

SCENE_NAMES = ("single-goal", "two-goal", "change-of-mind", "unlisted-goal")

# The hand starts above the table centre, as psychic.simulate_operator's does.
_START = np.array([0.0, 0.0, 0.25])
_UNLISTED_GOAL = np.array([-0.15, 0.30, 0.08])
_DEFAULT_SEQUENCE = {"single-goal": (0,), "two-goal": (0, 1), "change-of-mind": (0, 2), "unlisted-goal": (3,)}
_HAND_SCENARIO = {
    "single-goal": "single-goal",
    "two-goal": "two-goal",
    "change-of-mind": "change-of-mind",
    "unlisted-goal": "single-goal",
}
_WORKSPACE = np.array([[-0.45, -0.45, 0.0], [0.45, 0.45, 0.45]])
_TABLE_HALF = 0.5
_EE_MASS = 1.0  # kg
_BOX_MASS = 0.1  # kg
_BOX_HALF = 0.02  # m
_PEDESTAL_HALF = 0.03  # m (x and y)


@dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene and what the loop needs to know about it.

    Attributes
    ----------
    name : one of ``SCENE_NAMES``.
    model : the compiled ``mujoco.MjModel`` (treat as read-only; :class:`psychic.sim.Physics`
        works on its own copy).
    known_goals : (K, 3) goals the inference and the controllers are told about (m).
    operator_goals : (M, 3) goals the simulated operator may intend: the known ones first, then
        unlisted ones (m).
    goal_sequence : indices into ``operator_goals``, the operator's goals in order.
    targets : indices into ``operator_goals`` the robot must reach, in order, for success (the
        abandoned first goal of a change of mind is not one).
    hand_scenario : the scenario the stepping hand process runs (``"single-goal"``,
        ``"two-goal"`` or ``"change-of-mind"``).
    task : ``"reach"`` or ``"pick-place"``.
    start : (3,) start position of the end-effector and the hand (m).
    workspace : (2, 3) lower and upper corner of the reachable box (m); the slide joints' ranges.
    timestep : physics step (s).
    control_dt : control (and hand sampling) period (s), a whole number of physics steps.
    ee_mass, object_mass : kg; ``object_half`` the box's half size (m), 0 without an object.
    reach_tol : distance (m) at which the end-effector counts as at a goal.
    """

    name: str
    model: Any
    known_goals: np.ndarray
    operator_goals: np.ndarray
    goal_sequence: tuple[int, ...]
    targets: tuple[int, ...]
    hand_scenario: str
    task: str
    start: np.ndarray
    workspace: np.ndarray
    timestep: float
    control_dt: float
    ee_mass: float
    object_mass: float
    object_half: float
    reach_tol: float

    @property
    def n_substeps(self) -> int:
        """Physics steps per control period."""
        return round(self.control_dt / self.timestep)

    @property
    def intended_goals(self) -> np.ndarray:
        """(len(goal_sequence), 3) the operator's goals in order (m)."""
        return self.operator_goals[list(self.goal_sequence)]

    def known_index(self, operator_index: int) -> int:
        """Index of an operator goal among the known goals, -1 if it is unlisted."""
        return operator_index if operator_index < self.known_goals.shape[0] else -1

    @property
    def place_point(self) -> np.ndarray:
        """Where the placed object's centre comes to rest (m): above the place pedestal."""
        if self.task != "pick-place":
            raise ValidationError(f"scene {self.name!r} has no place goal")
        pick, place = self.operator_goals[self.targets[0]], self.operator_goals[self.targets[1]]
        return place - np.array([0.0, 0.0, place_drop(pick, place)])

    def static_boxes(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Names, centres (n, 3) and half sizes (n, 3) of the fixed box geometry (table, pedestals)."""
        import mujoco

        names, centres, halves = [], [], []
        for i in range(self.model.ngeom):
            if self.model.geom_bodyid[i] == 0 and self.model.geom_type[i] == mujoco.mjtGeom.mjGEOM_BOX:
                names.append(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, i))
                centres.append(self.model.geom_pos[i].copy())
                halves.append(self.model.geom_size[i].copy())
        return names, np.array(centres).reshape(-1, 3), np.array(halves).reshape(-1, 3)


def _check_sequence(name: str, seq: Sequence[int], n_goals: int) -> tuple[int, ...]:
    out = tuple(
        as_int("goal_sequence[i]", int(i) if isinstance(i, np.integer) else i, minimum=0) for i in seq
    )
    need = {"single-goal": 1, "unlisted-goal": 1, "two-goal": 2, "change-of-mind": 2}[name]
    if len(out) != need or max(out) >= n_goals or len(set(out)) != len(out):
        raise ValidationError(
            f"goal_sequence: scene {name!r} needs {need} distinct indices into its {n_goals} operator "
            f"goals, got {list(seq)}"
        )
    return out


def make_scene(
    name: str = "two-goal",
    *,
    goals: Any = None,
    goal_sequence: Sequence[int] | None = None,
    unlisted_goal: Any = None,
    timestep: float = 0.002,
    control_dt: float = 0.05,
    reach_tol: float = 0.03,
) -> Scene:
    """Build and compile a scene.

    Parameters
    ----------
    name : one of ``SCENE_NAMES``.
    goals : (K, 3), optional
        Known goals (m) on the table top (z >= object half size); :func:`psychic.default_goals`
        by default.
    goal_sequence : sequence of int, optional
        The operator's goals as indices into the operator goals (known goals, then for
        ``unlisted-goal`` the unlisted one at index K). Defaults: ``(0,)``, pick 0 then place 1,
        0 then a change of mind to 2, and ``(K,)``.
    unlisted_goal : (3,), optional
        The unlisted goal of ``unlisted-goal`` (m); default (-0.15, 0.30, 0.08).
    timestep : float
        Physics step (s), 0.002 (500 Hz) by default.
    control_dt : float
        Control period (s), 0.05 (20 Hz) by default; a whole multiple of ``timestep``.
    reach_tol : float
        Distance (m) at which the end-effector is at a goal.
    """
    name = as_choice("name", name, SCENE_NAMES)
    timestep = as_positive("timestep", timestep)
    control_dt = as_positive("control_dt", control_dt)
    reach_tol = as_positive("reach_tol", reach_tol)
    n_sub = control_dt / timestep
    if abs(n_sub - round(n_sub)) > 1e-9 * n_sub or round(n_sub) < 1:
        raise ValidationError(
            f"control_dt: expected a whole multiple of timestep={timestep} s, got {control_dt} s"
        )
    known = default_goals(3) if goals is None else as_array("goals", goals, ndim=2)
    if known.shape[1] != 3 or known.shape[0] < 1:
        raise ValidationError(f"goals: expected shape (K, 3) with K >= 1, got {known.shape}")
    operator_goals = known
    if name == "unlisted-goal":
        extra = (
            _UNLISTED_GOAL if unlisted_goal is None else as_array("unlisted_goal", unlisted_goal, shape=(3,))
        )
        if np.min(np.linalg.norm(known - extra, axis=1)) < 4 * reach_tol:
            raise ValidationError(
                f"unlisted_goal: {extra.tolist()} is within {4 * reach_tol:.3g} m of a known goal; "
                "an unlisted goal must be distinguishable from the known ones"
            )
        operator_goals = np.vstack([known, extra])
    elif unlisted_goal is not None:
        raise ValidationError(f"unlisted_goal: only the 'unlisted-goal' scene takes one, not {name!r}")
    lo, hi = _WORKSPACE
    bad = (operator_goals < lo + _BOX_HALF) | (operator_goals > hi - _BOX_HALF)
    outside = np.flatnonzero(np.any(bad, axis=1))
    if outside.size:
        k = int(outside[0])
        raise ValidationError(
            f"goals: goal {k} at {operator_goals[k].tolist()} is outside the workspace "
            f"{lo.tolist()} to {hi.tolist()} m (less a {_BOX_HALF} m margin)"
        )
    default_seq = _DEFAULT_SEQUENCE[name]
    if name == "unlisted-goal":
        default_seq = (known.shape[0],)
    seq = _check_sequence(
        name, default_seq if goal_sequence is None else goal_sequence, operator_goals.shape[0]
    )
    if name == "unlisted-goal" and seq[0] < known.shape[0]:
        raise ValidationError(
            "goal_sequence: the unlisted-goal scene's goal must be the unlisted one "
            f"(index {known.shape[0]}), got {list(seq)}"
        )
    targets = seq[-1:] if name == "change-of-mind" else seq
    task = "pick-place" if name == "two-goal" else "reach"
    model = _build_model(operator_goals, seq, task, timestep, name)
    return Scene(
        name=name,
        model=model,
        known_goals=_ro(known),
        operator_goals=_ro(operator_goals),
        goal_sequence=seq,
        targets=targets,
        hand_scenario=_HAND_SCENARIO[name],
        task=task,
        start=_ro(_START),
        workspace=_ro(_WORKSPACE),
        timestep=timestep,
        control_dt=control_dt,
        ee_mass=_EE_MASS,
        object_mass=_BOX_MASS if task == "pick-place" else 0.0,
        object_half=_BOX_HALF if task == "pick-place" else 0.0,
        reach_tol=reach_tol,
    )


def place_drop(pick: np.ndarray, place: np.ndarray) -> float:
    """How far (m) the place pedestal's top sits below the carried box's bottom at the place goal.

    The operator's hand heads straight for the goal, so a box carried up from a lower pick goal
    arrives from below the pedestal's top; it clears the pedestal's edge if the top is lower by
    the path's rise over the last ``pedestal + box`` half widths, plus 5 mm. The box drops that
    far when released.
    """
    run = float(np.linalg.norm((place - pick)[:2]))
    rise = float(place[2] - pick[2])
    slope = max(rise, 0.0) / max(run, 1e-9)
    return min(0.01 + slope * (_PEDESTAL_HALF + _BOX_HALF), 0.05) if rise > 0 else 0.005


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _build_model(goals: np.ndarray, seq: tuple[int, ...], task: str, timestep: float, name: str) -> Any:
    """The MJCF of a scene, built with MjSpec and compiled."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = f"psychic-{name}"
    spec.option.timestep = timestep
    # Implicit-in-velocity integration keeps the stiff grasp weld and box contacts stable at 500 Hz.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # MuJoCo resets the state silently on a bad acceleration; we want to see it and raise.
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    # An object at rest on its pedestal sleeps (its four box contacts are not solved again until
    # the gripper's weld or a touch wakes it); the actuated end-effector never sleeps.
    spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    box, sphere = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE
    world = spec.worldbody
    world.add_light(name="sun", pos=[0.0, 0.0, 1.5], dir=[0.0, 0.0, -1.0])
    world.add_geom(
        name="table",
        type=box,
        size=[_TABLE_HALF, _TABLE_HALF, 0.02],
        pos=[0.0, 0.0, -0.02],
        rgba=[0.55, 0.45, 0.35, 1.0],
    )
    for k, g in enumerate(goals):
        colour = [0.2, 0.7, 0.3, 0.5] if k in seq else [0.5, 0.5, 0.5, 0.4]
        world.add_geom(
            name=f"goal{k}", type=sphere, size=[0.015, 0, 0], pos=g, rgba=colour, contype=0, conaffinity=0
        )
    ee = world.add_body(name="ee", pos=[0.0, 0.0, 0.0])
    for axis, direction, (lo, hi) in zip("xyz", np.eye(3), _WORKSPACE.T, strict=True):
        ee.add_joint(
            name=f"slide_{axis}",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=direction,
            range=[lo, hi],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
    ee.add_geom(
        name="gripper",
        type=sphere,
        size=[0.015, 0, 0],
        mass=_EE_MASS,
        rgba=[0.2, 0.3, 0.9, 1.0],
        contype=0,
        conaffinity=0,
    )
    for axis in "xyz":
        act = spec.add_actuator(
            name=f"force_{axis}", target=f"slide_{axis}", trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_motor()
    if task == "pick-place":
        pick, place = goals[seq[0]], goals[seq[1]]
        drop = place_drop(pick, place)
        for label, g, gap in (("pick", pick, 0.0), ("place", place, drop)):
            top = g[2] - _BOX_HALF - gap
            if top > 1e-6:
                world.add_geom(
                    name=f"pedestal_{label}",
                    type=box,
                    size=[_PEDESTAL_HALF, _PEDESTAL_HALF, top / 2],
                    pos=[g[0], g[1], top / 2],
                    rgba=[0.6, 0.6, 0.6, 1.0],
                )
        obj = world.add_body(name="object", pos=pick)
        obj.add_freejoint(name="object_free")
        obj.add_geom(
            name="object",
            type=box,
            size=[_BOX_HALF] * 3,
            mass=_BOX_MASS,
            rgba=[0.9, 0.5, 0.1, 1.0],
            friction=[1.0, 0.01, 0.001],
        )
        weld = spec.add_equality(
            name="grasp",
            type=mujoco.mjtEq.mjEQ_WELD,
            name1="ee",
            name2="object",
            objtype=mujoco.mjtObj.mjOBJ_BODY,
        )
        weld.active = False
        # Built in code the weld's anchor defaults to (0, 1, 0): put it at the object's centre. The
        # relative pose is set from the current poses at the moment of the grasp (Physics.grasp).
        weld.data = np.zeros_like(weld.data)
        weld.data[6] = 1.0  # identity relative orientation
        weld.data[10] = 1.0  # torque scale
    return spec.compile()
