"""MuJoCo simulation of the shared-control loop, installed as ``psychic.sim``.

Scenes (a table, goals and a Cartesian end-effector built in code), the closed-loop simulated
operator, the episode loop with online inference and a controller of ``psychic.control``, and
the Rerun recording of each episode. Imports MuJoCo and Rerun only when they are used.
"""

if __name__ != "psychic.sim":  # pragma: no cover - exercised by a subprocess test
    raise ImportError(
        f"this directory is the package 'psychic.sim' and cannot be imported as {__name__!r}; "
        "install the project (pip install -e .) and use 'import psychic.sim'."
    )

from .physics import MAX_ACCELERATION, Physics, RobotState
from .scenes import SCENE_NAMES, Scene, make_scene
from .task import PickPlaceTask, ReachTask, Task, make_task

__all__ = [
    "MAX_ACCELERATION",
    "SCENE_NAMES",
    "Physics",
    "PickPlaceTask",
    "ReachTask",
    "RobotState",
    "Scene",
    "Task",
    "make_scene",
    "make_task",
]
