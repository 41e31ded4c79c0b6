"""The CasADi operator rollout against the numpy ``OperatorModel.rollout`` (to 1e-10), the
parametric function following other models of one structure, and bad models."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from psychic.control import OperatorDynamics, SharedControlMPC, operator_function

import psychic

N, DT = 20, 0.05


@pytest.fixture(scope="module")
def two_goal(sim):
    return sim("two-goal", 0)


@pytest.fixture(scope="module")
def sindy(two_goal):
    return psychic.SindyOperator().fit(two_goal.trajectory, two_goal.truth.goal)


@pytest.fixture(scope="module")
def sindy2(two_goal):
    """A quadratic drift: the Jacobian changes along the rollout."""
    return psychic.SindyOperator(degree=2).fit(two_goal.trajectory, two_goal.truth.goal)


@pytest.fixture(scope="module")
def online_beliefs(two_goal):
    traj = two_goal.trajectory
    oi = psychic.OnlineInference(DT, goals=traj.goals, mode="det")
    return [oi.update(t, x) for t, x in zip(traj.t, traj.x, strict=True)]


def _starts(traj):
    return [(traj.x[i], traj.goals[i % len(traj.goals)]) for i in (0, 17, 40, 77, 110)]


@pytest.mark.parametrize("which", ["sindy", "sindy2", "linear"])
def test_casadi_rollout_equals_numpy_rollout(which, sindy, sindy2, two_goal):
    model = {"sindy": sindy, "sindy2": sindy2, "linear": None}[which]
    if model is None:
        model = psychic.LinearOperator.from_truth(two_goal.truth.params)
    dyn = OperatorDynamics(model, N, DT)
    for x0, g in _starts(two_goal.trajectory):
        mean, var = dyn.rollout(x0, g)
        ref = model.rollout(x0, g, N, DT)
        np.testing.assert_allclose(mean, ref.mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(var, ref.var, rtol=0, atol=1e-10)
        assert np.all(var[1:] > 0)


def test_rollout_with_jump_mean_matches_numpy(two_goal):
    """Jumps enter the moments: a nonzero jump mean shifts the mean and adds mu_b² to the variance."""
    params = psychic.LinearOperator.from_truth(two_goal.truth.params).params
    p = dataclasses.replace(params, jump_mean=np.array([0.01, -0.02, 0.005]))
    model = psychic.LinearOperator(p)
    dyn = OperatorDynamics(model, N, DT)
    x0, g = two_goal.trajectory.x[5], two_goal.trajectory.goals[1]
    mean, var = dyn.rollout(x0, g)
    ref = model.rollout(x0, g, N, DT)
    np.testing.assert_allclose(mean, ref.mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(var, ref.var, rtol=0, atol=1e-10)
    zero = OperatorDynamics(psychic.LinearOperator(params), N, DT)
    assert np.max(np.abs(zero.rollout(x0, g)[0] - mean)) > 1e-3


def test_parametric_function_follows_belief_models(sindy, online_beliefs, two_goal):
    """One function built from the offline model evaluates each online snapshot's own terms."""
    op = operator_function(sindy)
    f = op.function
    dyn = OperatorDynamics(sindy, N, DT)
    rng = np.random.default_rng(0)
    followed = 0
    for b in online_beliefs[30::15]:
        m = b.model
        p = dyn.parameters_for(m)
        assert p is not None, "every online snapshot shares the offline SINDy structure"
        np.testing.assert_array_equal(p, m.parameter_vector())
        x = rng.uniform(-0.3, 0.3, (5, 3))
        g = rng.uniform(-0.3, 0.3, (5, 3))
        for xi, gi in zip(x, g, strict=True):
            out = dict(zip(f.name_out(), f.call([xi, gi, p]), strict=True))
            for name in ("drift", "diffusion", "jump_rate", "jump_var", "jump_mean"):
                want = getattr(m, name)(xi, gi)[0]
                np.testing.assert_allclose(np.asarray(out[name]).ravel(), want, rtol=0, atol=1e-10)
        mean, var = dyn.rollout(b.goal * 0 + two_goal.trajectory.x[40], b.goal, p)
        ref = m.rollout(two_goal.trajectory.x[40], b.goal, N, DT)
        np.testing.assert_allclose(mean, ref.mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(var, ref.var, rtol=0, atol=1e-10)
        followed += 1
    assert followed >= 5


def test_a_model_of_another_structure_is_not_followed(sindy, sindy2):
    dyn = OperatorDynamics(sindy, N, DT)
    assert dyn.parameters_for(sindy2) is None
    assert dyn.parameters_for(None) is None
    np.testing.assert_array_equal(dyn.parameters_for(sindy), sindy.parameter_vector())


class _NoCasadi:
    n_features_in_ = 3


class _PlainOnly:
    """A model whose export takes no ``parametric`` argument: used with coefficients baked in."""

    n_features_in_ = 3

    def __init__(self, model):
        self._m = model

    def to_casadi(self):
        return self._m.to_casadi()


def test_a_model_without_to_casadi_is_refused():
    with pytest.raises(psychic.ValidationError, match="model"):
        SharedControlMPC(_NoCasadi())
    with pytest.raises(psychic.ValidationError, match="model"):
        OperatorDynamics(object(), N, DT)
    with pytest.raises(psychic.ValidationError, match="model"):
        SharedControlMPC(psychic.SindyOperator())  # not fitted


def test_a_plain_export_works_with_baked_in_coefficients(sindy, two_goal):
    dyn = OperatorDynamics(_PlainOnly(sindy), N, DT)
    assert dyn.parameters.size == 0 and dyn.parameters_for(sindy) is None
    x0, g = two_goal.trajectory.x[3], two_goal.trajectory.goals[0]
    ref = sindy.rollout(x0, g, N, DT)
    mean, var = dyn.rollout(x0, g)
    np.testing.assert_allclose(mean, ref.mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(var, ref.var, rtol=0, atol=1e-10)


def test_config_axes_must_match_the_model(sindy):
    with pytest.raises(psychic.ValidationError, match="n_axes"):
        SharedControlMPC(sindy, psychic.control.MPCConfig(n_axes=2))


class _PlainWithStructure(_PlainOnly):
    """Coefficients baked in, yet a structure key like the parametric model's: never shared."""

    def casadi_structure(self):
        return self._m.casadi_structure()


def test_built_functions_are_shared_by_structure_and_never_for_baked_in_coefficients(
    sindy, two_goal, online_beliefs
):
    from psychic.control import MPCConfig
    from psychic.control import step_functions as sf

    cfg = MPCConfig()
    a, b = (SharedControlMPC(online_beliefs[k].model, cfg) for k in (40, 90))
    assert a.dynamics.function is b.dynamics.function and a.qp is b.qp  # one structure, one config
    assert not a.qp.l.flags.writeable and not a.qp.A.data.flags.writeable
    # what a shared (native) function computes is what a freshly built VM one computes
    from psychic.control import operator_dynamics as od

    kept = sf._FUNCTIONS, od._ROLLOUTS
    try:  # nothing shared: every function built again, and evaluated on CasADi's VM
        sf._FUNCTIONS, od._ROLLOUTS = type(kept[0])(), type(kept[1])()
        fresh = SharedControlMPC(online_beliefs[90].model, cfg.replace(native_code=False))
    finally:
        sf._FUNCTIONS, od._ROLLOUTS = kept
    assert fresh.dynamics.function is not b.dynamics.function
    x = np.concatenate([two_goal.trajectory.x[0], np.zeros(3)])
    for k in range(60, 120):
        u, v = (
            m.step(x, two_goal.trajectory.x[k], online_beliefs[k], two_goal.trajectory.t[k])
            for m in (b, fresh)
        )
        np.testing.assert_array_equal(u.u, v.u)
        np.testing.assert_array_equal(u.plan, v.plan)
    # baked-in coefficients: each model its own rollout, even under an equal structure key
    x0, g = two_goal.trajectory.x[3], two_goal.trajectory.goals[0]
    first = OperatorDynamics(_PlainWithStructure(sindy), N, DT)
    other_model = online_beliefs[90].model
    second = OperatorDynamics(_PlainWithStructure(other_model), N, DT)
    assert first.key is None and second.key is None and first.function is not second.function
    np.testing.assert_allclose(second.rollout(x0, g)[0], other_model.rollout(x0, g, N, DT).mean, atol=1e-10)
    np.testing.assert_allclose(first.rollout(x0, g)[0], sindy.rollout(x0, g, N, DT).mean, atol=1e-10)
    assert np.max(np.abs(first.rollout(x0, g)[0] - second.rollout(x0, g)[0])) > 1e-4


def test_structure_keys_tell_power_layouts_apart_and_a_size_mismatch_is_built_afresh(two_goal):
    """Powers of another dtype or shape with the same bytes are another structure; a kept function
    whose coefficient count differs from the model's is not used; a model whose structure is
    None is never followed."""
    s2, lam, jv = np.full(3, 1e-4), np.zeros(3), np.full(3, 1e-4)
    a = psychic.SindyOperator.from_coefficients(
        np.array([[1, 0]], dtype=np.int64), np.full((3, 1), -2.0), s2, lam, jv, axes=("x", "y", "z"), degree=1
    )
    b = psychic.SindyOperator.from_coefficients(
        np.array([[1, 0], [0, 0]], dtype=np.int32),
        np.full((3, 2), -2.0),
        s2,
        lam,
        jv,
        axes=("x", "y", "z"),
        degree=1,
    )
    assert a.casadi_structure() != b.casadi_structure()
    da, db = OperatorDynamics(a, N, DT), OperatorDynamics(b, N, DT)
    assert da.parameters.size != db.parameters.size and da.function is not db.function
    # a structure key that collides anyway (as the bytes-only key did): b is built for itself
    b.casadi_structure = a.casadi_structure
    OperatorDynamics(a, N, DT)
    dc = OperatorDynamics(b, N, DT)
    assert dc.parameters.size == b.parameter_vector().size
    x0, g = two_goal.trajectory.x[3], two_goal.trajectory.goals[0]
    np.testing.assert_allclose(dc.rollout(x0, g)[0], b.rollout(x0, g, N, DT).mean, atol=1e-10)

    class Unstructured(_PlainWithStructure):
        def casadi_structure(self):
            return None

    dyn = OperatorDynamics(a, N, DT)
    assert dyn.parameters_for(Unstructured(a)) is None
    np.testing.assert_array_equal(dyn.parameters_for(a), a.parameter_vector())
