"""The safety gate: hostile inputs and solver faults give finite commands within the limits and
the documented fallback, for the MPC and every baseline (hypothesis properties and targeted
faults: NaN/inf/1e300 hand or state, stale input, NaN goal weights, goals outside the workspace,
infeasible bounds, a zero deadline, a solver that raises or returns garbage, l > u)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from psychic.control import (
    DirectTeleop,
    HindsightAssistance,
    MPCConfig,
    PolicyBlending,
    SharedControlMPC,
    clip_command,
)
from psychic.control.solver import SolveResult

import psychic

DT = 0.05
CFG = MPCConfig(deadline_s=0.5)  # a generous deadline: only the deadline test times out
GOALS = psychic.default_goals(3)


@pytest.fixture(scope="module")
def model():
    sim = psychic.simulate_operator("two-goal", rng=0)
    return psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal)


def belief(model, goal=GOALS[0], weights=(0.9, 0.05, 0.05), t=0.0, index=0, jump=(0, 0, 0), sync=False,
           settled=0.8, velocity=(0.0, 0.0, 0.0)):  # fmt: skip
    goal = np.asarray(goal, dtype=float)
    return psychic.Belief(
        t=t, n_samples=50, goal=goal, goal_index=index, goal_weights=np.asarray(weights, dtype=float),
        jump=np.asarray(jump, bool), synchronous=sync, settled=settled, settled_axes=np.full(3, settled),
        velocity=np.asarray(velocity, float), dynamic_goal=goal, km=None, model=model, prediction=goal,
        horizon=DT,
    )  # fmt: skip


def controllers(model, config=CFG):
    return [
        SharedControlMPC(model, config),
        DirectTeleop(config),
        PolicyBlending(config),
        HindsightAssistance(config, GOALS),
    ]


def assert_safe(c, state, u_prev, config=CFG):
    """Finite, |u| <= max_accel, the speed bound kept whenever one step can keep it."""
    assert np.all(np.isfinite(c.u)) and c.u.shape == (config.n_axes,)
    assert np.all(np.isfinite(c.plan)) and np.all(np.isfinite(c.rollout))
    assert c.plan.shape == c.rollout.shape == (config.horizon + 1, config.n_axes)
    assert np.all(np.abs(c.u) <= config.max_accel + 1e-9)
    assert c.fallback in (None, "shifted", "operator", "brake")
    assert math.isfinite(c.alpha) and 0 <= c.alpha <= 1
    x = np.asarray(state, dtype=float)
    d = config.n_axes
    if np.all(np.isfinite(x)) and np.all(np.abs(x) <= 1e6):
        v = x[d:]
        reachable = np.abs(v) <= config.max_speed + config.max_accel * config.dt
        after = np.abs(v + c.u * config.dt)
        assert np.all(after[reachable] <= config.max_speed + 1e-9)
        if u_prev is not None:  # jerk kept whenever speed and workspace allow (checked on the clip)
            np.testing.assert_allclose(clip_command(c.u, x[:d], v, u_prev, config), c.u, atol=1e-12)


# ------------------------------------------------------------------ targeted faults
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e300])
def test_a_bad_hand_is_no_operator_input(model, bad):
    for ctl in controllers(model):
        x = np.array([0.1, 0.0, 0.2, 0.3, -0.2, 0.0])
        hand = np.array([0.1, bad, 0.2])
        c = ctl.step(x, hand, belief(model), 0.0)
        assert_safe(c, x, None)
        assert not c.hand_valid and c.alpha == 0 and c.goal is None
        assert c.fallback is None  # holding position is the plan, not a fault of the plan
        assert ctl.stats["no_hand"] == {"not finite or insane": 1}
        # holding: the robot decelerates along its velocity
        assert np.all(c.u[:2] * x[3:5] < 0)


def test_absent_and_stale_hands(model):
    for ctl in controllers(model):
        x = np.zeros(6)
        x[:3] = [0.0, 0.0, 0.2]
        c = ctl.step(x, None, belief(model, t=0.0), 0.0)
        assert not c.hand_valid and c.alpha == 0
        c = ctl.step(x, np.array([0.1, 0.0, 0.2]), belief(model, t=0.0), 1.0)  # belief 1 s old
        assert not c.hand_valid and c.alpha == 0
        c = ctl.step(x, np.array([0.1, 0.0, 0.2]), None, 1.0, hand_t=0.9)  # 0.1 s: fresh
        assert c.hand_valid
        c = ctl.step(x, np.array([0.1, 0.0, 0.2]), None, 2.0, hand_t=1.0)
        assert not c.hand_valid
        faults = ctl.stats["no_hand"]
        assert faults["absent"] == 1 and sum(v for k, v in faults.items() if k.startswith("stale")) == 2


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e300])
def test_a_bad_robot_state_brakes_or_shifts(model, bad):
    for ctl in controllers(model):
        x = np.array([0.0, 0.0, 0.2, 0.2, 0.0, 0.0])
        hand = np.array([0.2, 0.1, 0.2])
        first = ctl.step(x, hand, belief(model), 0.0)
        bad_x = x.copy()
        bad_x[3] = bad
        c = ctl.step(bad_x, hand, belief(model), DT)
        assert_safe(c, bad_x, None)
        assert c.status == "invalid_state"
        want = "shifted" if isinstance(ctl, SharedControlMPC) else "brake"
        assert c.fallback == want
        if want == "brake":  # from the last valid velocity (0.2 m/s on x), jerk-limited
            assert c.u[0] == pytest.approx(max(first.u[0] - CFG.max_accel_change, -CFG.max_accel))
        assert ctl.stats["invalid_state"] == 1
        fresh = type(ctl)(CFG) if not isinstance(ctl, SharedControlMPC) else SharedControlMPC(model, CFG)
        c = fresh.step(bad_x, hand, belief(model), 0.0)
        assert c.fallback == "brake" and np.all(c.u == 0)  # no state ever seen: no motion commanded


def test_nan_goal_weights_and_goals_outside_the_workspace_are_not_assisted(model):
    x = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    hand = np.array([0.05, 0.05, 0.2])
    cases = [
        belief(model, weights=(np.nan, 0.5, 0.5)),
        belief(model, goal=(0.9, 0.0, 0.2)),  # x beyond the box's 0.5 m
        belief(model, goal=(np.nan, 0.0, 0.2)),
        belief(model, weights=()),
    ]
    for b in cases:
        ctls = [*controllers(model)[:3], HindsightAssistance(CFG)]  # hindsight on the belief's goal
        for ctl in ctls:
            c = ctl.step(x, hand, b, 0.0)
            assert_safe(c, x, None)
            assert c.alpha == 0 and c.goal is None and c.fallback is None
    # hindsight over known goals: one outside the box, all the belief on it: no assistance
    goals = GOALS.copy()
    goals[0, 0] = 0.9
    ctl = HindsightAssistance(CFG, goals)
    c = ctl.step(x, hand, belief(model, weights=(1.0, 0.0, 0.0)), 0.0)
    assert c.alpha == 0 and c.goal is None
    np.testing.assert_allclose(c.u, DirectTeleop(CFG).step(x, hand, None, 0.0).u)
    good = belief(model)
    assert SharedControlMPC(model, CFG).step(x, hand, good, 0.0).alpha > 0  # the control case


def test_infeasible_bounds_fall_back_to_the_operator_then_brake(model):
    mpc = SharedControlMPC(model, CFG)
    x = np.array([2.0, 0.0, 0.2, 0.0, 0.0, 0.0])  # 1.5 m outside the box: no plan can enter it
    c = mpc.step(x, np.array([0.3, 0.0, 0.2]), belief(model), 0.0)
    assert c.status in ("primal_infeasible", "primal_infeasible_inaccurate") and c.fallback == "operator"
    assert_safe(c, x, None)
    assert mpc.last_problem.z is not None and np.max(np.abs(mpc.last_problem.z)) > 1e8  # OSQP's garbage
    assert np.all(np.isfinite(c.plan)) and np.max(np.abs(c.plan)) < 10
    c = mpc.step(x, None, belief(model), DT)
    assert c.fallback == "brake"
    x = np.array([0.0, 0.0, 0.2, 3.0, 0.0, 0.0])  # 3 m/s against a 1 m/s limit
    c = SharedControlMPC(model, CFG).step(x, np.array([0.0, 0.0, 0.2]), belief(model), 0.0)
    assert c.fallback == "operator" and c.u[0] == -CFG.max_accel  # decelerate as hard as allowed


def test_a_zero_deadline_falls_back_and_zero_itself_is_refused(model):
    with pytest.raises(psychic.ValidationError, match="deadline_s"):
        MPCConfig(deadline_s=0.0)
    mpc = SharedControlMPC(model, CFG.replace(deadline_s=1e-9))
    x = np.array([0.0, 0.0, 0.2, 0.1, 0.0, 0.0])
    c = mpc.step(x, np.array([0.2, 0.0, 0.2]), belief(model), 0.0)
    assert c.status == "time_limit_reached" and c.fallback == "operator"
    assert_safe(c, x, None)


def test_a_solver_that_raises_falls_back(model, monkeypatch):
    mpc = SharedControlMPC(model, CFG)
    x = np.array([0.0, 0.0, 0.2, 0.1, 0.0, 0.0])
    hand = np.array([0.2, 0.0, 0.2])
    first = mpc.step(x, hand, belief(model), 0.0)
    assert first.fallback is None

    def boom():
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(mpc.solver, "solve", boom)
    c = mpc.step(x, hand, belief(model, t=DT), DT)
    assert c.status == "error" and c.fallback == "shifted" and mpc.stats["errors"] == 1
    assert "solver crashed" in c.reason
    assert_safe(c, x, first.u)
    for k in range(2, 25):  # the previous plan lasts N - 1 steps, then the operator's command
        c = mpc.step(x, hand, belief(model, t=k * DT), k * DT)
    assert c.fallback == "operator"
    assert mpc.stats["fallback"]["shifted"] == CFG.horizon - 1


def test_garbage_and_inaccurate_solutions(model, monkeypatch):
    mpc = SharedControlMPC(model, CFG)
    x = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    hand = np.array([0.2, 0.0, 0.2])
    n, m = mpc.qp.P.shape[0], mpc.qp.A.shape[0]
    # OSQP's infeasibility certificate magnitude, reported as solved: the gate still refuses it
    garbage = SolveResult(np.full(n, 2.1e9), np.zeros(m), "solved", True, False, 1e-4)
    monkeypatch.setattr(mpc.solver, "solve", lambda: garbage)
    c = mpc.step(x, hand, belief(model), 0.0)
    assert c.fallback == "operator" and "insane" in c.reason
    # SOLVED_INACCURATE that meets the constraints: accepted and counted
    mpc = SharedControlMPC(model, CFG)
    inner = mpc.solver.solve

    def inaccurate():
        r = inner()
        return r._replace(status="solved_inaccurate", inaccurate=True)

    monkeypatch.setattr(mpc.solver, "solve", inaccurate)
    c = mpc.step(x, hand, belief(model), 0.0)
    assert c.fallback is None and mpc.stats["inaccurate_accepted"] == 1

    # ... and one that violates them is rejected
    def off():
        r = inner()
        z = r.z.copy()
        z[mpc.qp.v_slice.start] += 1.0  # 20 m/s on the first velocity
        return r._replace(z=z, status="solved_inaccurate", inaccurate=True)

    monkeypatch.setattr(mpc.solver, "solve", off)
    c = mpc.step(x, hand, belief(model), DT)
    assert c.fallback == "shifted" and c.reason.startswith("constraints violated")


def _corrupt_qp_values(mpc, monkeypatch, change):
    """Make the MPC's QP values for a step ``change(data)``, on the path its config takes: the
    compiled prepare (fixed Hessian) or the numpy ``qp_data``."""
    import psychic.control.mpc as mpc_module

    if mpc._fast is not None:
        real = mpc._fast.prepare
        monkeypatch.setattr(
            mpc._fast, "prepare", lambda *a: (lambda r: r._replace(data=change(r.data)))(real(*a))
        )
    else:
        real = mpc_module.qp_data
        monkeypatch.setattr(mpc_module, "qp_data", lambda *a, **k: change(real(*a, **k)))


class _Recording:
    """Stands in for OSQP's compiled solver: its ``update_data_vec`` calls recorded, the rest passed on."""

    def __init__(self, ext, calls):
        self._ext, self._calls = ext, calls

    def update_data_vec(self, **kw):
        self._calls.append(kw)

    def __getattr__(self, name):
        return getattr(self._ext, name)


