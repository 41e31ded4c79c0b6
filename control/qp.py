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

import functools
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .config import MPCConfig

__all__ = [
    "QPData", "QPStructure", "arbitrated_reference", "assist_points", "assist_radii", "build_qp", "objective",
    "qp_data", "shared_qp", "split_solution", "track_weights", "trusted_hand", "violation",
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
    px_p_slots: np.ndarray  # the entries of P.data on the position diagonal ...
    px_p_order: np.ndarray  # ... and the position (row-major k, d) each holds
    a_diag: np.ndarray  # the constant a-block diagonal values
    a_off: np.ndarray  # the constant a-block off-diagonal values
    row_p0: slice  # rows of the first position and velocity updates (hold p_0, v_0)
    row_v0: slice
    row_j0: slice  # rows of the first jerk bound (hold a_{-1})
    goal_weight: float
    jerk_weight: float
    shift_index: np.ndarray  # z[shift_index] = the solution one step on (last step repeated)
    px_p_leading: bool = False  # px_p_slots and px_p_order are both 0..N D - 1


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
    px_p_slots = np.flatnonzero(px_order < nd)
    px_p_order = px_order[px_p_slots]
    # P is CSC with the p block first, so its position diagonal leads P.data in z's order:
    # qp_data then writes it as a slice, not through the index maps
    leading = bool(np.array_equal(px_p_slots, np.arange(nd)) and np.array_equal(px_p_order, np.arange(nd)))
    step = np.minimum(np.arange(n) + 1, n - 1)  # block row k takes row k+1; the last repeats
    within = (step[:, None] * d + np.arange(d)).ravel()
    shift_index = np.concatenate([within, nd + within, 2 * nd + within])
    return QPStructure(
        d, n, dt, P, A, l, u, ps, vs, as_, px_order, px_p_slots, px_p_order, a_diag, a_off,
        slice(0, d), slice(nd, nd + d), slice(5 * nd, 5 * nd + d), config.goal_weight, S, shift_index,
        leading,
    )  # fmt: skip


def shared_qp(config: MPCConfig) -> QPStructure:
    """:func:`build_qp`'s structure for ``config``, built once per configuration (a few
    milliseconds of sparse assembly) with every array read-only, so the MPCs of one
    configuration share it."""
    try:
        return _shared_qp(config)
    except TypeError:  # a configuration that cannot be hashed: its own
        return build_qp(config)


@functools.lru_cache(maxsize=32)
def _shared_qp(config: MPCConfig) -> QPStructure:
    qp = build_qp(config)
    for value in qp:
        arrays = (value.data, value.indices, value.indptr) if sp.issparse(value) else (value,)
        for arr in arrays:
            if isinstance(arr, np.ndarray):
                arr.flags.writeable = False
    return qp


def track_weights(var: np.ndarray, config: MPCConfig) -> np.ndarray:
    """Tracking weights ``w s / (s + var)`` (N, D) from the rollout's variance ``var`` (N, D)."""
    s = config.track_var_scale
    return config.track_weight * s / (s + np.maximum(var, 0.0))


def trusted_hand(rollout: np.ndarray, trust: np.ndarray, hand: np.ndarray) -> np.ndarray:
    """``h'_k = tau_k ĥ_k + (1 - tau_k) h`` (N, D): the predicted hand ``rollout[1:]`` where it is
    trusted (``trust`` (N, D) in [0, 1]), the latest hand sample ``hand`` (D,) where it is not."""
    return hand + trust * (rollout[1:] - hand)


def assist_radii(config: MPCConfig) -> np.ndarray:
    """The assist radius of each step (N,): ``assist_radius + assist_speed k dt``, k = 1..N (m)."""
    k = np.arange(1, config.horizon + 1)
    return config.assist_radius + config.assist_speed * config.dt * k


def _pull(step: np.ndarray, radius: np.ndarray, snap: float) -> tuple[np.ndarray, np.ndarray]:
    """(pull, dist) (N,): the length of the assist along ``step`` (N, D) and the distance."""
    dist = np.sqrt((step * step).sum(axis=1))
    return np.minimum(dist, np.maximum(radius, 2.0 * snap - dist)), dist


def assist_points(
    target: np.ndarray, goal: np.ndarray, radius: np.ndarray | float, snap: float = 0.0
) -> np.ndarray:
    """The points (N, D) the goal term pulls the steps toward.

    From the operator's (trusted, predicted) hand ``target[k]`` (N, D) at distance d from the
    goal ``goal`` (D,), the point ``min(d, max(radius[k], 2 snap - d))`` (m) along the way to the
    goal: all the way to the goal when it lies within ``snap`` (or ``radius[k]``) of the hand,
    at most ``radius[k]`` from the hand when the goal is far (beyond ``2 snap - radius[k]``),
    tapering linearly between. Far from the goal the pull is bounded, as a Huber cost-to-go's
    gradient is: the robot never strays more than the radius from the operator on a goal's
    account, and a wrong belief can only take it that far; near the goal the robot is taken to it.
    """
    step = goal - target
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (target.shape[0],))
    if not np.all(np.isfinite(radius)):
        return np.broadcast_to(goal, target.shape).copy()
    pull, dist = _pull(step, radius, snap)
    return target + (pull / np.maximum(dist, 1e-300))[:, None] * step


