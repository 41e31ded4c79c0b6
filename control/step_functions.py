"""The numbers of one MPC step around the solve, as two compiled CasADi functions.

With a fixed Hessian, a step of :class:`~psychic.control.mpc.SharedControlMPC` computes from
the hand sample, the belief's goal and coefficients and the robot's state:

1. the operator rollout's mean and variance (:class:`~psychic.control.operator_dynamics.OperatorDynamics`);
2. the trust in each step and axis, zero from where the mean leaves the workspace
   (:meth:`~psychic.control.trust.RolloutTrust.trust`);
3. the trusted hand and the arbitrated reference (:func:`~psychic.control.qp.trusted_hand`,
   :func:`~psychic.control.qp.arbitrated_reference`);
4. the QP's vectors ``q``, ``l``, ``u`` and constant ``c`` (:func:`~psychic.control.qp.qp_data`);

and after the solve, the plan, the accelerations and the constraint violation
(:func:`~psychic.control.qp.split_solution`, :func:`~psychic.control.qp.violation`). Those
numpy functions are the reference, written to be read; each costs a few microseconds, and
together their few dozen small numpy calls cost more than OSQP's own solve. :class:`StepFunctions`
composes the same formulas symbolically, once per operator structure and configuration in a
process (later MPCs of both share the functions, each with its own buffers), into

- ``prepare(h, g, p, mse, alpha, goal, p0, v0, a_prev) -> (mean, var, sane, q, l, u, c, reference)``
  and
- ``check(z, l, u, p0) -> (sane, violation, plan, accels)``,

each evaluated through a CasADi function buffer bound to numpy arrays (a few microseconds for
the lot). ``prepare``, a few thousand instructions on CasADi's virtual machine, runs as native
code built from CasADi's C when the machine has a C compiler (``config.native_code``,
:mod:`psychic.control.native`: the same bits); ``check`` is one sparse product, as fast on the
VM. ``sane`` is 1 when the values are finite and their norm within ``SANE_MAGNITUDE``: the caller
takes the reference path (or rejects the solution) otherwise, so non-finite values never
reach the formulas that would treat NaN differently from numpy. The tests compare both
functions with the numpy reference along closed loops.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from .config import MPCConfig
from .function_cache import FunctionCache
from .limits import SANE_MAGNITUDE
from .native import native_function
from .operator_dynamics import OperatorDynamics
from .qp import QPData, QPStructure, assist_radii

__all__ = ["Prepared", "StepFunctions", "all_sane"]


class Prepared(NamedTuple):
    """``prepare``'s outputs: rollout ``mean`` and ``var`` (N+1, D), ``sane``, the QP's values
    for this step and the ``reference`` (N, D) they track; fresh arrays, but for ``var`` when
    ``sane`` (the function's buffer, overwritten by the next call)."""

    mean: np.ndarray
    var: np.ndarray
    sane: bool
    data: QPData
    reference: np.ndarray


def all_sane(x: Any) -> Any:
    """1 when ``x`` is finite with a Euclidean norm within ``SANE_MAGNITUDE``, as
    :func:`~psychic.control.limits.sane` (NaN compares false), else 0."""
    return ca.sumsqr(x) <= SANE_MAGNITUDE**2


class _Bound:
    """A CasADi function with its inputs and outputs bound to numpy arrays (shapes in C order)."""

    def __init__(self, f: Any, inputs: list[tuple[int, ...]], outputs: list[tuple[int, ...]]) -> None:
        self.inputs = [np.zeros(s) for s in inputs]
        self.outputs = [np.zeros(s) for s in outputs]
        self._buffer, self.eval = f.buffer()
        for i, arr in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(arr))


class _Functions(NamedTuple):
    prepare: Any
    check: Any
    native: bool
    reason: str


# (operator structure key, config) -> the built functions (immutable: shared, own buffers each)
_FUNCTIONS = FunctionCache()


