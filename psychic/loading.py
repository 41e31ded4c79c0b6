"""Load any saved operator model by the kind its file declares (kept apart from the models so that
they import the base class without a cycle)."""

from __future__ import annotations

import os
from typing import Any

from ._persist import read_model
from .linear import LinearOperator
from .nll import NLLOperator
from .operator import OperatorModel
from .sindy import SindyOperator

__all__ = ["load_model"]

_KINDS: dict[str, Any] = {"sindy": SindyOperator, "nll": NLLOperator, "linear": LinearOperator}


def load_model(path: str | os.PathLike[str]) -> OperatorModel:
    """Load a saved SINDy, NLL or linear operator model (schema-versioned JSON, never pickle)."""
    kind, _ = read_model(path, tuple(_KINDS))
    return _KINDS[kind].load(path)