def _crossed(data):
    l = data.l.copy()  # noqa: E741
    l[0] = data.u[0] + 1.0
    return data._replace(l=l)


@pytest.mark.parametrize("fixed_hessian", [True, False])
@pytest.mark.parametrize("change", [_crossed, lambda data: data._replace(q=np.full_like(data.q, np.nan))])
def test_l_above_u_and_nan_q_are_caught_before_osqp_ignores_them(model, monkeypatch, fixed_hessian, change):
    mpc = SharedControlMPC(model, MPCConfig(deadline_s=0.5, fixed_hessian=fixed_hessian))
    calls = []
    monkeypatch.setattr(mpc.solver._solver, "update", lambda **kw: calls.append(kw))
    if mpc.solver._ext is not None:  # the compiled solver's vector update, which the adapter calls
        monkeypatch.setattr(mpc.solver, "_ext", _Recording(mpc.solver._ext, calls))
    _corrupt_qp_values(mpc, monkeypatch, change)
    c = mpc.step(np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0]), np.array([0.2, 0.0, 0.2]), belief(model), 0.0)
    assert c.status == "invalid_data" and c.fallback == "operator" and calls == []
    assert np.all(np.isfinite(c.u)) and mpc.stats["fallback"] == {"operator": 1}


# ------------------------------------------------------------------------ properties
hostile = st.one_of(
    st.floats(-1.0, 1.0),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e5, 2.0, -3.0]),
)
vec3 = st.lists(hostile, min_size=3, max_size=3)


