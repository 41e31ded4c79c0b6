"""The MPC in closed loop with a numeric double-integrator robot: OSQP against the IPOPT
reference at every step, tracking the operator's rollout with alpha = 0 (less lag than direct
teleoperation), driving to a settled goal with alpha = alpha_max, following the online model."""

from __future__ import annotations

import numpy as np
import pytest
from psychic.control import DirectTeleop, MPCConfig, SharedControlMPC, objective
from psychic.control.reference import ReferenceQP

import psychic

DT = 0.05


def robot_step(x: np.ndarray, u: np.ndarray, dt: float = DT) -> np.ndarray:
    """Exact double-integrator step of the state [p, v] (the robot the MPC models)."""
    d = u.shape[0]
    p, v = x[:d], x[d:]
    return np.concatenate([p + v * dt + 0.5 * dt**2 * u, v + u * dt])


def closed_loop(controller, traj, beliefs, on_step=None):
    """Drive ``controller`` with the hand track ``traj`` and its beliefs; robot starts at the hand."""
    d = traj.n_axes
    x = np.concatenate([traj.x[0], np.zeros(d)])
    pos, cmds = [], []
    for k, (t, h, b) in enumerate(zip(traj.t, traj.x, beliefs, strict=True)):
        c = controller.step(x, h, b, t)
        if on_step is not None:
            on_step(k, x, c)
        pos.append(x[:d].copy())
        cmds.append(c)
        x = robot_step(x, c.u)
    return np.array(pos), cmds


@pytest.fixture(scope="module")
def stream(change_of_mind_stream):
    """A 12 s change-of-mind hand track (240 samples), its online beliefs and an offline SINDy fit."""
    return change_of_mind_stream(12.0)


def test_osqp_equals_ipopt_at_every_step_of_a_closed_loop(stream):
    sim, beliefs, model = stream
    traj = sim.trajectory
    # a slow robot in a box that cuts off the lowest goal: speed and workspace bounds bind
    # (a generous deadline: this test is about accuracy; saturated steps take up to ~1000 ADMM
    # iterations, which a loaded machine may not fit in the default 10 ms)
    cfg = MPCConfig(max_speed=0.2, workspace=((-0.4, -0.4, 0.07), (0.4, 0.4, 0.4)), deadline_s=1.0)
    mpc = SharedControlMPC(model, cfg)
    ref = ReferenceQP(mpc.qp)
    cost_err, plan_err, active, alphas, followed = [], [], 0, [], 0

    def check(k, x, c):
        nonlocal active, followed
        lp = mpc.last_problem
        assert c.fallback is None and lp.status == "solved", (k, c.reason)
        r = ref.solve(lp.data)
        ours = objective(mpc.qp, lp.data, lp.z)
        cost_err.append(abs(ours - r.cost) / max(abs(r.cost), 1e-8))  # floor: (0.1 mm)² of cost
        plan_err.append(np.max(np.abs(lp.z[mpc.qp.p_slice] - r.z[mpc.qp.p_slice])))
        v = lp.z[mpc.qp.v_slice] / cfg.dt
        p = lp.z[mpc.qp.p_slice].reshape(-1, 3)
        at_box = np.any(p <= cfg.workspace_lo + 1e-6) or np.any(p >= cfg.workspace_hi - 1e-6)
        active += bool(np.any(np.abs(v) >= cfg.max_speed - 1e-6) or at_box)
        alphas.append(c.alpha)
        followed += c.followed_model

    closed_loop(mpc, traj, beliefs, check)
    n = len(cost_err)
    print(f"OSQP vs IPOPT, {n} steps: cost {max(cost_err):.1e}, plan {max(plan_err):.1e} m, active {active}")
    assert n >= 200
    assert max(cost_err) < 1e-4
    assert max(plan_err) < 1e-3  # 1 mm
    assert active >= 40, f"bounds active at only {active} of {n} steps"
    assert np.ptp(alphas) > 0.3, "the belief must move alpha"
    assert followed >= 0.8 * n, "the MPC follows the online model's coefficients"


def _reach(seed: int = 5):
    sim = psychic.simulate_operator("single-goal", rng=seed, duration=4.0, jump_rate=0.0, sync_rate=0.0)
    traj = sim.trajectory
    oi = psychic.OnlineInference(DT, goals=traj.goals, mode="det")
    beliefs = [oi.update(t, x) for t, x in zip(traj.t, traj.x, strict=True)]
    return sim, beliefs


