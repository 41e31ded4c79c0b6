"""The jump parameters from the Kramers–Moyal moments (paper eq 8–9), written once for numpy and
CasADi: the KM estimator, the online inference and the SINDy model's numpy and symbolic terms
all call :func:`jump_parameters`.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["jump_parameters"]


class _Ops(NamedTuple):
    """Elementwise operations of one array backend, so eq 8–9 is written once for numpy and CasADi."""

    where: Any
    maximum: Any
    minimum: Any
    both: Any
    finite: Any


_NUMPY_OPS = _Ops(
    np.where, np.maximum, np.minimum, np.logical_and, lambda v: np.where(np.isfinite(v), v, 0.0)
)


def _casadi_ops() -> _Ops:
    import casadi as ca

    return _Ops(ca.if_else, ca.fmax, ca.fmin, ca.logic_and, lambda v: v)


def jump_parameters(
    m2: Any,
    m4: Any,
    m6: Any,
    *,
    jump_var: Any = None,
    min_jump_var: Any = 0.0,
    max_rate: float = np.inf,
    floor: float = 1e-12,
    backend: str = "numpy",
) -> tuple[Any, Any, Any]:
    """Eq 8–9 with every division guarded: returns ``(jump_var, jump_rate, diffusion)``.

    ``sigma_b² = M6 / (5 M4)``, ``lambda = M4 / (3 sigma_b⁴)``, ``sigma² = M2 - lambda sigma_b²``.
    ``M4 <= 0`` (or ``M6 <= 0``) means no identifiable jumps: ``lambda = sigma_b² = 0``.
    A given ``jump_var`` (pooled) replaces ``M6 / (5 M4)``. ``min_jump_var`` and ``max_rate``
    bound the jumps to what is identifiable (larger than a step's noise, rarer than every step);
    ``sigma² >= floor``. ``backend="casadi"`` evaluates the same formulas on CasADi expressions
    (the SINDy model's symbolic twin).
    """
    if backend == "casadi":
        ops = _casadi_ops()
    else:
        ops = _NUMPY_OPS
        m2, m4, m6 = np.asarray(m2, float), np.asarray(m4, float), np.asarray(m6, float)
    # Each division only sees a denominator that is positive where its result is used.
    if jump_var is None:
        ok = ops.both(m4 > 0, m6 > 0)
        jv = ops.where(ok, m6 / (5.0 * ops.where(ok, m4, 1.0)), 0.0)
    else:
        jv = ops.where(m4 > 0, jump_var, 0.0)
    jv = ops.where(jv > 0, ops.maximum(jv, min_jump_var), 0.0)
    pos = jv > 0
    safe = ops.where(pos, jv, 1.0)
    lam = ops.where(pos, m4 / (3.0 * safe * safe), 0.0)
    lam = ops.minimum(ops.maximum(ops.finite(lam), 0.0), max_rate)
    jv = ops.where(lam > 0, jv, 0.0)
    return jv, lam, ops.maximum(m2 - lam * jv, floor)