@st.composite
def step_inputs(draw):
    state = draw(st.lists(hostile, min_size=6, max_size=6))
    hand = draw(st.one_of(st.none(), vec3))
    b = None
    if draw(st.booleans()):
        weights = draw(st.lists(st.one_of(st.floats(0, 1), st.just(np.nan)), min_size=0, max_size=3))
        b = dict(
            goal=draw(vec3), weights=weights, index=draw(st.sampled_from([-1, 0, 1, 2])),
            jump=draw(st.lists(st.booleans(), min_size=3, max_size=3)), sync=draw(st.booleans()),
            settled=draw(st.one_of(st.floats(0, 1), st.just(np.nan))), velocity=draw(vec3),
            t=draw(st.one_of(st.floats(-1, 5), st.just(np.nan))),
        )  # fmt: skip
    t = draw(st.one_of(st.none(), st.floats(0, 5)))
    return state, hand, b, t


@pytest.fixture(scope="module")
def all_controllers(model):
    return controllers(model)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(step_inputs(), min_size=1, max_size=4))
def test_any_input_gives_a_safe_command(all_controllers, model, steps):
    for ctl in all_controllers:
        ctl.reset()
        for state, hand, b, t in steps:
            u_prev = ctl.previous_command
            bel = belief(model, **b) if b is not None else None
            c = ctl.step(np.array(state), None if hand is None else np.array(hand), bel, t)
            assert_safe(c, state, u_prev)