def _lag(robot: np.ndarray, hand: np.ndarray, max_shift: int = 15) -> float:
    """The shift s (s) minimising mean ||robot(t) - hand(t - s)|| over the common span."""
    best, arg = np.inf, 0
    for s in range(-max_shift, max_shift + 1):
        a = robot[max_shift : len(robot) - max_shift]
        b = hand[max_shift - s : len(hand) - max_shift - s]
        e = np.mean(np.linalg.norm(a - b, axis=1))
        if e < best:
            best, arg = e, s
    return arg * DT


def test_alpha_zero_tracks_the_rollout_with_less_lag_than_direct_teleop(stream):
    _, _, model = stream
    sim, beliefs = _reach()
    traj = sim.trajectory
    # deadline: no timing fallbacks on a loaded machine. This reach is open loop (the hand does
    # not react to the robot), so the online model predicts it well: trusted fully (a huge
    # track_var_scale), with light effort terms, the MPC tracks the raw rollout ...
    cfg = MPCConfig(alpha_max=0.0, deadline_s=1.0, track_var_scale=1e9, accel_weight=1e-4, jerk_weight=1e-4)
    mpc_pos, mpc_cmds = closed_loop(SharedControlMPC(model, cfg), traj, beliefs)
    tele_pos, _ = closed_loop(DirectTeleop(cfg), traj, beliefs)
    # ... and with the default trust, earned by the predictions' measured errors, it still
    # trails the hand less than direct teleoperation, though it anticipates less
    base = MPCConfig(alpha_max=0.0, deadline_s=1.0)
    base_pos, _ = closed_loop(SharedControlMPC(model, base), traj, beliefs)
    lag_base = _lag(base_pos, traj.x)
    near_base = np.mean(np.linalg.norm(base_pos - traj.x, axis=1))
    assert all(c.alpha == 0 and c.goal is None and c.fallback is None for c in mpc_cmds)
    lag_mpc, lag_tele = _lag(mpc_pos, traj.x), _lag(tele_pos, traj.x)
    assert lag_tele >= 0.25  # a PD tracker trails the hand by about 2 / sqrt(kp) s
    assert lag_mpc <= 0.0  # tracking the rollout, the MPC is not behind the hand
    # distance to the hand now and to the hand 0.1 s later (what anticipation buys)
    now_mpc, now_tele = (np.mean(np.linalg.norm(p - traj.x, axis=1)) for p in (mpc_pos, tele_pos))
    ahead_mpc, ahead_tele = (
        np.mean(np.linalg.norm(p[:-2] - traj.x[2:], axis=1)) for p in (mpc_pos, tele_pos)
    )
    assert now_mpc < 0.9 * now_tele
    assert ahead_mpc < 0.8 * ahead_tele
    assert lag_base < lag_tele - 0.05 and near_base < 0.9 * now_tele
    # the tracked target is the model's rollout from the latest hand sample
    c = mpc_cmds[30]
    np.testing.assert_allclose(c.rollout[0], traj.x[30], atol=1e-12)
    ref = beliefs[30].model.rollout(traj.x[30], beliefs[30].goal, cfg.horizon, cfg.dt)
    np.testing.assert_allclose(c.rollout, ref.mean, atol=1e-10)


def _settled_belief(goal: np.ndarray, t: float, model) -> psychic.Belief:
    d = goal.shape[0]
    return psychic.Belief(
        t=t, n_samples=100, goal=goal, goal_index=0, goal_weights=np.array([1.0, 0.0, 0.0]),
        jump=np.zeros(d, bool), synchronous=False, settled=1.0, settled_axes=np.ones(d),
        velocity=np.zeros(d), dynamic_goal=goal, km=None, model=model, prediction=goal, horizon=DT,
    )  # fmt: skip


