"""Stepping a scene: commanded accelerations in, checked physics states out.

:class:`Physics` owns a private copy of the scene's model and its ``MjData``. One
:meth:`Physics.advance` runs one control period (``scene.n_substeps`` physics steps) with the
force ``F = m (u - gravity)`` held (see :mod:`psychic.sim.scenes` for why that realises the
acceleration ``u``), then checks the result. MuJoCo reports trouble (a NaN control, a NaN or
huge position, velocity or acceleration, a full contact buffer) in ``data.warning`` and, by
default, silently resets the state; the scenes switch that auto-reset off, and every period
ends with a check of the warning counters and of the state's finiteness and magnitude that
raises :class:`psychic.exceptions.SimulationError`. MuJoCo's warning text goes to a handler
installed for the duration of the steps (so no ``MUJOCO_LOG.TXT`` lands in the working
directory) and into the error message.
"""

from __future__ import annotations

import copy
import math
from typing import Any, NamedTuple

import numpy as np

from psychic._validation import as_array
from psychic.exceptions import SimulationError, ValidationError

from .scenes import Scene

__all__ = ["MAX_ACCELERATION", "Physics", "RobotState"]

MAX_ACCELERATION = 100.0  # m/s²: a larger command is a controller fault, not a request
_MAX_SPEED = 50.0  # m/s: beyond this the state has run away
_MAX_POSITION = 10.0  # m from the origin


class RobotState(NamedTuple):
    """End-effector position ``p`` (3,) in metres and velocity ``v`` (3,) in m/s."""

    p: np.ndarray
    v: np.ndarray


def _index(addresses: Any) -> np.ndarray:
    """``addresses`` as an intp index array. numpy gathers (and scatters) a few entries by an intp
    array faster than it slices and copies them; MuJoCo's int32 addresses would be converted on
    every use, which costs several times more."""
    return np.array(addresses, dtype=np.intp)


