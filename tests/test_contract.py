"""The estimator and operator-model contract, checked over every class (in the spirit of
scikit-learn's ``check_estimator``): parameters only in ``__init__``, honest ``clone`` and
``set_params``, ``fit`` returns ``self``, unfitted use raises ``NotFittedError``, CasADi export
equal to the numpy terms (plain and parametric), JSON round trips, the streaming protocol."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import psychic
from psychic import (
    BayesianGoalFilter,
    BayesianGoalPosterior,
    GoalTracker,
    JumpDetector,
    JumpDiffusionParams,
    KramersMoyal,
    LinearOperator,
    NLLOperator,
    NotFittedError,
    OnlineInference,
    SindyOperator,
    load_model,
)
from psychic._base import Streaming
from psychic.settle import SettledScore

pytest.importorskip("casadi")


@pytest.fixture(scope="module")
def record():
    return psychic.simulate_operator("two-goal", rng=11, duration=20.0)


def _fit(est, sim):
    """Fit any estimator of the package on a simulated record; returns what ``fit`` returned."""
    traj = sim.trajectory
    if isinstance(est, SindyOperator):
        return est.fit(traj, sim.truth.goal)
    if isinstance(est, NLLOperator):
        return est.fit(traj)
    return est.fit(traj)


ESTIMATORS = [
    lambda: KramersMoyal(window_s=3.0),
    lambda: JumpDetector(window_steps=150),
    lambda: GoalTracker("det", window_s=0.4),
    lambda: BayesianGoalPosterior(beta=15.0),
    lambda: SindyOperator(degree=1, min_samples=30),
    lambda: NLLOperator(max_iter=30),
]
UNFITTED_USE = {
    KramersMoyal: lambda e: e.summary(),
    JumpDetector: lambda e: e.jump_std_,
    GoalTracker: lambda e: e.accuracy(np.zeros(3, dtype=int)),
    BayesianGoalPosterior: lambda e: e.accuracy(np.zeros(3, dtype=int)),
    SindyOperator: lambda e: e.drift(np.zeros((1, 3)), np.zeros((1, 3))),
    NLLOperator: lambda e: e.drift(np.zeros((1, 3)), np.zeros((1, 3))),
}


@pytest.mark.parametrize("make", ESTIMATORS, ids=lambda m: type(m()).__name__)
def test_estimator_contract(make, record):
    est = make()
    names = [p for p in inspect.signature(type(est).__init__).parameters if p != "self"]
    # __init__ stores its parameters and nothing else
    assert sorted(vars(est)) == sorted(names)
    params = est.get_params()
    assert sorted(params) == sorted(names)
    twin = est.clone()
    assert type(twin) is type(est) and twin is not est
    assert {k: repr(v) for k, v in twin.get_params().items()} == {k: repr(v) for k, v in params.items()}
    with pytest.raises(NotFittedError, match="not fitted"):
        UNFITTED_USE[type(est)](est)
    assert _fit(est, record) is est
    learned = [k for k in vars(est) if k.endswith("_") and not k.startswith("_")]
    assert learned, "fit must set learned attributes ending in '_'"
    # set_params changes what get_params reports, and a clone of the fitted estimator is unfitted
    first = names[0]
    est.set_params(**{first: params[first]})
    assert repr(est.get_params()[first]) == repr(params[first])
    fresh = est.clone()
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(fresh))
    with pytest.raises(psychic.ValidationError, match="not a parameter"):
        est.set_params(no_such_parameter=1)


def test_linear_set_params_is_honest():
    model = LinearOperator({"theta": 1.0}, goals=None)
    x, g = np.zeros((1, 1)), np.ones((1, 1))
    assert model.drift(x, g)[0, 0] == pytest.approx(1.0)
    model.set_params(params={"theta": 3.0})
    assert model.drift(x, g)[0, 0] == pytest.approx(3.0)
    assert model.clone().drift(x, g)[0, 0] == pytest.approx(3.0)
    with pytest.raises(psychic.ValidationError, match="diffusion"):
        LinearOperator({"diffusion": -1.0}).drift(x, g)


def _models(record):
    traj = record.trajectory
    goals = traj.goals
    per_goal = JumpDiffusionParams(
        theta=np.array([[2.0, 2.5, 3.0], [1.0, 1.5, 2.0], [2.2, 1.8, 1.4]]),
        diffusion=4e-4,
        jump_rate=[0.3, 0.2, 0.1],
        jump_var=9e-4,
        jump_mean=np.array([[0.01, 0.0, -0.01], [0.0, 0.005, 0.0], [0.0, 0.0, 0.002]]),
    )
    online = OnlineInference(dt=0.05, goals=goals, mode="det").run(traj)[-1].model
    return {
        "sindy": SindyOperator().fit(traj, record.truth.goal),
        "sindy-deg2": SindyOperator(degree=2).fit(traj, record.truth.goal),
        "sindy-moments": SindyOperator(jump_method="moments", moment_degree=1).fit(traj, record.truth.goal),
        "nll": NLLOperator(max_iter=30).fit(traj),
        "linear": LinearOperator(
            {"theta": [2.5, 2.0, 1.5], "diffusion": 4e-4, "jump_rate": 0.3, "jump_var": 9e-4}
        ),
        "linear-per-goal": LinearOperator(per_goal, goals=goals),
        "online-belief": online,
    }


@pytest.fixture(scope="module")
def models(record):
    return _models(record)


MODEL_NAMES = ["sindy", "sindy-deg2", "sindy-moments", "nll", "linear", "linear-per-goal", "online-belief"]


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_casadi_equals_numpy(name, models, record):
    model = models[name]
    rng = np.random.default_rng(3)
    n = 60
    x = rng.uniform(-0.4, 0.4, (n, 3))
    # goals near the known goals (the per-goal laws switch at the nearest one) and anywhere
    g = np.vstack(
        [
            record.trajectory.goals[rng.integers(0, 3, n // 2)] + rng.normal(0, 0.02, (n // 2, 3)),
            rng.uniform(-0.4, 0.4, (n - n // 2, 3)),
        ]
    )
    ref = model.terms(x, g)
    f = model.to_casadi()
    fp = model.to_casadi(parametric=True)
    p = model.parameter_vector()
    assert f.n_in() == 2 and fp.n_in() == 3 and f.n_out() == 5
    assert [f.name_out(i) for i in range(5)] == list(psychic.operator.CASADI_OUTPUTS)
    for i in range(n):
        for out, out_p, want in zip(f(x[i], g[i]), fp(x[i], g[i], p), ref, strict=True):
            np.testing.assert_allclose(np.asarray(out).ravel(), want[i], rtol=0, atol=1e-10)
            np.testing.assert_allclose(np.asarray(out_p).ravel(), want[i], rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ["sindy", "sindy-deg2", "nll", "linear-per-goal"])
def test_casadi_drift_jacobian_matches_the_drift_slope(name, models):
    import casadi as ca

    model = models[name]
    f = model.to_casadi()
    x, g = ca.SX.sym("x", 3), ca.SX.sym("g", 3)
    jac = ca.Function("j", [x, g], [ca.jacobian(f(x, g)[0], x)])
    rng = np.random.default_rng(5)
    for _ in range(10):
        xi, gi = rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3)
        j = np.asarray(jac(xi, gi))
        np.testing.assert_allclose(
            np.diag(j), model._drift_slope(xi[None], gi[None])[0], rtol=1e-6, atol=1e-9
        )
        assert np.all(j[~np.eye(3, dtype=bool)] == 0)  # independent axes


def test_parametric_function_follows_the_online_stream(record):
    """One parametric function, built from an early snapshot, evaluates every later snapshot."""
    traj = record.trajectory
    beliefs = OnlineInference(dt=0.05, goals=traj.goals, mode="det").run(traj)
    first = beliefs[40].model
    fp = first.to_casadi(parametric=True)
    x, g = traj.x[-1], traj.goals[1]
    for b in beliefs[41::37]:
        assert b.model.casadi_structure() == first.casadi_structure()
        out = fp(x, g, b.model.parameter_vector())
        for got, want in zip(out, b.model.terms(x, g), strict=True):
            np.testing.assert_allclose(np.asarray(got).ravel(), want[0], rtol=0, atol=1e-12)
    # the snapshot's one-step prediction is the belief's
    b = beliefs[-1]
    np.testing.assert_allclose(b.model.predict(traj.x[-1], b.goal, b.horizon)[0], b.prediction, atol=1e-12)


@pytest.mark.parametrize(
    "name", ["sindy", "sindy-moments", "nll", "linear", "linear-per-goal", "online-belief"]
)
def test_json_round_trip(name, models, tmp_path):
    model = models[name]
    loaded = load_model(model.save(tmp_path / f"{name}.json"))
    assert type(loaded) is type(model)
    rng = np.random.default_rng(8)
    x, g = rng.uniform(-0.3, 0.3, (20, 3)), rng.uniform(-0.3, 0.3, (20, 3))
    for a, b in zip(model.terms(x, g), loaded.terms(x, g), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.parameter_vector(), model.parameter_vector())
    assert loaded.casadi_structure() == model.casadi_structure()


def test_streaming_protocol(record):
    traj = record.trajectory
    streams = [
        OnlineInference(dt=0.05, goals=traj.goals, mode="det"),
        BayesianGoalFilter(traj.goals),
        SettledScore(traj.n_axes),
    ]
    for s in streams:
        assert isinstance(s, Streaming)
        first = [s.update(t, x) for t, x in zip(traj.t[:30], traj.x[:30], strict=True)]
        s.reset()
        again = [s.update(t, x) for t, x in zip(traj.t[:30], traj.x[:30], strict=True)]
        for a, b in zip(first, again, strict=True):
            a = a.goal_weights if hasattr(a, "goal_weights") else (a.axes if hasattr(a, "axes") else a)
            b = b.goal_weights if hasattr(b, "goal_weights") else (b.axes if hasattr(b, "axes") else b)
            np.testing.assert_array_equal(a, b)
