"""The controllers of ``psychic.control`` by name, configured for a scene.

A thin adapter: the loop asks for a controller by name and gets it built with the scene's
control period and workspace. The MPC needs an operator model at construction; the loop
builds it from the first belief's model (every later snapshot of the same online inference has
the same CasADi structure, so the MPC follows them without a rebuild).
"""

from __future__ import annotations

from typing import Any

from psychic._validation import as_choice
from psychic.exceptions import ValidationError

from .scenes import Scene

__all__ = ["CONTROLLER_NAMES", "controller_name", "make_controller", "scene_config"]

CONTROLLER_NAMES = ("direct", "blend", "hindsight", "mpc")
_CLASSES = {
    "direct": "DirectTeleop",
    "blend": "PolicyBlending",
    "hindsight": "HindsightAssistance",
    "mpc": "SharedControlMPC",
}


def scene_config(scene: Scene, config: Any = None, **overrides: Any) -> Any:
    """An ``MPCConfig`` with the scene's control period and workspace (and ``overrides``).

    ``config`` (an ``MPCConfig``) supplies the other settings; its ``dt`` and ``workspace`` are
    replaced by the scene's.
    """
    from psychic.control import MPCConfig

    base = MPCConfig() if config is None else config
    if not isinstance(base, MPCConfig):
        raise ValidationError(f"config: expected a psychic.control.MPCConfig, got {type(base).__name__}")
    lo, hi = scene.workspace
    return base.replace(
        n_axes=3, dt=scene.control_dt, workspace=(tuple(lo.tolist()), tuple(hi.tolist())), **overrides
    )


def make_controller(name: str, config: Any, model: Any = None) -> Any:
    """A controller of ``psychic.control`` by name (``CONTROLLER_NAMES``); ``"mpc"`` needs ``model``."""
    import psychic.control as control

    name = as_choice("controller", name, CONTROLLER_NAMES)
    cls = getattr(control, _CLASSES[name], None)
    if cls is None:
        raise ValidationError(
            f"controller: psychic.control has no {_CLASSES[name]} (needed for {name!r}) in this version"
        )
    if name == "mpc":
        if model is None:
            raise ValidationError("model: the MPC needs an operator model (the first belief's)")
        return cls(model, config)
    return cls(config)


def controller_name(controller: Any) -> str:
    """The short name of a controller instance (its class name when it is not one of ours)."""
    cls = type(controller).__name__
    for short, long in _CLASSES.items():
        if long == cls:
            return short
    return cls
