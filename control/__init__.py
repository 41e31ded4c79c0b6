"""Shared-control MPC, installed as ``psychic.control``.

The operator model's CasADi export rolls the hand forward over the horizon; a convex QP
(OSQP, built once, values updated per step) tracks that prediction and, weighted by the
arbitration level from the online belief, pulls toward the inferred goal; one safety gate
with a fallback chain guards every command of every controller. Baselines from the
shared-autonomy literature share the same ``step`` and gate.

This package imports CasADi and OSQP; the core ``psychic`` does not.
"""

if __name__ != "psychic.control":  # pragma: no cover - exercised by a subprocess test
    raise ImportError(
        f"this directory is the package 'psychic.control' and cannot be imported as {__name__!r}; "
        "install the project (pip install -e .) and use 'import psychic.control'. A top-level "
        "'control' would also shadow python-control."
    )

from .arbitration import NO_JUMP, Arbitration, JumpMemory, arbitration, confidence_ramp
from .base import Controller
from .baselines import DirectTeleop, HindsightAssistance, PolicyBlending
from .command import FALLBACKS, Command
from .config import MPCConfig
from .export import export_operator, export_qp, qp_data_function
from .gate import Gate, Proposal
from .limits import clip_command, operator_command
from .mpc import LastProblem, QPArgs, SharedControlMPC
from .operator_dynamics import OperatorDynamics, operator_function
from .qp import QPData, QPStructure, build_qp, objective, qp_data
from .reference import ReferenceQP, ReferenceSolution

__all__ = [
    "FALLBACKS",
    "NO_JUMP",
    "Arbitration",
    "Command",
    "Controller",
    "DirectTeleop",
    "Gate",
    "HindsightAssistance",
    "JumpMemory",
    "LastProblem",
    "MPCConfig",
    "OperatorDynamics",
    "PolicyBlending",
    "Proposal",
    "QPArgs",
    "QPData",
    "QPStructure",
    "ReferenceQP",
    "ReferenceSolution",
    "SharedControlMPC",
    "arbitration",
    "build_qp",
    "clip_command",
    "confidence_ramp",
    "export_operator",
    "export_qp",
    "objective",
    "operator_command",
    "operator_function",
    "qp_data",
    "qp_data_function",
]
