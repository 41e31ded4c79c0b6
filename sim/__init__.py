"""MuJoCo simulation of the shared-control loop, installed as ``psychic.sim`` (DESIGN §1, §5)."""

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
