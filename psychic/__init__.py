"""Psychic: intent inference for teleoperation from jump-drift-diffusion models of the hand.

The core (this package) never imports MuJoCo, Rerun or CasADi; ``psychic.control`` and
``psychic.sim`` do, on demand.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .exceptions import (
    InsufficientDataError,
    ModelFileError,
    NotFittedError,
    PsychicError,
    RecordingError,
    SimulationError,
    SolverError,
    ValidationError,
)
from .goal_calibration import Reliability, reliability
from .goal_dynamics import GoalDynamicsFit, fit_goal_dynamics
from .goal_metrics import BayesianGoalFilter, BayesianGoalPosterior, GoalMetrics, goal_metrics
from .goals import GOAL_MODES, GoalTracker
from .hand import HandProcess, HandStep, Intent, StepNoise, draw_step_noise
from .jump_law import jump_parameters
from .jumps import JumpDetector, JumpMetrics, QRatio, jump_metrics, q_ratio
from .kramers_moyal import KMSummary, KramersMoyal
from .linear import JumpDiffusionParams, LinearOperator
from .loading import load_model
from .nll import NLLOperator
from .online import Belief, OnlineInference
from .operator import OperatorModel, Rollout, Terms, Transition
from .operator_params import OperatorParams
from .parallel import map_records
from .reach_set import ReachSet
from .reachability import Coverage, coverage, reachability, reachability_naive
from .settle import settledness
from .sindy import SindyOperator
from .study import StudyResult, make_cohort, run_study
from .synthetic import SCENARIOS, GroundTruth, Simulated, default_goals, simulate_operator
from .trajectory import Trajectory, load_trajectory, save_trajectory

try:
    __version__ = version("psychic-teleop")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = [
    "GOAL_MODES",
    "SCENARIOS",
    "BayesianGoalFilter",
    "BayesianGoalPosterior",
    "Belief",
    "Coverage",
    "GoalDynamicsFit",
    "GoalMetrics",
    "GoalTracker",
    "GroundTruth",
    "HandProcess",
    "HandStep",
    "InsufficientDataError",
    "Intent",
    "JumpDetector",
    "JumpDiffusionParams",
    "JumpMetrics",
    "KMSummary",
    "KramersMoyal",
    "LinearOperator",
    "ModelFileError",
    "NLLOperator",
    "NotFittedError",
    "OnlineInference",
    "OperatorModel",
    "OperatorParams",
    "PsychicError",
    "QRatio",
    "ReachSet",
    "RecordingError",
    "Reliability",
    "Rollout",
    "Simulated",
    "SimulationError",
    "SindyOperator",
    "SolverError",
    "StepNoise",
    "StudyResult",
    "Terms",
    "Trajectory",
    "Transition",
    "ValidationError",
    "__version__",
    "coverage",
    "default_goals",
    "draw_step_noise",
    "fit_goal_dynamics",
    "goal_metrics",
    "jump_metrics",
    "jump_parameters",
    "load_model",
    "load_trajectory",
    "make_cohort",
    "map_records",
    "q_ratio",
    "reachability",
    "reachability_naive",
    "reliability",
    "run_study",
    "save_trajectory",
    "settledness",
    "simulate_operator",
]