def arbitrated_reference(
    target: np.ndarray,
    alpha: float,
    goal: np.ndarray | None,
    config: MPCConfig,
    radius: np.ndarray | None = None,
) -> np.ndarray:
    """The one reference (N, D) the MPC tracks: ``c_k = (w h'_k + alpha Q g_k) / (w + alpha Q)``.

    ``target`` is h' (:func:`trusted_hand`), ``g_k`` the assist point of step k
    (:func:`assist_points` with the radii ``radius``, default :func:`assist_radii`, and
    ``config.assist_snap``), ``w`` = ``config.track_weight``, ``Q`` = ``config.goal_weight``;
    ``goal`` None (or alpha 0) gives ``c = h'``. For any points x_i with weights l_i,
    ``sum_i l_i ||p - x_i||² = (sum_i l_i) ||p - c||² + const``, c their weighted mean, so
    ``(w + alpha Q) ||p_k - c_k||²`` is ``w ||p_k - h'_k||² + alpha Q ||p_k - g_k||²`` up to a
    constant, and with ``h'`` expanded,

        w tau_k ||p_k - ĥ_k||² + w (1 - tau_k) ||p_k - h||² + alpha Q ||p_k - g_k||² + const.

    The MPC with ``fixed_hessian`` weighs ``||p_k - c_k||²`` by ``w`` alone: the same minimiser
    but for the scale of the position terms against the acceleration and jerk terms.
    """
    if goal is None or alpha <= 0:
        return target
    w, aq = config.track_weight, alpha * config.goal_weight
    if w + aq <= 0:
        return target
    radius = assist_radii(config) if radius is None else radius
    step = goal - target
    if not np.isfinite(radius[0]):  # the goal itself
        return target + (aq / (w + aq)) * step
    pull, dist = _pull(step, radius, config.assist_snap)
    # c = h' + beta (g_k - h'), beta = alpha Q / (w + alpha Q), g_k - h' = (pull / dist) step
    scale = (aq / (w + aq)) * pull / np.maximum(dist, 1e-300)
    return target + scale[:, None] * step


def qp_data(
    qp: QPStructure,
    p0: np.ndarray,
    v0: np.ndarray,
    a_prev: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray,
    alpha: float,
    goal: np.ndarray | None,
    Px: np.ndarray | None = None,
) -> QPData:
    """Per-step QP values.

    Parameters
    ----------
    qp : the structure from :func:`build_qp`.
    p0, v0 : (D,) robot position (m) and velocity (m/s) now.
    a_prev : (D,) the acceleration commanded at the previous step (m/s²), for the jerk terms.
    target : (N, D) the hand to track at steps 1..N (m).
    weights : (N, D) tracking weights (1/m²).
    alpha : arbitration level; goal : (D,) assisted goal (m), or (N, D) one per step, or None
        (alpha then counts as 0).
    Px : optional
        ``P``'s values for these ``weights`` and ``alpha`` from an earlier call, passed back as
        they are (the MPC with a fixed Hessian holds them read-only: OSQP's adapter then knows
        them unchanged without comparing).
    """
    d, n = qp.n_axes, qp.horizon
    nd = n * d
    if goal is None:
        alpha, goal = 0.0, None
    aq = alpha * qp.goal_weight
    # fresh arrays: the values are kept (LastProblem, the reference solve) after the step
    q, l, u = np.zeros(3 * nd), qp.l.copy(), qp.u.copy()  # noqa: E741
    if Px is None:
        Px = qp.P.data.copy()
        # P's position diagonal 2 (w + alpha Q) in the order of P.data; the acceleration block is fixed
        if qp.px_p_leading:
            Px[:nd] = 2.0 * (weights.reshape(-1) + aq)
        else:
            Px[qp.px_p_slots] = 2.0 * (weights.ravel()[qp.px_p_order] + aq)
    wt = weights * target
    c = float(wt.reshape(-1) @ target.reshape(-1))
    if goal is None:
        np.multiply(wt.reshape(-1), -2.0, out=q[:nd])
    else:
        np.multiply((wt + aq * goal).reshape(-1), -2.0, out=q[:nd])
        c += aq * float((goal * goal).sum()) * (n if goal.ndim == 1 else 1)
    a0 = qp.a_slice.start
    a_prev_s = qp.dt**2 * a_prev  # the previous command in the scaled unit
    q[a0 : a0 + d] = (-2.0 * qp.jerk_weight) * a_prev_s
    c += qp.jerk_weight * float(a_prev_s @ a_prev_s)
    l[:d] = u[:d] = p0 + qp.dt * v0  # rows of p_1 = p_0 + V_0 + A_0 / 2
    l[nd : nd + d] = u[nd : nd + d] = v0  # rows of (V_1 - A_0) / dt = v_0
    j0 = qp.row_j0.start
    l[j0 : j0 + d] += a_prev  # rows of (A_0 - A_prev) / dt², A_prev in the bounds
    u[j0 : j0 + d] += a_prev
    return QPData(Px, q, l, u, c)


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
    plan = np.empty((n + 1, d))
    plan[0] = p0
    plan[1:] = z[qp.p_slice].reshape(n, d)
    return plan, z[qp.v_slice].reshape(n, d) / qp.dt, z[qp.a_slice].reshape(n, d) / qp.dt**2


def violation(qp: QPStructure, data: QPData, z: np.ndarray, A: sp.spmatrix | None = None) -> float:
    """Largest violation of ``l <= A z <= u`` by ``z``, each row in its unit (m, m/s, m/s²).

    ``A`` is ``qp.A`` in another sparse format (CSR multiplies a vector a little faster)."""
    az = (qp.A if A is None else A) @ z
    return max(float(np.maximum(data.l - az, az - data.u).max()), 0.0)
