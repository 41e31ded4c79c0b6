"""The control package's boundary: config validation, wrong shapes, the public names, the
import isolation of the core, the QP builder's invariants and the clip's priorities."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import psychic.control as pc
import pytest
import scipy.sparse as sp
from psychic.control import MPCConfig, build_qp, clip_command, objective, qp_data
from psychic.control.limits import constant_accel

import psychic


def test_every_public_name_resolves():
    for name in pc.__all__:
        assert getattr(pc, name) is not None, name
    wanted = ("MPCConfig", "Command", "SharedControlMPC", "DirectTeleop", "PolicyBlending",
              "HindsightAssistance", "arbitration", "ReferenceQP", "export_operator",
              "export_qp")  # fmt: skip
    assert set(wanted) <= set(pc.__all__)


def test_import_psychic_imports_no_casadi_or_osqp_and_control_does():
    mods = "('casadi', 'osqp', 'mujoco', 'rerun')"
    code = (
        f"import sys, psychic; print('core', [m in sys.modules for m in {mods}]);"
        f"import psychic.control; print('control', [m in sys.modules for m in {mods}])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["core [False, False, False, False]", "control [True, True, False, False]"]


@pytest.mark.parametrize(
    "field, value",
    [
        ("horizon", 1), ("horizon", 2.5), ("dt", 0.0), ("dt", -1.0), ("max_speed", np.nan),
        ("max_accel", 0.0), ("alpha_max", 1.5), ("alpha_max", -0.1), ("confidence", "argmax"),
        ("confidence_ramp", (0.6, 0.2)), ("confidence_ramp", (0.1,)), ("deadline_s", 0.0),
        ("stale_after_s", -1.0), ("accept_inaccurate", 1), ("workspace", ((0, 0, 0), (1, 1))),
        ("workspace", ((0, 0, 1), (1, 1, 0.5))), ("n_axes", 0), ("max_iter", 0), ("disc_settled", 1.0),
        ("accel_weight", 0.0), ("track_kd", np.inf),
    ],
)  # fmt: skip
def test_an_invalid_config_names_the_field(field, value):
    with pytest.raises(psychic.ValidationError, match=field):
        MPCConfig(**{field: value})


def test_config_replace_and_defaults():
    cfg = MPCConfig()
    assert cfg.horizon == 20 and cfg.dt == 0.05 and cfg.n_axes == 3
    np.testing.assert_array_equal(cfg.workspace_lo, [-0.5, -0.5, 0.0])
    assert cfg.replace(alpha_max=0.2).alpha_max == 0.2 and cfg.alpha_max == 0.7
    with pytest.raises(psychic.ValidationError, match="unknown"):
        cfg.replace(alfa=0.2)
    assert MPCConfig(n_axes=2).workspace == ((-0.5, -0.5), (0.5, 0.5))
    for goal in psychic.default_goals(3):
        assert cfg.in_workspace(goal)


@pytest.fixture(scope="module")
def model():
    sim = psychic.simulate_operator("two-goal", rng=0)
    return psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal)


def test_wrong_shapes_name_the_argument(model):
    for ctl in (pc.SharedControlMPC(model), pc.DirectTeleop(MPCConfig())):
        with pytest.raises(psychic.ValidationError, match="robot_state"):
            ctl.step(np.zeros(3), np.zeros(3), None)
        with pytest.raises(psychic.ValidationError, match="robot_state"):
            ctl.step("abc", np.zeros(3), None)
        with pytest.raises(psychic.ValidationError, match="hand"):
            ctl.step(np.zeros(6), np.zeros(2), None)
        with pytest.raises(psychic.ValidationError, match="belief"):
            ctl.step(np.zeros(6), np.zeros(3), {"goal": np.zeros(3)})
        with pytest.raises(psychic.ValidationError, match="t"):
            ctl.step(np.zeros(6), np.zeros(3), None, "now")
    with pytest.raises(psychic.ValidationError, match="config"):
        pc.DirectTeleop({"horizon": 20})
    with pytest.raises(psychic.ValidationError, match="config"):
        pc.SharedControlMPC(model, {"horizon": 20})
    with pytest.raises(psychic.ValidationError, match="goals"):
        pc.HindsightAssistance(MPCConfig(), np.zeros((2, 2)))


def test_a_command_holds_every_field_and_stays_frozen(model):
    """The gate builds commands through ``Command.trusted``: every field is there, as a
    dataclass-built command has them, and a command cannot be changed."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(pc.Command)}
    ctls = (pc.SharedControlMPC(model), pc.DirectTeleop(MPCConfig()), pc.PolicyBlending(MPCConfig()))
    for ctl in ctls:
        for hand in (np.array([0.1, 0.0, 0.2]), None):  # a passed proposal and a fallback
            c = ctl.step(np.zeros(6), hand, None, 0.0)
            assert set(vars(c)) == names and np.all(np.isfinite(c.u))
            with pytest.raises(dataclasses.FrozenInstanceError):
                c.alpha = 1.0