def _build(dynamics: OperatorDynamics, qp: QPStructure, config: MPCConfig) -> _Functions:
    """``prepare`` (native when it can be) and ``check`` for one operator and configuration."""
    d, n = config.n_axes, config.horizon
    nd, n_p = n * d, dynamics.parameters.size
    sym = ca.SX.sym
    h, g, p, mse = sym("h", d), sym("g", d), sym("p", n_p), sym("mse", d, n)
    alpha, goal, a_prev = sym("alpha"), sym("goal", d), sym("a_prev", d)
    p0, v0 = sym("p0", d), sym("v0", d)
    mean, var = dynamics.function(h, g, p)  # (D, N+1): column-major, so C-ordered (N+1, D)
    m1, v1 = mean[:, 1:], var[:, 1:]
    s = config.track_var_scale
    tau = s / (s + ca.fmax(v1, mse))
    # zero from the first step whose mean leaves the box (a running product of "inside")
    lo, hi = ca.DM(config.workspace_lo), ca.DM(config.workspace_hi)
    keep, cols = 1, []
    for k in range(n):
        out = ca.logic_or(m1[:, k] < lo, m1[:, k] > hi)
        keep = keep * (ca.sum1(out) == 0)
        cols.append(tau[:, k] * keep)
    tau = ca.horzcat(*cols)
    hh = ca.repmat(h, 1, n)
    target = hh + tau * (m1 - hh)
    # the arbitrated reference (qp.arbitrated_reference), alpha > 0 toward ``goal``
    w, aq = config.track_weight, alpha * config.goal_weight
    step = ca.repmat(goal, 1, n) - target
    radius = assist_radii(config)
    if not np.isfinite(radius[0]):
        scale = ca.repmat(aq / (w + aq), 1, n)
    else:
        dist = ca.sqrt(ca.sum1(step * step))  # (1, N)
        pull = ca.fmin(dist, ca.fmax(ca.DM(radius).T, 2.0 * config.assist_snap - dist))
        scale = (aq / (w + aq)) * pull / ca.fmax(dist, 1e-300)
    ref = ca.if_else(alpha > 0, target + ca.repmat(scale, d, 1) * step, target)
    # the QP's vectors (qp.qp_data with alpha 0: the reference carries the goal)
    wt = w * ref
    a_prev_s = qp.dt**2 * a_prev
    zeros = ca.SX.zeros
    q = ca.vertcat(-2.0 * ca.vec(wt), zeros(nd), -2.0 * qp.jerk_weight * a_prev_s, zeros(nd - d))
    c = ca.dot(ca.vec(wt), ca.vec(ref)) + qp.jerk_weight * ca.dot(a_prev_s, a_prev_s)
    lv, uv = ca.SX(ca.DM(qp.l)), ca.SX(ca.DM(qp.u))
    first = p0 + qp.dt * v0
    j0 = qp.row_j0.start
    for b in (lv, uv):
        b[0:d] = first
        b[nd : nd + d] = v0
    lv[j0 : j0 + d] = ca.DM(qp.l[j0 : j0 + d]) + a_prev
    uv[j0 : j0 + d] = ca.DM(qp.u[j0 : j0 + d]) + a_prev
    ok = ca.logic_and(all_sane(mean), all_sane(var))
    prepare = ca.Function(
        "mpc_prepare", [h, g, p, mse, alpha, goal, p0, v0, a_prev], [mean, var, ok, q, lv, uv, c, ref]
    )
    m, nz = qp.A.shape
    if config.native_code:
        build = native_function(prepare)
        prepare, native, reason = build.function, build.native, build.reason
    else:
        native, reason = False, "MPCConfig.native_code is False"
    # the solution's check (qp.violation, qp.split_solution)
    # (MX: the sparse product is one node, not an instruction per non-zero of A)
    mx = ca.MX.sym
    z, lz, uz, p0m = mx("z", nz), mx("l", m), mx("u", m), mx("p0", d)
    az = ca.mtimes(ca.DM(qp.A), z)
    viol = ca.fmax(ca.mmax(ca.fmax(lz - az, az - uz)), 0.0)
    plan = ca.horzcat(p0m, ca.reshape(z[qp.p_slice.start : qp.p_slice.stop], d, n))
    accels = ca.reshape(z[qp.a_slice.start : qp.a_slice.stop], d, n) / qp.dt**2
    check = ca.Function("mpc_check", [z, lz, uz, p0m], [all_sane(z), viol, plan, accels])
    return _Functions(prepare, check, native, reason)


