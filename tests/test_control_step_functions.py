"""The MPC's compiled step functions against the numpy reference they replace: the rollout, the
trust, the arbitrated reference and the QP values (``prepare``), and the plan, accelerations
and constraint violation of a solution (``check``), on random inputs and along a closed loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from psychic.control import MPCConfig, QPArgs, SharedControlMPC, qp_data
from psychic.control.qp import arbitrated_reference, split_solution, trusted_hand, violation
from psychic.control.step_functions import StepFunctions
from psychic.control.trust import RolloutTrust

import psychic

D, N = 3, 20


@pytest.fixture(scope="module")
def model():
    sim = psychic.simulate_operator("two-goal", rng=0)
    return psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal)


def reference_prepare(mpc, cfg, h, g, p, mse, alpha, goal, p0, v0, a_prev):
    """The numpy path: OperatorDynamics.rollout, RolloutTrust.trust, trusted_hand,
    arbitrated_reference and qp_data."""
    mean, var = mpc.dynamics.rollout(h, g, p)
    trust = RolloutTrust(cfg)
    trust._mse[1:] = mse
    target = trusted_hand(mean, trust.trust(mean, var), h)
    ref = arbitrated_reference(target, alpha, goal, cfg, mpc._radius)
    return mean, var, ref, qp_data(mpc.qp, p0, v0, a_prev, ref, mpc._weights, 0.0, None, mpc._Px)


@pytest.mark.parametrize("radius", [0.04, np.inf])
def test_prepare_and_check_equal_the_numpy_functions_on_random_inputs(model, radius):
    cfg = MPCConfig(assist_radius=radius)
    mpc = SharedControlMPC(model, cfg)
    fast = StepFunctions(mpc.dynamics, mpc.qp, cfg, mpc._Px)
    rng = np.random.default_rng(0)
    worst, left_box = 0.0, 0
    for i in range(300):
        # hands inside and beyond the workspace (rollouts that leave the box lose their trust)
        h = rng.uniform(-0.7, 0.7, D)
        g = rng.uniform(-0.6, 0.6, D)
        mse = rng.uniform(0.0, 2 * cfg.trust_prior_var, (N, D))
        alpha = [0.0, 1e-3, rng.uniform(0, cfg.alpha_max)][i % 3]
        goal = None if i % 5 == 0 else rng.uniform(-0.5, 0.5, D)
        p0, v0, a_prev = rng.uniform(-0.5, 0.5, D), rng.normal(0, 0.3, D), rng.normal(0, 2, D)
        p = mpc.dynamics.parameters * rng.uniform(0.5, 1.5, mpc.dynamics.parameters.size)
        got = fast.prepare(h, g, p, mse, alpha, goal, p0, v0, a_prev)
        mean, var, ref, data = reference_prepare(mpc, cfg, h, g, p, mse, alpha, goal, p0, v0, a_prev)
        assert got.sane
        left_box += bool(np.any((mean[1:] < cfg.workspace_lo) | (mean[1:] > cfg.workspace_hi)))
        np.testing.assert_array_equal(got.mean, mean)
        np.testing.assert_array_equal(got.var, var)
        for a, b in ((got.reference, ref), (got.data.q, data.q), (got.data.l, data.l), (got.data.u, data.u)):
            worst = max(worst, float(np.max(np.abs(a - b))))
        assert got.data.c == pytest.approx(data.c, rel=1e-12, abs=1e-15)
        assert got.data.Px is data.Px
        # a solution-like z: within and beyond the bounds
        z = rng.normal(0, [0.3, 0.02, 0.002][i % 3], mpc.qp.A.shape[1])
        ok, viol, plan, accels = fast.check(z, data, p0)
        want_plan, _, want_accels = split_solution(mpc.qp, z, p0)
        assert ok and viol == pytest.approx(violation(mpc.qp, data, z), rel=1e-12, abs=1e-15)
        np.testing.assert_array_equal(plan, want_plan)
        np.testing.assert_array_equal(accels, want_accels)
    assert worst <= 1e-12, worst
    assert 30 < left_box < 290  # both kinds of rollout were compared


def test_insane_values_are_reported_not_computed_on(model):
    cfg = MPCConfig()
    mpc = SharedControlMPC(model, cfg)
    fast = StepFunctions(mpc.dynamics, mpc.qp, cfg, mpc._Px)
    z = np.zeros(mpc.qp.A.shape[1])
    data = qp_data(mpc.qp, np.zeros(D), np.zeros(D), np.zeros(D), np.zeros((N, D)), mpc._weights, 0.0, None)
    for bad in (np.nan, np.inf, 2.1e9):
        z[7] = bad
        assert not fast.check(z, data, np.zeros(D))[0]
        p = mpc.dynamics.parameters.copy()
        p[0] = bad  # a drift constant that throws the rollout far (or to NaN)
        assert not fast.prepare(
            np.zeros(D), np.zeros(D), p, np.zeros((N, D)), 0.0, None, *[np.zeros(D)] * 3
        ).sane


def test_the_compiled_step_equals_the_numpy_step_along_a_closed_loop(change_of_mind_stream):
    """Two MPCs in lockstep on the same robot states and beliefs, one through the compiled
    functions and one through the numpy reference: the same commands, plans, rollouts and QP
    values, and ``last_problem.args`` gives the QP values back through ``qp_data``."""
    sim, beliefs, model = change_of_mind_stream(12.0)
    traj = sim.trajectory
    cfg = MPCConfig(deadline_s=1.0)  # about accuracy, not the deadline (a loaded machine may miss 10 ms)
    fast, slow = SharedControlMPC(model, cfg), SharedControlMPC(model, cfg)
    slow._fast = None
    x = np.concatenate([traj.x[0], np.zeros(D)])
    worst, assisted, followed = 0.0, 0, 0
    for t, h, b in zip(traj.t, traj.x, beliefs, strict=True):
        a, c = fast.step(x, h, b, t), slow.step(x, h, b, t)
        assert a.fallback is None and c.fallback is None and a.status == c.status == "solved"
        for u, v in ((a.u, c.u), (a.plan, c.plan), (a.rollout, c.rollout)):
            worst = max(worst, float(np.max(np.abs(u - v))))
        lp = fast.last_problem
        for u, v in zip(lp.data[1:4], slow.last_problem.data[1:4], strict=True):
            worst = max(worst, float(np.max(np.abs(u - v))))
        again = qp_data(fast.qp, *lp.args, fast._Px)
        assert isinstance(lp.args, QPArgs)
        for u, v in zip(again[1:4], lp.data[1:4], strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-15)
        assisted += a.alpha > 0
        followed += a.followed_model
        x = np.concatenate([x[:D] + x[D:] * cfg.dt + 0.5 * cfg.dt**2 * a.u, x[D:] + a.u * cfg.dt])
    # OSQP sees (nearly) the same vectors: its iterates agree to far below the tolerances
    assert worst <= 1e-9, worst
    assert assisted > 20 and followed > 200  # assistance and the online model were exercised


def test_fixed_hessian_off_takes_the_numpy_path(model):
    mpc = SharedControlMPC(model, dataclasses.replace(MPCConfig(), fixed_hessian=False))
    assert mpc._fast is None
    c = mpc.step(np.zeros(2 * D), np.array([0.1, 0.0, 0.1]), None, 0.0)
    assert c.fallback is None and mpc.last_problem.args.alpha == 0.0
