"""Every step of the MPC in closed loop against a slow reference written from its docstrings.

The reference recomputes each step from the same inputs, in plain loops and with no code of
the fast path but :func:`psychic.control.arbitration` (tested on its own): the operator's numpy
``rollout`` of the belief's model, the trust scored sample by sample, the trusted hand and the
arbitrated reference ``c_k`` step by step, and the QP in physical units (positions, velocities
and accelerations) as a cost and explicit constraints. The fast step's QP values must give the
reference's cost and constraint violation at any point to 1e-9, and its command must be the
reference QP's solution (IPOPT in the physical variables) to the solvers' tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from psychic.control import NO_JUMP, MPCConfig, SharedControlMPC, arbitration, clip_command, objective
from psychic.control.qp import violation

DT = 0.05
# a slow robot in a box that cuts off the lowest goal: speed and workspace bounds bind
CFG = MPCConfig(max_speed=0.2, workspace=((-0.4, -0.4, 0.07), (0.4, 0.4, 0.4)), deadline_s=1.0)


class SlowTrust:
    """The rollout trust, one stored rollout and one axis at a time."""

    def __init__(self, cfg: MPCConfig) -> None:
        self.cfg = cfg
        self.rate = 1.0 - math.exp(-cfg.dt / cfg.trust_memory_s)
        self.mse = [[cfg.trust_prior_var] * cfg.n_axes for _ in range(cfg.horizon)]
        self.stored: list[tuple[float, np.ndarray]] = []  # the last N rollouts, oldest first
        self.last_t = -math.inf

    def observe(self, t: float, hand: np.ndarray) -> None:
        if not math.isfinite(t) or t <= self.last_t:
            return
        self.last_t = t
        n, prior = self.cfg.horizon, self.cfg.trust_prior_var
        for t0, mean in self.stored:
            steps = (t - t0) / self.cfg.dt
            k = round(steps)
            if 1 <= k <= n and abs(steps - k) < 0.25:
                for d in range(self.cfg.n_axes):
                    e2 = min((hand[d] - mean[k][d]) ** 2, prior)
                    self.mse[k - 1][d] += self.rate * (e2 - self.mse[k - 1][d])

    def remember(self, t: float, mean: np.ndarray) -> None:
        if not self.stored or t > self.stored[-1][0]:
            self.stored = [*self.stored, (t, mean.copy())][-self.cfg.horizon :]

    def trust(self, mean: np.ndarray, var: np.ndarray) -> list[list[float]]:
        cfg, s = self.cfg, self.cfg.track_var_scale
        lo, hi = cfg.workspace
        tau, out = [], False
        for k in range(1, cfg.horizon + 1):
            out = out or any(not a <= x <= b for x, a, b in zip(mean[k], lo, hi, strict=True))
            worst = [max(var[k][d], self.mse[k - 1][d]) for d in range(cfg.n_axes)]
            tau.append([0.0 if out else s / (s + e) for e in worst])
        return tau


def slow_reference(cfg, mean, tau, hand, alpha, goal) -> np.ndarray:
    """``c_k`` (N, D): the trusted hand pulled toward the assist point of step k."""
    n, d = cfg.horizon, cfg.n_axes
    w, aq = cfg.track_weight, alpha * cfg.goal_weight
    c = np.empty((n, d))
    for k in range(1, n + 1):
        h = [tau[k - 1][i] * mean[k][i] + (1 - tau[k - 1][i]) * hand[i] for i in range(d)]
        if goal is None or alpha <= 0:
            c[k - 1] = h
            continue
        r = cfg.assist_radius + cfg.assist_speed * k * cfg.dt
        dist = math.dist(goal, h)
        pull = min(dist, max(r, 2 * cfg.assist_snap - dist))
        point = [h[i] + (pull / dist if dist > 0 else 0.0) * (goal[i] - h[i]) for i in range(d)]
        c[k - 1] = [(w * h[i] + aq * point[i]) / (w + aq) for i in range(d)]
    return c


def physical(z: np.ndarray, cfg: MPCConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p (N, D) (m), v (N, D) (m/s), a (N, D) (m/s²) of a QP vector ``z`` in its documented units."""
    n, d, dt = cfg.horizon, cfg.n_axes, cfg.dt
    nd = n * d
    return z[:nd].reshape(n, d), z[nd : 2 * nd].reshape(n, d) / dt, z[2 * nd :].reshape(n, d) / dt**2