def test_the_qp_matches_its_definition_and_keeps_its_pattern():
    """½ zᵀPz + qᵀz + c equals the cost written out term by term; only values change per step."""
    cfg = MPCConfig(horizon=6)
    qp = build_qp(cfg)
    rng = np.random.default_rng(1)
    n, d, dt = cfg.horizon, cfg.n_axes, cfg.dt
    pattern = (qp.P.indices.copy(), qp.P.indptr.copy())
    for _ in range(5):
        p0, v0, a_prev = rng.normal(0, 0.2, 3), rng.normal(0, 0.3, 3), rng.normal(0, 1, 3)
        target, weights = rng.normal(0, 0.3, (n, d)), rng.uniform(0, 1, (n, d))
        alpha, goal = rng.uniform(0, 0.7), rng.normal(0, 0.3, 3)
        data = qp_data(qp, p0, v0, a_prev, target, weights, alpha, goal)
        z = rng.normal(0, 0.1, qp.P.shape[0])
        p = z[qp.p_slice].reshape(n, d)
        a = z[qp.a_slice].reshape(n, d) / dt**2
        da = np.diff(np.vstack([a_prev, a]), axis=0)
        direct = (
            np.sum(weights * (p - target) ** 2) + alpha * cfg.goal_weight * np.sum((p - goal) ** 2)
            + cfg.accel_weight * np.sum(a**2) + cfg.jerk_weight * np.sum(da**2)
        )  # fmt: skip
        assert objective(qp, data, z) == pytest.approx(direct, rel=1e-12)
        assert data.Px.shape == qp.P.data.shape  # same pattern, new values
    np.testing.assert_array_equal(qp.P.indices, pattern[0])
    np.testing.assert_array_equal(qp.P.indptr, pattern[1])
    # the dynamics rows: a trajectory of the double integrator satisfies them exactly
    accels = rng.normal(0, 1, (n, d))
    pk, vk, ps, vs = p0, v0, [], []
    for ak in accels:
        pk, vk = pk + vk * dt + 0.5 * dt**2 * ak, vk + ak * dt
        ps.append(pk)
        vs.append(vk)
    z = np.concatenate([np.ravel(ps), dt * np.ravel(vs), dt**2 * accels.ravel()])
    az = qp.A @ z
    neq = 2 * n * d
    rhs = qp_data(qp, p0, v0, a_prev, target, weights, 0.0, None)
    np.testing.assert_allclose(az[:neq], rhs.l[:neq], atol=1e-12)
    np.testing.assert_array_equal(rhs.l[:neq], rhs.u[:neq])
    assert sp.issparse(qp.A) and qp.A.shape == (6 * n * d, 3 * n * d)


def test_the_clip_keeps_its_priorities():
    cfg = MPCConfig()
    zero = np.zeros(3)
    p = np.array([0.0, 0.0, 0.2])
    assert np.all(clip_command(np.array([100.0, -100.0, 0.0]), p, zero, zero, cfg)[:2] == [3.0, -3.0])  # jerk
    u = clip_command(np.array([100.0, 0, 0]), p, zero, np.array([4.0, 0, 0]), cfg)
    assert u[0] == cfg.max_accel  # actuator bound
    v = np.array([0.98, 0, 0])
    u = clip_command(np.array([4.0, 0, 0]), p, v, np.array([4.0, 0, 0]), cfg)
    assert v[0] + u[0] * cfg.dt == pytest.approx(cfg.max_speed)  # speed bound
    fast = np.array([3.0, 0, 0])  # beyond reach in one step: brake as hard as allowed
    u = clip_command(np.array([4.0, 0, 0]), p, fast, np.array([-4.0, 0, 0]), cfg)
    assert u[0] == -cfg.max_accel
    edge = np.array([0.49, 0.0, 0.2])  # 1 cm from the wall at 0.5 m/s: the workspace binds
    u = clip_command(np.array([4.0, 0, 0]), edge, np.array([0.1, 0, 0]), np.array([0.0, 0, 0]), cfg)
    assert edge[0] + 0.1 * cfg.dt + 0.5 * cfg.dt**2 * u[0] <= 0.5 + 1e-12


@pytest.mark.parametrize(
    "cfg", [MPCConfig(), MPCConfig(max_speed=0.3, max_accel=1.5, workspace=((-0.2,) * 3, (0.3,) * 3))]
)
def test_the_gates_compiled_clip_equals_clip_command(cfg):
    """The gate clips through CompiledClip: bitwise the values of clip_command, from states well
    inside the limits to states beyond every one of them (too fast, outside the box)."""
    from psychic.control.clip_function import CompiledClip

    clip, rng = CompiledClip(cfg), np.random.default_rng(7)
    edges = 0
    for i in range(20000):
        scale = [0.1, 1.0, 10.0, 100.0][i % 4]
        u, prev = rng.normal(0, scale, 3), rng.normal(0, scale, 3)
        p, v = rng.uniform(-0.7, 0.7, 3), rng.normal(0, scale / 5, 3)
        want = clip_command(u, p, v, prev, cfg)
        np.testing.assert_array_equal(clip(u, p, v, prev), want)
        edges += bool(np.any(np.abs(want) == cfg.max_accel))
        if i % 10 == 0:  # the clipped command held over the horizon: constant_accel's values too
            if i % 20 == 0:
                p[i % 3], v[i % 3] = -0.0, -0.0  # signed zeros: nothing simplified away at t = 0
            held, plan = clip.hold(u, p, v, prev)
            want = clip_command(u, p, v, prev, cfg)
            np.testing.assert_array_equal(held, want)
            expected = constant_accel(p, v, want, cfg.horizon, cfg.dt)
            assert plan.shape == expected.shape and plan.tobytes() == expected.tobytes()
    assert edges > 5000  # the actuator bound was reached often
