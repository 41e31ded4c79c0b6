"""Export for external controllers: the operator dynamics and the MPC's QP data as CasADi files.

- :func:`export_operator`: the model's parametric terms ``operator_p(x, g, p)`` and, with a
  horizon, the rollout ``operator_rollout(x0, g, p) -> (mean, var)`` as ``.casadi`` files (and C
  source with ``c_code=True``).
- :func:`export_qp`: ``mpc_qp_data(p0, v0, a_prev, target, weights, alpha, goal) -> (Px, q, l, u,
  c)`` (the per-step values, the same formulas as :func:`psychic.control.qp.qp_data`) and
  ``mpc_qp_matrices() -> (P, A)`` (the fixed sparse matrices, ``P`` upper triangular with its
  base values), so any OSQP binding can rebuild and drive the same QP.

``target`` and ``weights`` are vectors of N*D values, step-major (numpy's ``ravel`` of (N, D)).

Trusted input only: a ``.casadi`` file is a serialised program, and loading C source or a
compiled library runs native code. Load only files you produced.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .operator_dynamics import OperatorDynamics, operator_function
from .qp import QPStructure

__all__ = ["export_operator", "export_qp", "qp_data_function"]


def _c_code(functions: list[Any], path: Path) -> Path:
    import casadi as ca

    gen = ca.CodeGenerator(path.name, {"with_header": True})
    for f in functions:
        gen.add(f)
    gen.generate(str(path.parent) + os.sep)
    return path


def export_operator(
    model: Any,
    path: str | os.PathLike[str],
    *,
    n_steps: int | None = None,
    dt: float | None = None,
    c_code: bool = False,
) -> list[Path]:
    """Write ``model``'s parametric terms to ``path`` (``.casadi``); with ``n_steps`` and ``dt``
    also ``<stem>_rollout.casadi``; with ``c_code`` a ``<stem>.c`` (and header) of them all.

    Returns the files written. The coefficients to pass as ``p`` are ``model.parameter_vector()``.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    f = operator_function(model).function
    f.save(str(p))
    out, functions = [p], [f]
    if n_steps is not None:
        roll = OperatorDynamics(model, n_steps, dt if dt is not None else 0.05).function
        rp = p.with_name(p.stem + "_rollout.casadi")
        roll.save(str(rp))
        out.append(rp)
        functions.append(roll)
    if c_code:
        out.append(_c_code(functions, p.with_suffix(".c")))
    return out


def qp_data_function(qp: QPStructure) -> Any:
    """``casadi.Function("mpc_qp_data", ...)``: :func:`~psychic.control.qp.qp_data` in CasADi."""
    import casadi as ca

    d, n, dt = qp.n_axes, qp.horizon, qp.dt
    nd = n * d
    p0, v0, a_prev, goal = (ca.SX.sym(s, d) for s in ("p0", "v0", "a_prev", "goal"))
    target, weights = ca.SX.sym("target", nd), ca.SX.sym("weights", nd)
    alpha = ca.SX.sym("alpha")
    aq = alpha * qp.goal_weight
    goal_rep = ca.repmat(goal, n, 1)  # step-major: goal repeated once per step
    values = ca.vertcat(2 * (weights + aq), ca.DM(qp.a_diag), ca.DM(qp.a_off))
    px = values[qp.px_order.tolist()]
    a_prev_s = dt**2 * a_prev
    q = ca.vertcat(-2 * (weights * target + aq * goal_rep), ca.SX.zeros(nd), -2 * qp.jerk_weight * a_prev_s,
                   ca.SX.zeros(nd - d))  # fmt: skip
    rows = qp.l.shape[0]
    p1 = p0 + dt * v0
    j0 = qp.row_j0.start

    def bounds(base: np.ndarray) -> Any:
        parts = [p1, ca.DM(base[d:nd]), v0, ca.DM(base[nd + d : j0]), ca.DM(base[j0 : j0 + d]) + a_prev,
                 ca.DM(base[j0 + d : rows])]  # fmt: skip
        return ca.vertcat(*parts)

    c = ca.dot(weights, target**2) + n * aq * ca.dot(goal, goal) + qp.jerk_weight * ca.dot(a_prev_s, a_prev_s)
    return ca.Function(
        "mpc_qp_data",
        [p0, v0, a_prev, target, weights, alpha, goal],
        [px, q, bounds(qp.l), bounds(qp.u), c],
        ["p0", "v0", "a_prev", "target", "weights", "alpha", "goal"],
        ["Px", "q", "l", "u", "c"],
    )


def export_qp(qp: QPStructure, path: str | os.PathLike[str], *, c_code: bool = False) -> list[Path]:
    """Write ``mpc_qp_data`` to ``path`` (``.casadi``) and ``mpc_qp_matrices`` to
    ``<stem>_matrices.casadi``; with ``c_code`` a ``<stem>.c`` of both. Returns the files."""
    import casadi as ca

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = qp_data_function(qp)
    data.save(str(p))

    def dm(m: Any) -> Any:
        m = m.tocsc()
        sparsity = ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist())
        return ca.DM(sparsity, m.data)

    matrices = ca.Function("mpc_qp_matrices", [], [dm(qp.P), dm(qp.A)], [], ["P", "A"])
    mp = p.with_name(p.stem + "_matrices.casadi")
    matrices.save(str(mp))
    out = [p, mp]
    if c_code:
        out.append(_c_code([data, matrices], p.with_suffix(".c")))
    return out
