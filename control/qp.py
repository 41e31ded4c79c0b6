"""The MPC's quadratic program in OSQP form, built once from an :class:`MPCConfig` (pure functions).

Robot: a point double integrator per axis, exact over a step of dt (zero-order hold),

    p_{k+1} = p_k + dt v_k + dt²/2 a_k,      v_{k+1} = v_k + dt a_k.

Decision variables ``z = [p_1..p_N, dt v_1..dt v_N, dt² a_0..dt² a_{N-1}]`` (each block (N, D),
row-major: step, then axis): velocity and acceleration enter as the displacements they cause
per step, in metres like the positions. In m/s and m/s² the dynamics' coefficients span
1 to dt²/2 = 1.25e-3 and the cost's diagonal 2 to 2R; ADMM then needed over 7000 iterations
on a saturated reach that takes it under 1000 in these units. ``p_0, v_0`` (the measured
state) and the previous command ``a_{-1}`` are data.
Cost, with ĥ_k the operator's predicted hand and g* the assisted goal,

    sum_{k=1..N} sum_d w_kd (p_kd - ĥ_kd)² + alpha Q ||p_k - g*||²
      + sum_{k=0..N-1} R ||a_k||² + S ||a_k - a_{k-1}||²,

as ``½ zᵀ P z + qᵀ z + c``. Constraints ``l <= A z <= u``, each row in its physical unit: the
dynamics (equalities), the workspace box on p_k, ``|v_k| <= max_speed``, ``|a_k| <= max_accel``
and ``|a_k - a_{k-1}| <= max_jerk dt``.

``A`` is constant. ``P``'s sparsity is fixed (every p diagonal entry is stored even when its
weight is 0), so per step only ``q``, ``l``, ``u`` and ``P``'s values ``Px`` change:
:func:`qp_data` computes them from the state, the rollout, the weights and alpha.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .config import MPCConfig

__all__ = [
    "QPData", "QPStructure", "build_qp", "objective", "qp_data", "split_solution", "track_weights",
    "violation",
]  # fmt: skip


class QPStructure(NamedTuple):
    """The fixed part of the QP: sizes, ``P``'s pattern, ``A`` and the index maps."""

    n_axes: int
    horizon: int
    dt: float
    P: sp.csc_matrix  # upper triangle, values at alpha = 0 and unit tracking weights
    A: sp.csc_matrix
    l: np.ndarray  # noqa: E741 - OSQP's name; bounds with zero state and zero previous command
    u: np.ndarray
    p_slice: slice  # the p block of z
    v_slice: slice
    a_slice: slice
    px_order: np.ndarray  # P.data[j] = values[px_order[j]], values = [p diag, a diag, a off-diag]
    a_diag: np.ndarray  # the constant a-block diagonal values
    a_off: np.ndarray  # the constant a-block off-diagonal values
    row_p0: slice  # rows of the first position and velocity updates (hold p_0, v_0)
    row_v0: slice
    row_j0: slice  # rows of the first jerk bound (hold a_{-1})
    goal_weight: float
    jerk_weight: float
    shift_index: np.ndarray  # z[shift_index] = the solution one step on (last step repeated)


class QPData(NamedTuple):
    """Per-step values: ``P.data`` (``Px``), ``q``, ``l``, ``u`` and the constant ``c`` of the cost."""

    Px: np.ndarray
    q: np.ndarray
    l: np.ndarray  # noqa: E741 - OSQP's name
    u: np.ndarray
    c: float


def build_qp(config: MPCConfig) -> QPStructure:
    """The QP's fixed structure for ``config`` (sizes, ``P`` pattern, ``A``, base bounds)."""
    d, n, dt = config.n_axes, config.horizon, config.dt
    nd = n * d
    ps, vs, as_ = slice(0, nd), slice(nd, 2 * nd), slice(2 * nd, 3 * nd)
    nz = 3 * nd
    eye = sp.identity(nd, format="csr")
    shift = sp.kron(sp.eye(n, k=-1), sp.identity(d), format="csr")  # row k picks step k-1
    # dynamics p_{k+1} = p_k + V_k + A_k / 2 (m) and (V_{k+1} - V_k - A_k) / dt = 0 (m/s), with
    # V = dt v, A = dt² a; p_0 and v_0 move to the bounds of the first rows. Every row is in
    # its physical unit (m, m/s, m/s²): OSQP's equilibration converges far faster from there
    # than from rows in the scaled unit (measured on saturated reaches).
    dyn_p = sp.hstack([eye - shift, -shift, -0.5 * eye])
    dyn_v = sp.hstack([sp.csr_matrix((nd, nd)), eye - shift, -eye]) / dt
    box = sp.diags(np.concatenate([np.ones(nd), np.full(nd, 1 / dt), np.full(nd, 1 / dt**2)]), format="csr")
    jerk = sp.hstack([sp.csr_matrix((nd, 2 * nd)), eye - shift]) / dt**2
    A = sp.vstack([dyn_p, dyn_v, box, jerk], format="csc")
    A.sort_indices()

    lo = np.tile(config.workspace_lo, n)
    hi = np.tile(config.workspace_hi, n)
    vmax = np.full(nd, config.max_speed)
    amax = np.full(nd, config.max_accel)
    jmax = np.full(nd, config.max_accel_change)
    zeros = np.zeros(2 * nd)
    l = np.concatenate([zeros, lo, -vmax, -amax, -jmax])  # noqa: E741
    u = np.concatenate([zeros, hi, vmax, amax, jmax])

    # P: p diagonal (tracking + goal), a block R I + S DᵀD (tridiagonal per axis), in the
    # scaled acceleration: R a² = (R / dt⁴) (dt² a)²
    R, S = config.accel_weight / dt**4, config.jerk_weight / dt**4
    a_idx = np.arange(2 * nd, 3 * nd)
    last = np.zeros(nd, dtype=bool)
    last[-d:] = True
    a_diag = 2.0 * R + np.where(last, 2.0 * S, 4.0 * S)
    a_off = np.full((n - 1) * d, -2.0 * S)
    rows = np.concatenate([np.arange(nd), a_idx, a_idx[:-d]])
    cols = np.concatenate([np.arange(nd), a_idx, a_idx[d:]])
    order = np.arange(rows.size, dtype=float) + 1.0
    P = sp.csc_matrix((order, (rows, cols)), shape=(nz, nz))
    P.sort_indices()
    px_order = P.data.astype(int) - 1
    values = np.concatenate([np.full(nd, 2.0 * config.track_weight), a_diag, a_off])
    P = sp.csc_matrix((values[px_order], P.indices.copy(), P.indptr.copy()), shape=(nz, nz))
    step = np.minimum(np.arange(n) + 1, n - 1)  # block row k takes row k+1; the last repeats
    within = (step[:, None] * d + np.arange(d)).ravel()
    shift_index = np.concatenate([within, nd + within, 2 * nd + within])
    return QPStructure(
        d, n, dt, P, A, l, u, ps, vs, as_, px_order, a_diag, a_off,
        slice(0, d), slice(nd, nd + d), slice(5 * nd, 5 * nd + d), config.goal_weight, S, shift_index,
    )  # fmt: skip


