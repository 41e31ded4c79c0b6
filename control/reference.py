"""The slow reference: the MPC's QP, from the same data, solved by CasADi's IPOPT.

:class:`ReferenceQP` builds one ``nlpsol("ipopt")`` on the QP's fixed structure (``P``'s
pattern and ``A``) with ``P``'s values and ``q`` as parameters, so each call solves exactly the
problem OSQP was given (:class:`~psychic.control.qp.QPData`) with an interior-point method and
tight tolerances. The tests hold OSQP's solutions to it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from psychic.exceptions import SolverError

from .qp import QPData, QPStructure, objective

__all__ = ["ReferenceQP", "ReferenceSolution"]


class ReferenceSolution(NamedTuple):
    """IPOPT's ``z``, the full cost (``½ zᵀPz + qᵀz + c``) and its return status."""

    z: np.ndarray
    cost: float
    status: str


class ReferenceQP:
    """IPOPT on the QP structure ``qp``; :meth:`solve` takes the per-step :class:`QPData`.

    Parameters
    ----------
    qp : QPStructure
    tol : float
        IPOPT's ``tol`` (its convergence tolerance on the scaled KKT error).
    """

    def __init__(self, qp: QPStructure, *, tol: float = 1e-10) -> None:
        import casadi as ca

        self.qp = qp
        n = qp.P.shape[0]
        z = ca.SX.sym("z", n)
        px = ca.SX.sym("Px", qp.P.nnz)
        q = ca.SX.sym("q", n)
        cols = np.repeat(np.arange(n), np.diff(qp.P.indptr))
        rows = qp.P.indices
        # ½ zᵀ P z with P given by its upper triangle: off-diagonal entries count twice
        weight = np.where(rows == cols, 0.5, 1.0)
        quad = ca.sum1(px * ca.DM(weight) * z[rows.tolist()] * z[cols.tolist()])
        f = quad + ca.dot(q, z)
        A = qp.A.tocsc()
        g = ca.mtimes(ca.DM(ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist()),
                            A.data), z)  # fmt: skip
        opts = {
            "ipopt.tol": tol, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes",
            "ipopt.max_iter": 500,
        }  # fmt: skip
        self._solver = ca.nlpsol(
            "mpc_reference", "ipopt", {"x": z, "p": ca.vertcat(px, q), "f": f, "g": g}, opts
        )

    def solve(self, data: QPData) -> ReferenceSolution:
        """Solve the QP ``data``; raises SolverError when IPOPT does not converge."""
        sol = self._solver(
            p=np.concatenate([data.Px, data.q]), lbg=data.l, ubg=data.u, x0=np.zeros(self.qp.P.shape[0])
        )
        status = self._solver.stats()["return_status"]
        z = np.asarray(sol["x"]).ravel()
        if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            raise SolverError(f"IPOPT did not solve the reference QP: {status}")
        return ReferenceSolution(z, objective(self.qp, data, z), status)