def test_sane_means_finite_with_a_bounded_norm_in_numpy_and_in_casadi():
    """``sane`` (numpy) and the compiled functions' test agree: finite, Euclidean norm within
    SANE_MAGNITUDE; one NaN or inf anywhere, or an overflowing sum of squares, is insane."""
    import casadi as ca
    from psychic.control.limits import SANE_MAGNITUDE, sane
    from psychic.control.step_functions import all_sane

    x = ca.SX.sym("x", 7)
    compiled = ca.Function("sane", [x], [all_sane(x)])
    rng = np.random.default_rng(3)
    cases = [
        np.zeros(7),
        np.full(7, SANE_MAGNITUDE / np.sqrt(7) * 0.999),
        np.full(7, SANE_MAGNITUDE / np.sqrt(7) * 1.001),
    ]
    for _ in range(300):
        v = rng.normal(0, 1, 7) * 10.0 ** rng.uniform(-3, 200)
        if rng.random() < 0.3:
            v[rng.integers(7)] = rng.choice([np.nan, np.inf, -np.inf])
        cases.append(v)
    for v in cases:
        want = bool(
            np.all(np.isfinite(v)) and np.sqrt(np.sum(v.astype(np.longdouble) ** 2)) <= SANE_MAGNITUDE
        )
        assert sane(v) is want
        assert bool(compiled(v)) is want
        assert sane(v.reshape(1, 7)) is want  # any shape: all its entries
    assert sane(np.zeros(0)) and sane([1, 2]) and sane(np.array([3, 4], dtype=np.int64))
    assert not sane(None) and not sane(["a"]) and not sane([None]) and not sane(np.array([1 + 2j]))