def test_alpha_max_with_a_settled_belief_drives_to_the_goal_within_the_bounds(stream):
    _, _, model = stream
    cfg = MPCConfig(deadline_s=1.0)
    mpc = SharedControlMPC(model, cfg)
    goal = np.array([0.3, 0.25, 0.05])
    hand = goal + np.array([0.03, -0.02, 0.02])  # the operator rests a few cm off the goal
    x = np.array([-0.2, -0.2, 0.3, 0.0, 0.0, 0.0])
    xs, us = [], []
    for k in range(120):
        c = mpc.step(x, hand, _settled_belief(goal, k * DT, model), k * DT, hand_t=k * DT)
        assert c.fallback is None and c.alpha == pytest.approx(cfg.alpha_max)
        np.testing.assert_array_equal(c.goal, goal)
        us.append(c.u)
        x = robot_step(x, c.u)
        xs.append(x.copy())
    xs, us = np.array(xs), np.array(us)
    assert np.max(np.abs(us)) <= cfg.max_accel + 1e-9
    assert np.max(np.abs(xs[:, 3:])) <= cfg.max_speed + 1e-6
    assert np.all(xs[:, :3] >= cfg.workspace_lo - 1e-6) and np.all(xs[:, :3] <= cfg.workspace_hi + 1e-6)
    assert np.max(np.abs(np.diff(us, axis=0))) <= cfg.max_accel_change + 1e-9
    # it comes to rest between the goal and the resting hand, much nearer the goal
    final = xs[-1, :3]
    assert np.linalg.norm(final - goal) < 0.35 * np.linalg.norm(hand - goal)
    assert np.linalg.norm(xs[-1, 3:]) < 1e-3 and np.linalg.norm(us[-1]) < 1e-2
    # and gets there fast: within 2 cm of its rest point after 1.5 s (0.66 m away at the start)
    k = int(np.argmax(np.linalg.norm(xs[:, :3] - final, axis=1) < 0.02))
    assert 0 < k * DT < 1.5
    # with alpha forced to 0 it would stay with the (predicted) hand instead
    mpc0 = SharedControlMPC(model, cfg.replace(alpha_max=0.0))
    x = np.array([-0.2, -0.2, 0.3, 0.0, 0.0, 0.0])
    for k in range(120):
        x = robot_step(x, mpc0.step(x, hand, _settled_belief(goal, k * DT, model), k * DT, hand_t=k * DT).u)
    assert np.linalg.norm(x[:3] - goal) > 2 * np.linalg.norm(final - goal)


def test_a_reset_mpc_repeats_a_fresh_one_bitwise_after_osqp_adapted_its_step_size(stream):
    """OSQP adapts rho during a solve and keeps it for the next problem: reset() restores the
    set-up value, so a reset controller gives a fresh one's commands bit for bit."""
    sim, beliefs, model = stream
    cfg = MPCConfig()
    mpc = SharedControlMPC(model, cfg)
    rho0 = mpc.solver.rho
    _, first = closed_loop(mpc, sim.trajectory, beliefs)
    assert mpc.solver.rho != rho0  # the loop adapted it (else this test shows nothing)
    mpc.reset()
    assert mpc.solver.rho == rho0
    _, again = closed_loop(mpc, sim.trajectory, beliefs)
    _, fresh = closed_loop(SharedControlMPC(model, cfg), sim.trajectory, beliefs)
    for a, b, c in zip(first, again, fresh, strict=True):
        assert np.array_equal(a.u, b.u) and np.array_equal(b.u, c.u)
        assert np.array_equal(a.plan, b.plan)


def test_a_reset_mpc_with_a_changing_hessian_repeats_a_fresh_one_and_leaves_the_shared_qp_alone(stream):
    """With ``fixed_hessian=False`` OSQP is given new values of P at every step; its wrapper
    writes them into the matrices it was set up with. They must not be the structure's (shared
    by every MPC of the configuration), and reset() forgets them."""
    sim, beliefs, model = stream
    cfg = MPCConfig(fixed_hessian=False)
    mpc = SharedControlMPC(model, cfg)
    p_before = mpc.qp.P.data.copy()
    _, first = closed_loop(mpc, sim.trajectory, beliefs)
    assert np.array_equal(mpc.qp.P.data, p_before)
    mpc.reset()
    _, again = closed_loop(mpc, sim.trajectory, beliefs)
    _, fresh = closed_loop(SharedControlMPC(model, cfg), sim.trajectory, beliefs)
    assert sum(c.alpha > 0 for c in first) > 20  # P changed with alpha at many steps
    for a, b, c in zip(first, again, fresh, strict=True):
        assert np.array_equal(a.u, b.u) and np.array_equal(b.u, c.u)