def track_weights(var: np.ndarray, config: MPCConfig) -> np.ndarray:
    """Tracking weights ``w s / (s + var)`` (N, D) from the rollout's variance ``var`` (N, D)."""
    s = config.track_var_scale
    return config.track_weight * s / (s + np.maximum(var, 0.0))


def qp_data(
    qp: QPStructure,
    p0: np.ndarray,
    v0: np.ndarray,
    a_prev: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray,
    alpha: float,
    goal: np.ndarray | None,
) -> QPData:
    """Per-step QP values.

    Parameters
    ----------
    qp : the structure from :func:`build_qp`.
    p0, v0 : (D,) robot position (m) and velocity (m/s) now.
    a_prev : (D,) the acceleration commanded at the previous step (m/s²), for the jerk terms.
    target : (N, D) the hand to track at steps 1..N (m).
    weights : (N, D) tracking weights (1/m²).
    alpha : arbitration level; goal : (D,) assisted goal (m), or None (alpha then counts as 0).
    """
    d, n = qp.n_axes, qp.horizon
    if goal is None:
        alpha, goal = 0.0, np.zeros(d)
    aq = alpha * qp.goal_weight
    nd = n * d
    values = np.concatenate([2.0 * (weights.ravel() + aq), qp.a_diag, qp.a_off])
    q = np.zeros(3 * nd)
    q[:nd] = (-2.0 * (weights * target + aq * goal)).ravel()
    a0 = qp.a_slice.start
    dt2 = qp.dt**2
    a_prev_s = dt2 * a_prev  # the previous command in the scaled unit
    q[a0 : a0 + d] = -2.0 * qp.jerk_weight * a_prev_s
    l, u = qp.l.copy(), qp.u.copy()  # noqa: E741
    l[:d] = u[:d] = p0 + qp.dt * v0  # rows of p_1 = p_0 + V_0 + A_0 / 2
    l[nd : nd + d] = u[nd : nd + d] = v0  # rows of (V_1 - A_0) / dt = v_0
    j0 = qp.row_j0.start
    l[j0 : j0 + d] += a_prev  # rows of (A_0 - A_prev) / dt², A_prev in the bounds
    u[j0 : j0 + d] += a_prev
    c = float((weights * target**2).sum() + n * aq * goal @ goal + qp.jerk_weight * a_prev_s @ a_prev_s)
    return QPData(values[qp.px_order], q, l, u, c)


def objective(qp: QPStructure, data: QPData, z: np.ndarray) -> float:
    """The full cost ``½ zᵀ P z + qᵀ z + c`` of a solution ``z`` (the MPC cost, constants included)."""
    P = sp.csc_matrix((data.Px, qp.P.indices, qp.P.indptr), shape=qp.P.shape)
    Pz = P @ z + P.T @ z - P.diagonal() * z
    return float(0.5 * z @ Pz + data.q @ z + data.c)


def split_solution(
    qp: QPStructure, z: np.ndarray, p0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plan positions (N+1, D) from ``p0`` (m), velocities (N, D) (m/s) and accelerations (N, D)
    (m/s²) of a solution ``z`` (its velocity and acceleration blocks are scaled by dt and dt²)."""
    d, n = qp.n_axes, qp.horizon
    plan = np.vstack([p0, z[qp.p_slice].reshape(n, d)])
    return plan, z[qp.v_slice].reshape(n, d) / qp.dt, z[qp.a_slice].reshape(n, d) / qp.dt**2


def violation(qp: QPStructure, data: QPData, z: np.ndarray) -> float:
    """Largest violation of ``l <= A z <= u`` by ``z``, each row in its unit (m, m/s, m/s²)."""
    az = qp.A @ z
    return float(max(np.max(data.l - az), np.max(az - data.u), 0.0))