def slow_cost(cfg, c, u_prev, p, v, a) -> float:
    """sum_k w ||p_k - c_k||² + R ||a_k||² + S ||a_k - a_{k-1}||², a_{-1} the previous command."""
    total, prev = 0.0, u_prev
    for k in range(cfg.horizon):
        total += cfg.track_weight * sum((p[k] - c[k]) ** 2)
        total += cfg.accel_weight * sum(a[k] ** 2) + cfg.jerk_weight * sum((a[k] - prev) ** 2)
        prev = a[k]
    return total


def slow_violation(cfg, p0, v0, u_prev, p, v, a) -> float:
    """The largest violation of the dynamics and bounds, each in its unit (m, m/s, m/s²)."""
    lo, hi = np.array(cfg.workspace[0]), np.array(cfg.workspace[1])
    worst, pk, vk, prev = 0.0, p0, v0, u_prev
    for k in range(cfg.horizon):
        worst = max(worst, *abs(p[k] - (pk + cfg.dt * vk + 0.5 * cfg.dt**2 * a[k])))
        worst = max(worst, *abs(v[k] - (vk + cfg.dt * a[k])))
        worst = max(worst, *(lo - p[k]), *(p[k] - hi), *(abs(v[k]) - cfg.max_speed))
        worst = max(worst, *(abs(a[k]) - cfg.max_accel), *(abs(a[k] - prev) - cfg.max_accel_change))
        pk, vk, prev = p[k], v[k], a[k]
    return worst