class StepFunctions:
    """``prepare`` and ``check`` for one MPC (module docstring); requires ``config.fixed_hessian``.

    Parameters
    ----------
    dynamics : OperatorDynamics
    qp : QPStructure
    config : MPCConfig
    Px : (nnz,) ``P``'s fixed values, returned in every prepared ``QPData``.

    Attributes
    ----------
    native : bool — ``prepare`` runs as native code; ``native_reason`` says why not ("" when it does).
    """

    def __init__(
        self, dynamics: OperatorDynamics, qp: QPStructure, config: MPCConfig, Px: np.ndarray
    ) -> None:
        d, n = config.n_axes, config.horizon
        m, nz = qp.A.shape
        self._Px = Px
        # built once per operator structure and configuration (qp is the configuration's)
        key = None if dynamics.key is None else (dynamics.key, config)
        built = _FUNCTIONS.get(key, lambda: _build(dynamics, qp, config))
        self.native, self.native_reason = built.native, built.reason
        self._prepare = _Bound(
            built.prepare,
            [(d,), (d,), (dynamics.parameters.size,), (n, d), (1,), (d,), (d,), (d,), (d,)],
            [(n + 1, d), (n + 1, d), (1,), (nz,), (m,), (m,), (1,), (n, d)],
        )
        self._check = _Bound(built.check, [(nz,), (m,), (m,), (d,)], [(1,), (1,), (n + 1, d), (n, d)])

    def prepare(
        self,
        h: np.ndarray,
        g: np.ndarray,
        p: np.ndarray,
        mse: np.ndarray,
        alpha: float,
        goal: np.ndarray | None,
        p0: np.ndarray,
        v0: np.ndarray,
        a_prev: np.ndarray,
    ) -> Prepared:
        """Rollout and QP values from the hand ``h`` toward ``g`` with coefficients ``p``, the
        trust errors ``mse`` (N, D), ``alpha`` toward ``goal`` (None: no assistance) and the
        robot's ``p0``, ``v0`` and previous command ``a_prev``. Inputs must be finite."""
        b = self._prepare
        x = b.inputs
        x[0][:], x[1][:], x[2][:], x[3][:] = h, g, p, mse
        if goal is None:
            x[4][0], x[5][:] = 0.0, h
        else:
            x[4][0], x[5][:] = alpha, goal
        x[6][:], x[7][:], x[8][:] = p0, v0, a_prev
        b.eval()
        mean, var, ok, q, lv, uv, c, ref = b.outputs
        data = QPData(self._Px, q.copy(), lv.copy(), uv.copy(), float(c[0]))
        sane = bool(ok[0])  # the variance is needed (by the caller's reference path) only when not
        return Prepared(mean.copy(), var if sane else var.copy(), sane, data, ref.copy())

    def check(
        self, z: np.ndarray, data: QPData, p0: np.ndarray
    ) -> tuple[bool, float, np.ndarray, np.ndarray]:
        """(sane, violation, plan (N+1, D), accels (N, D)) of the solution ``z``; the violation
        and the arrays mean nothing unless ``sane``."""
        b = self._check
        x = b.inputs
        x[0][:], x[1][:], x[2][:], x[3][:] = z, data.l, data.u, p0
        b.eval()
        ok, viol, plan, accels = b.outputs
        return bool(ok[0]), float(viol[0]), plan.copy(), accels.copy()
