"""Exported CasADi files reproduce the in-process operator rollout and QP data."""

from __future__ import annotations

import numpy as np
import pytest
from psychic.control import MPCConfig, build_qp, export_operator, export_qp, qp_data

import psychic


@pytest.fixture(scope="module")
def model():
    sim = psychic.simulate_operator("two-goal", rng=0)
    return psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal)


def test_exported_operator_and_rollout_match(model, tmp_path):
    import casadi as ca

    files = export_operator(model, tmp_path / "op.casadi", n_steps=20, dt=0.05, c_code=True)
    assert [f.name for f in files] == ["op.casadi", "op_rollout.casadi", "op.c"]
    assert "operator_rollout" in files[2].read_text()
    f = ca.Function.load(str(files[0]))
    roll = ca.Function.load(str(files[1]))
    p = model.parameter_vector()
    x, g = np.array([0.05, -0.1, 0.2]), np.array([0.3, 0.25, 0.05])
    out = dict(zip(f.name_out(), f.call([x, g, p]), strict=True))
    for name in ("drift", "diffusion", "jump_rate", "jump_var", "jump_mean"):
        np.testing.assert_allclose(np.asarray(out[name]).ravel(), getattr(model, name)(x, g)[0], atol=1e-12)
    mean, var = roll(x, g, p)
    ref = model.rollout(x, g, 20, 0.05)
    np.testing.assert_allclose(np.asarray(mean).T, ref.mean, atol=1e-10)
    np.testing.assert_allclose(np.asarray(var).T, ref.var, atol=1e-10)


def test_exported_qp_data_matches_qp_data(tmp_path):
    import casadi as ca

    qp = build_qp(MPCConfig())
    files = export_qp(qp, tmp_path / "qp.casadi")
    f = ca.Function.load(str(files[0]))
    mats = ca.Function.load(str(files[1]))()
    np.testing.assert_allclose(np.asarray(ca.DM(mats["A"]).full()), qp.A.toarray())
    np.testing.assert_allclose(np.asarray(ca.DM(mats["P"]).full()), qp.P.toarray())
    rng = np.random.default_rng(0)
    n, d = qp.horizon, qp.n_axes
    for _ in range(3):
        args = (rng.normal(0, 0.2, d), rng.normal(0, 0.3, d), rng.normal(0, 1, d), rng.normal(0, 0.3, (n, d)),
                rng.uniform(0, 1, (n, d)), float(rng.uniform(0, 0.7)), rng.normal(0, 0.3, d))  # fmt: skip
        want = qp_data(qp, *args)
        got = f(args[0], args[1], args[2], args[3].ravel(), args[4].ravel(), args[5], args[6])
        for k, name in enumerate(("Px", "q", "l", "u")):
            np.testing.assert_allclose(np.asarray(got[k]).ravel(), getattr(want, name), atol=1e-12)
        assert float(got[4]) == pytest.approx(want.c, rel=1e-12)