class SlowSolve:
    """The reference QP in p, v, a (m, m/s, m/s²), solved by IPOPT; ``solve`` gives the
    accelerations (N, D). Built once with the reference, state and previous command as
    parameters."""

    def __init__(self, cfg: MPCConfig) -> None:
        import casadi as ca

        n, d, dt = cfg.horizon, cfg.n_axes, cfg.dt
        self.opti = opti = ca.Opti()
        p, v, self.a = opti.variable(d, n + 1), opti.variable(d, n + 1), opti.variable(d, n)
        a = self.a
        self.c, self.p0, self.v0, self.u_prev = opti.parameter(d, n), *(opti.parameter(d) for _ in range(3))
        opti.subject_to(p[:, 0] == self.p0)
        opti.subject_to(v[:, 0] == self.v0)
        cost, prev = 0, self.u_prev
        for k in range(n):
            opti.subject_to(p[:, k + 1] == p[:, k] + dt * v[:, k] + 0.5 * dt**2 * a[:, k])
            opti.subject_to(v[:, k + 1] == v[:, k] + dt * a[:, k])
            opti.subject_to(opti.bounded(-cfg.max_accel_change, a[:, k] - prev, cfg.max_accel_change))
            opti.subject_to(opti.bounded(ca.DM(cfg.workspace[0]), p[:, k + 1], ca.DM(cfg.workspace[1])))
            cost += cfg.track_weight * ca.sumsqr(p[:, k + 1] - self.c[:, k])
            cost += cfg.accel_weight * ca.sumsqr(a[:, k]) + cfg.jerk_weight * ca.sumsqr(a[:, k] - prev)
            prev = a[:, k]
        opti.subject_to(opti.bounded(-cfg.max_speed, v[:, 1:], cfg.max_speed))
        opti.subject_to(opti.bounded(-cfg.max_accel, a, cfg.max_accel))
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-10})

    def solve(self, c: np.ndarray, p0: np.ndarray, v0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        for par, val in ((self.c, c.T), (self.p0, p0), (self.v0, v0), (self.u_prev, u_prev)):
            self.opti.set_value(par, val)
        return np.asarray(self.opti.solve().value(self.a)).T


@pytest.fixture(scope="module")
def stream(change_of_mind_stream):
    """A 12 s change-of-mind hand track, its online beliefs and an offline SINDy fit."""
    sim, beliefs, model = change_of_mind_stream(12.0)
    return sim.trajectory, beliefs, model


@pytest.mark.slow
def test_every_step_equals_the_slow_reference(stream):
    traj, beliefs, model = stream
    cfg, n, d = CFG, CFG.horizon, CFG.n_axes
    mpc = SharedControlMPC(model, cfg)
    slow, solver = SlowTrust(cfg), SlowSolve(cfg)
    rng = np.random.default_rng(0)
    memory = NO_JUMP
    x = np.concatenate([traj.x[0], np.zeros(d)])
    errs = {"rollout": 0.0, "mse": 0.0, "cost": 0.0, "viol": 0.0, "u": 0.0}
    active = assisted = 0
    for t, hand, b in zip(traj.t, traj.x, beliefs, strict=True):
        p0, v0, u_prev = x[:d].copy(), x[d:].copy(), mpc.previous_command
        c = mpc.step(x, hand, b, t)
        assert c.fallback is None and c.followed_model, c.reason
        # the reference, from the same inputs
        arb = arbitration(b, cfg, hand=hand, robot=p0, memory=memory, t=t)
        memory = arb.memory
        roll = b.model.rollout(hand, b.goal, n, cfg.dt)
        slow.observe(t, hand)
        tau = slow.trust(roll.mean, roll.var)
        slow.remember(t, roll.mean)
        ref = slow_reference(cfg, roll.mean, tau, hand, arb.alpha, arb.goal)
        errs["rollout"] = max(errs["rollout"], np.max(np.abs(c.rollout - roll.mean)))
        errs["mse"] = max(errs["mse"], np.max(np.abs(mpc.trust.mse - np.array(slow.mse))))
        assert c.alpha == arb.alpha and (c.goal is None) == (arb.goal is None)
        assisted += c.alpha > 0
        # the fast step's QP values against the reference cost and constraints, at its
        # solution and at points around it (in every direction, different rows bind)
        data, z = mpc.last_problem.data, mpc.last_problem.z
        for scale in (0.0, 1e-3, 1e-2, 1e-1):
            zz = z + scale * rng.standard_normal(z.shape)
            p, v, a = physical(zz, cfg)
            want = slow_cost(cfg, ref, u_prev, p, v, a)
            # the expanded form ½ zᵀPz + qᵀz + c cancels terms of the size of c: rounding scales with it
            errs["cost"] = max(errs["cost"], abs(objective(mpc.qp, data, zz) - want) / (want + abs(data.c)))
            want = slow_violation(cfg, p0, v0, u_prev, p, v, a)
            errs["viol"] = max(errs["viol"], abs(violation(mpc.qp, data, zz) - want) / max(want, 1e-6))
        # the command against the reference QP's solution, clipped as the gate clips
        a_ref = solver.solve(ref, p0, v0, u_prev)
        u_ref = clip_command(a_ref[0], p0, v0, u_prev, cfg)
        errs["u"] = max(errs["u"], np.max(np.abs(c.u - u_ref)))
        p, v, _ = physical(z, cfg)
        active += bool(np.any(p <= cfg.workspace_lo + 1e-6) or np.any(np.abs(v) >= cfg.max_speed - 1e-6))
        x = np.concatenate([p0 + v0 * cfg.dt + 0.5 * cfg.dt**2 * c.u, v0 + c.u * cfg.dt])
    print({k: f"{v:.1e}" for k, v in errs.items()}, f"active {active}, assisted {assisted}")
    assert len(traj.t) >= 200 and active >= 40 and assisted >= 40
    assert errs["rollout"] < 1e-10 and errs["mse"] < 1e-12
    assert errs["cost"] < 1e-9 and errs["viol"] < 1e-9
    assert errs["u"] < 1e-3  # m/s², the two solvers' tolerances (OSQP's eps is 1e-5 in dt² a)
