"""What counts as done in a scene: reaching its targets, or grasping, carrying and placing.

A task watches the physics once per control period (:meth:`Task.update`), acts where the
scene's task needs it (the pick-and-place task grasps and releases, standing in for the
operator's gripper button) and records when each target was reached. The base class holds the
bookkeeping; :class:`ReachTask` and :class:`PickPlaceTask` say only what differs.
"""

from __future__ import annotations

import math

import numpy as np

from psychic._validation import as_positive

from .physics import Physics
from .scenes import Scene

__all__ = ["PickPlaceTask", "ReachTask", "Task", "make_task"]


class Task:
    """Progress through ``scene.targets`` in order.

    Parameters
    ----------
    scene : Scene
    hold_s : float
        Seconds the end-effector must stay within ``scene.reach_tol`` of a target to reach it
        (a pass-through does not count).

    Attributes
    ----------
    target_times : (n_targets,) time (s) each target was reached, NaN until then.
    success : all targets done (for pick and place: the object rests at the place goal).
    success_time : time (s) of success, NaN until then.
    """

    def __init__(self, scene: Scene, *, hold_s: float = 0.1) -> None:
        self.scene = scene
        self.hold_s = as_positive("hold_s", hold_s, allow_zero=True)
        self.reset()

    def reset(self) -> None:
        self.stage = 0
        self.target_times = np.full(len(self.scene.targets), np.nan)
        self.success = False
        self.success_time = float("nan")
        self._near_since: float | None = None

    def _held_near(self, p: np.ndarray, point: np.ndarray, now: float) -> bool:
        """The end-effector at ``p`` has been within ``reach_tol`` of ``point`` for ``hold_s``."""
        ahead = p - point
        near = math.sqrt(ahead.dot(ahead)) < self.scene.reach_tol  # np.linalg.norm's formula for a vector
        if not near:
            self._near_since = None
            return False
        if self._near_since is None:
            self._near_since = now
        return now - self._near_since >= self.hold_s - 1e-9

    def _target(self, k: int) -> np.ndarray:
        return self.scene.operator_goals[self.scene.targets[k]]

    def _done(self, t: float) -> None:
        self.success, self.success_time = True, t

    def update(self, physics: Physics, t: float | None = None) -> list[str]:
        """Advance the task after a control period; returns event labels (e.g. ``"grasp"``).

        ``t`` is now (s), the loop's clock; the physics' own time by default.
        """
        return self._update(physics, physics.time if t is None else float(t))

    def _update(self, physics: Physics, now: float) -> list[str]:  # pragma: no cover - abstract
        raise NotImplementedError


class ReachTask(Task):
    """Reach the targets in order (the last goal of a change of mind, the unlisted goal...)."""

    def _update(self, physics: Physics, now: float) -> list[str]:
        if self.success or not self._held_near(physics.state.p, self._target(self.stage), now):
            return []
        self.target_times[self.stage] = now
        events = [f"reached target {self.scene.targets[self.stage]}"]
        self.stage += 1
        self._near_since = None
        if self.stage == len(self.scene.targets):
            self._done(now)
            events.append("success")
        return events


class PickPlaceTask(Task):
    """Grasp the object where it lies, carry it, release it at the place goal, let it settle.

    Grasping needs the end-effector held within ``reach_tol`` of the object's centre; releasing
    needs it held within ``reach_tol`` of the place goal and slower than ``release_speed`` (m/s)
    (an operator opens the gripper once the object is over its place, not in passing). Success
    is the released object at rest (speed below ``rest_speed``) within ``place_tol`` of its
    resting point on the place pedestal (``scene.place_point``, just below the place goal). An
    object that comes to rest elsewhere can be grasped again.
    """

    def __init__(
        self,
        scene: Scene,
        *,
        hold_s: float = 0.1,
        place_tol: float = 0.05,
        rest_speed: float = 0.02,
        release_speed: float = 0.1,
    ) -> None:
        self.place_tol = as_positive("place_tol", place_tol)
        self.rest_speed = as_positive("rest_speed", rest_speed)
        self.release_speed = as_positive("release_speed", release_speed)
        super().__init__(scene, hold_s=hold_s)

    def reset(self) -> None:
        super().reset()
        self.phase = "pick"  # pick -> carry -> settle -> (done | pick)

    def _update(self, physics: Physics, now: float) -> list[str]:
        if self.success:
            return []
        obj, _ = physics.object_pose()
        p, v = physics.state
        if self.phase == "pick" and self._held_near(p, obj, now):
            physics.grasp()
            self.phase, self._near_since = "carry", None
            if np.isnan(self.target_times[0]):
                self.target_times[0] = now
            return ["grasp"]
        # The speed is read only in the carry phase (np.linalg.norm's formula for a vector).
        if (
            self.phase == "carry"
            and self._held_near(p, self._target(1), now)
            and math.sqrt(v.dot(v)) < self.release_speed
        ):
            physics.release()
            self.phase, self._near_since = "settle", None
            self.target_times[1] = now
            return ["release"]
        if self.phase == "settle":
            speed = float(np.linalg.norm(physics.object_velocity()))
            if speed < self.rest_speed:
                if np.linalg.norm(obj - self.scene.place_point) < self.place_tol:
                    self._done(now)
                    return ["success"]
                self.phase = "pick"
                return ["object at rest off the place goal"]
        return []


def make_task(scene: Scene, **kwargs) -> Task:
    """The task of ``scene`` (:class:`PickPlaceTask` for ``two-goal``, else :class:`ReachTask`)."""
    return PickPlaceTask(scene, **kwargs) if scene.task == "pick-place" else ReachTask(scene, **kwargs)