class Physics:
    """A scene's physics, one control period at a time.

    Parameters
    ----------
    scene : Scene
        From :func:`psychic.sim.make_scene`; its model is copied, so several ``Physics`` can
        share a scene.
    """

    def __init__(self, scene: Scene) -> None:
        import mujoco

        if not isinstance(scene, Scene):
            raise ValidationError(f"scene: expected a psychic.sim.Scene, got {type(scene).__name__}")
        self.scene = scene
        self.model = copy.copy(scene.model)
        self.data = mujoco.MjData(self.model)
        # Views onto MjData's own buffers (fixed for its lifetime): each read of data.qpos and the
        # like builds a new array object, and the loop reads them several times per period.
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._mujoco = mujoco
        m = self.model
        self._qadr = _index([m.jnt_qposadr[m.joint(f"slide_{a}").id] for a in "xyz"])
        self._vadr = _index([m.jnt_dofadr[m.joint(f"slide_{a}").id] for a in "xyz"])
        self._act = _index([m.actuator(f"force_{a}").id for a in "xyz"])
        self._gravity = np.array(m.opt.gravity, dtype=float)
        self._has_object = scene.task == "pick-place"
        if self._has_object:
            q, v = m.jnt_qposadr[m.joint("object_free").id], m.jnt_dofadr[m.joint("object_free").id]
            self._obj_p, self._obj_quat = _index(range(q, q + 3)), _index(range(q + 3, q + 7))
            self._obj_v = _index(range(v, v + 3))
            self._weld = m.equality("grasp").id
        # Per control period the grasp offset shrinks by this factor (time constant 0.1 s).
        self._centring = float(np.exp(-scene.control_dt / 0.1))
        self._n_warn = int(mujoco.mjtWarning.mjNWARNING)
        self._warn_names = [mujoco.mjtWarning(i).name for i in range(self._n_warn)]
        self.n_periods = 0
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, start: Any = None) -> None:
        """Back to the scene's start (or ``start`` (3,) m) at rest, object on its pedestal."""
        mj = self._mujoco
        mj.mj_resetData(self.model, self.data)
        p0 = self.scene.start if start is None else as_array("start", start, shape=(3,))
        self.data.qpos[self._qadr] = p0
        if self._has_object:
            self.data.eq_active[self._weld] = 0
        self.grasped = False
        self.faulted = False
        self.n_periods = 0
        mj.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self.data.time)

    @property
    def state(self) -> RobotState:
        """End-effector position and velocity (copies)."""
        return RobotState(self._qpos[self._qadr], self._qvel[self._vadr])  # gathers are copies

    def robot_state(self) -> np.ndarray:
        """``[p, v]`` (6,), the controllers' ``robot_state``."""
        return np.concatenate([self._qpos[self._qadr], self._qvel[self._vadr]])

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The carried object's centre (3,) m and orientation quaternion (4,) (w, x, y, z)."""
        if not self._has_object:
            raise ValidationError(f"scene {self.scene.name!r} has no object")
        # From qpos, not xpos: after mj_step, xpos still holds the kinematics of the last substep's start.
        return self._qpos[self._obj_p], self._qpos[self._obj_quat]

    def object_velocity(self) -> np.ndarray:
        """The object's linear velocity (3,) m/s."""
        if not self._has_object:
            raise ValidationError(f"scene {self.scene.name!r} has no object")
        return self._qvel[self._obj_v]

    # --------------------------------------------------------------- grasping
    def grasp(self) -> None:
        """Weld the object to the gripper in their current relative pose (no snap).

        Over the next control periods the weld's offset decays to zero with a 0.1 s time
        constant: the object is drawn onto the grasp point, as closing fingers centre it.
        """
        if not self._has_object:
            raise ValidationError(f"scene {self.scene.name!r} has no object to grasp")
        mj, m, d = self._mujoco, self.model, self.data
        obj, quat = self.object_pose()
        # Weld data: anchor on the object (its centre), the object's position and orientation in
        # the gripper's frame (the gripper never rotates: slide joints only), torque scale.
        m.eq_data[self._weld, 0:3] = 0.0
        m.eq_data[self._weld, 3:6] = obj - d.qpos[self._qadr]
        m.eq_data[self._weld, 6:10] = quat
        m.eq_data[self._weld, 10] = 1.0
        d.eq_active[self._weld] = 1
        self.grasped = True
        mj.mj_forward(m, d)

    def release(self) -> None:
        """Switch the weld off: the object falls free."""
        if not self._has_object:
            raise ValidationError(f"scene {self.scene.name!r} has no object to release")
        self.data.eq_active[self._weld] = 0
        self.grasped = False
        self._mujoco.mj_forward(self.model, self.data)

    # ---------------------------------------------------------------- stepping
    def force_for(self, u: np.ndarray) -> np.ndarray:
        """Actuator forces (3,) N that realise the acceleration ``u`` (3,) m/s² with gravity cancelled."""
        mass = self.scene.ee_mass + (self.scene.object_mass if self.grasped else 0.0)
        return mass * (u - self._gravity)

    def advance(self, u: Any, n_steps: int | None = None) -> RobotState:
        """Hold the acceleration command ``u`` (3,) m/s² for one control period and check the result.

        Raises
        ------
        SimulationError
            ``u`` is not finite or exceeds ``MAX_ACCELERATION``; MuJoCo raised a warning during the
            steps; or the state is non-finite or has run away. The state is left as it was found
            (nothing is reset), so it can be inspected.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (3,):
            raise ValidationError(f"u: expected an acceleration of shape (3,), got {u.shape}")
        values = u.tolist()
        ok = all(-MAX_ACCELERATION <= a <= MAX_ACCELERATION for a in values)  # NaN fails
        if not ok and not all(map(math.isfinite, values)):
            raise SimulationError(
                f"u: non-finite acceleration command {u.tolist()} at t = {self.time:.3f} s "
                f"(control period {self.n_periods}); it was not applied"
            )
        if not ok:
            raise SimulationError(
                f"u: acceleration command {u.tolist()} m/s² exceeds {MAX_ACCELERATION} m/s² at "
                f"t = {self.time:.3f} s (control period {self.n_periods}); it was not applied"
            )
        self._ctrl[self._act] = self.force_for(u)
        if self.grasped and self._centring < 1.0:
            # The closing gripper draws the object's centre onto the grasp point.
            self.model.eq_data[self._weld, 3:6] *= self._centring
        self.step_raw(self.scene.n_substeps if n_steps is None else n_steps)
        self.n_periods += 1
        return self.state

    def step_raw(self, n_steps: int) -> None:
        """``n_steps`` physics steps on the current controls, then the checks (see :meth:`advance`)."""
        if self.faulted:
            raise SimulationError("the physics failed at an earlier step; reset() before stepping again")
        mj = self._mujoco
        messages: list[str] = []
        t0 = self.time
        # MuJoCo's warning text goes to messages, not stdout and MUJOCO_LOG.TXT, for the steps only
        # (a try/finally: a context manager per control period costs more than the rest of it).
        previous = mj.get_mju_user_warning()
        mj.set_mju_user_warning(messages.append)
        try:
            mj.mj_step(self.model, self.data, nstep=int(n_steps))
        finally:
            mj.set_mju_user_warning(previous)
        self.check(t0, messages)

    def check(self, t0: float, messages: list[str] | None = None) -> None:
        """Raise :class:`SimulationError` on a MuJoCo warning or a bad state (no reset).

        MuJoCo reports the first occurrence of each warning through the warning handler, so the
        captured ``messages`` signal one at no cost; the counters (slow to read from Python) are
        read for the error message, or when a state check fails. After an error the physics
        refuses to step until :meth:`reset`.
        """
        d = self.data
        qpos, qvel = self._qpos, self._qvel
        # NaN fails both comparisons: one test per entry covers finiteness and magnitude (a few
        # entries: Python floats cost less than two numpy reductions)
        if (
            not messages
            and all(-_MAX_SPEED <= w <= _MAX_SPEED for w in qvel.tolist())
            and all(-_MAX_POSITION <= q <= _MAX_POSITION for q in qpos.tolist())
        ):
            return
        finite = bool(np.isfinite(qpos).all() and np.isfinite(qvel).all())
        self.faulted = True
        where = f"between t = {t0:.3f} s and {self.time:.3f} s (control period {self.n_periods})"
        raised = [
            f"{self._warn_names[i]} x{d.warning[i].number} (info {d.warning[i].lastinfo})"
            for i in range(self._n_warn)
            if d.warning[i].number > 0
        ]
        if raised or messages:
            text = "; ".join(m.strip() for m in (messages or [])) or "no message"
            raise SimulationError(f"MuJoCo warning {where}: {', '.join(raised) or 'warning'}: {text}")
        if not finite:
            raise SimulationError(f"non-finite state {where}: qpos {qpos.tolist()}, qvel {qvel.tolist()}")
        i = int(np.argmax(np.abs(qvel)))
        raise SimulationError(
            f"unstable state {where}: |qvel| up to {abs(qvel[i]):.3g} (limit {_MAX_SPEED} m/s), "
            f"|qpos| up to {np.max(np.abs(qpos)):.3g} (limit {_MAX_POSITION} m)"
        )
