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

from .controllers import CONTROLLER_NAMES, make_controller, scene_config
from .episode import INFERENCE_MODES, Episode, EpisodeRecord, run_episode
from .experiment import ExperimentResult, run_experiment
from .metrics import METRIC_NAMES, EpisodeMetrics
from .operator import OPERATOR_KINDS, OperatorStep, SimulatedOperator, draw_operator_params
from .physics import MAX_ACCELERATION, Physics, RobotState
from .recording import write_recording
from .scenes import SCENE_NAMES, Scene, make_scene
from .task import PickPlaceTask, ReachTask, Task, make_task

__all__ = [
    "CONTROLLER_NAMES",
    "INFERENCE_MODES",
    "MAX_ACCELERATION",
    "METRIC_NAMES",
    "OPERATOR_KINDS",
    "SCENE_NAMES",
    "Episode",
    "EpisodeMetrics",
    "EpisodeRecord",
    "ExperimentResult",
    "OperatorStep",
    "Physics",
    "PickPlaceTask",
    "ReachTask",
    "RobotState",
    "Scene",
    "SimulatedOperator",
    "Task",
    "draw_operator_params",
    "make_controller",
    "make_scene",
    "make_task",
    "run_episode",
    "run_experiment",
    "scene_config",
    "write_recording",
]
