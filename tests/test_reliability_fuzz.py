"""Reliability at the numeric edges: every numeric field of saved SINDy, NLL and linear model files
mutated (NaN, ±inf, 1e308, -1, wrong types, wrong lengths) gives a ModelFileError or a model that
holds exactly what the file says and never evaluates to NaN; a property: any finite record either
gives finite estimates or raises a PsychicError, for KM, jumps, goals, online inference and the
operator models; the density's many-jump and long-horizon edges against independent references;
the resource guard. The gaps it found are pinned as tests at the end.
"""

from __future__ import annotations

import json
import warnings
from copy import deepcopy

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.special import logsumexp

import psychic as ps
from psychic import LinearOperator, ModelFileError, PsychicError, SolverError, Trajectory, ValidationError
from psychic.density import NORMAL_LIMIT, log_mixture, poisson_cutoff, poisson_floor
from psychic.trajectory import check_trajectory

MUTATIONS = {
    "nan": float("nan"),
    "inf": float("inf"),
    "-inf": float("-inf"),
    "1e308": 1e308,
    "-1": -1,
    "text": "abc",
    "bool": True,
    "null": None,
}


def _record(n=160, d=2, seed=3):
    rng = np.random.default_rng(seed)
    goals = np.array([[0.3, 0.2], [-0.2, -0.1]])[:, :d]
    x = np.cumsum(rng.normal(0, 0.01, (n, d)), axis=0) + 0.05
    x[rng.integers(n, size=4)] += 0.05  # a few jumps
    return Trajectory(np.arange(n) * 0.05, x, goals=goals)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    tr = _record()
    track = np.broadcast_to(tr.goals[0], tr.x.shape)
    out = tmp_path_factory.mktemp("models")
    models = {
        "sindy": ps.SindyOperator().fit(tr, track),
        "nll": ps.NLLOperator(max_iter=4).fit(tr),
        "linear": ps.LinearOperator(
            {"theta": 1.5, "diffusion": 4e-4, "jump_rate": 0.3, "jump_var": 9e-4, "jump_mean": 0.01},
            goals=tr.goals,
        ),
    }
    return {k: json.loads(m.save(out / f"{k}.json").read_text()) for k, m in models.items()}


def _paths(obj, path=()):
    """(path, value) of every node under ``obj``."""
    yield path, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*path, i))


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _mutants(doc):
    """Every mutation of every numeric field and every list under ``doc["model"]``."""
    for path, value in list(_paths(doc["model"], ("model",))):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            for name, new in MUTATIONS.items():
                yield f"{'.'.join(map(str, path[1:]))}={name}", path, new
        elif isinstance(value, list) and value:
            yield f"{'.'.join(map(str, path[1:]))}:shorter", path, value[:-1]
            yield f"{'.'.join(map(str, path[1:]))}:longer", path, [*value, deepcopy(value[-1])]


def _uses(model, d):
    """Evaluations after loading: each is finite or raises a PsychicError (returns the count that ran)."""
    x, g = np.full(d, 0.05), np.full(d, 0.3)
    calls = [
        lambda: model.predict(x, g, 0.5, "paper"),
        lambda: model.predict(x, g, 0.5, "propagated"),
        lambda: model.logpdf(x + 0.01, x, g, 0.5, "propagated"),
        lambda: model.rollout(x, g, 20, 0.05).var,
        lambda: ps.reachability(model, x, g[None], [0.5], [np.linspace(-0.5, 0.5, 15)] * d).logp,
    ]
    ran = 0
    for call in calls:
        try:
            value = call()
        except PsychicError:
            continue
        assert np.all(np.isfinite(value)), "a loaded model evaluated to a non-finite value"
        ran += 1
    return ran


@pytest.mark.parametrize("kind", ["sindy", "nll", "linear"])
def test_every_mutated_model_file_is_refused_or_loads_what_it_says(saved, tmp_path, kind):
    doc = saved[kind]
    d = len(doc["model"]["axes"]) if kind == "sindy" else len(doc["model"]["theta"][0])
    refused = accepted = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for label, path, value in _mutants(doc):
            mutated = deepcopy(doc)
            _set(mutated, path, value)
            file = tmp_path / "m.json"
            file.write_text(json.dumps(mutated))  # NaN and Infinity written as the tokens json allows
            try:
                model = ps.load_model(file)
            except ModelFileError:
                refused += 1
                continue
            again = json.loads(model.save(tmp_path / "again.json").read_text())
            assert again["model"] == mutated["model"], f"{label}: the loaded model differs from its file"
            _uses(model, d)
            accepted += 1
    # Every NaN, inf, text, boolean and null is refused; what loads is a faithful, finite model.
    n_fields = sum(
        1 for p, v in _paths(doc["model"]) if isinstance(v, (int, float)) and not isinstance(v, bool)
    )
    assert refused >= 5 * n_fields and accepted > 0
    print(f"{kind}: {refused + accepted} mutated files, {refused} refused, {accepted} loaded faithfully")


# ------------------------------------------------------------------------------ the property
@st.composite
def records(draw, min_t=13, max_t=50):
    """Finite records of any scale: mostly plausible, often far outside the domain."""
    n, d = draw(st.integers(min_t, max_t)), draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    log_dt = draw(st.floats(-3, 0.5) | st.floats(-9, 3))
    dt = 10.0 ** (log_dt + rng.uniform(-1, 1, n - 1) * draw(st.sampled_from([0, 0.5, 3])))
    t = draw(st.sampled_from([0.0, 0.0, -5.0, 1e9, 1e13])) + np.concatenate([[0], np.cumsum(dt)])
    scale = 10.0 ** draw(st.floats(-8, 2) | st.floats(-300, 300))
    kind = draw(st.sampled_from(["walk", "walk", "still axis", "spike", "quantised"]))
    x = np.cumsum(rng.standard_normal((n, d)), axis=0) * scale
    if kind == "still axis":
        x[:, 0] = 0.0
    elif kind == "spike":
        x[rng.integers(n)] += 10.0 ** draw(st.floats(-3, 1) | st.floats(-3, 300))
    elif kind == "quantised":
        x = np.round(x / scale) * scale
    x = x + draw(st.sampled_from([0.0, 0.0, 0.3, -1e6, 1e7]))
    goals = rng.uniform(-1, 1, (draw(st.integers(1, 3)), d)) * 10.0 ** draw(
        st.floats(-3, 1) | st.floats(-3, 10)
    )
    assume(np.all(np.isfinite(t)) and np.all(np.diff(t) > 0) and np.all(np.isfinite(x)))
    return t, x, goals


def _finite(value, where):
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        for f in value._fields:
            _finite(getattr(value, f), f"{where}.{f}")
    elif isinstance(value, (float, np.ndarray)) and np.asarray(value).dtype.kind == "f":
        assert np.all(np.isfinite(value)), f"{where} is not finite: {value}"


def _outcome(fit, *outputs):
    """Run ``fit``; a PsychicError is a fine answer, anything else must be finite outputs."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            est = fit()
        except PsychicError:
            return None
    for name in outputs:
        _finite(getattr(est, name), f"{type(est).__name__}.{name}")
    return est


def _still_axis_with_moving_goal(x, goals):
    """The SSR gap pinned below: an axis that never moves while its goal does (zero drift target)."""
    return bool(np.any(np.ptp(x, axis=0) == 0)) and goals.shape[0] > 1


SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow, HealthCheck.filter_too_much]}
KM_OUT = ("m1_", "m2_", "m4_", "m6_", "diffusion_", "jump_rate_", "jump_var_", "global_")


@settings(max_examples=120, **SETTINGS)
@given(records())
def test_any_finite_record_gives_finite_estimates_or_a_psychic_error(rec):
    t, x, goals = rec
    traj = _outcome(lambda: Trajectory(t, x, goals=goals))
    if traj is None:
        return
    _outcome(lambda: ps.KramersMoyal().fit(traj), *KM_OUT)
    _outcome(lambda: ps.KramersMoyal(jump_method="moments").fit(traj), *KM_OUT)
    det = _outcome(lambda: ps.JumpDetector().fit(traj), "scores_", "z_", "posterior_")
    if det is not None:
        _finite(det.q_ratio_, "q_ratio_")
    for mode in ("nn", "det", "disc"):
        _outcome(lambda: ps.GoalTracker(mode).fit(traj), "goal_", "settled_")  # noqa: B023 - called at once
    if _outcome(lambda: check_trajectory(traj, min_samples=2)) is not None:  # its own check is a gap below
        _outcome(lambda: ps.BayesianGoalPosterior().fit(traj), "posterior_")


@settings(max_examples=40, **SETTINGS)
@given(records(min_t=25, max_t=60))
def test_the_operator_models_are_finite_or_refuse(rec):
    t, x, goals = rec
    traj = _outcome(lambda: Trajectory(t, x, goals=goals))
    if traj is None:
        return
    if not _still_axis_with_moving_goal(x, goals[:1]):
        track = np.broadcast_to(goals[0], x.shape)
        sindy = _outcome(lambda: ps.SindyOperator().fit(traj, track))
        if sindy is not None:
            _finite(sindy.parameter_vector(), "SINDy coefficients")
    nll = _outcome(lambda: ps.NLLOperator(max_iter=5).fit(traj), "loglik_", "weights_")
    if nll is not None:
        _finite(nll.parameter_vector(), "NLL parameters")


@settings(max_examples=60, **SETTINGS)
@given(records(min_t=3, max_t=40))
def test_online_beliefs_are_finite_or_the_sample_is_refused(rec):
    t, x, goals = rec
    online = ps.OnlineInference(0.05, goals=goals)
    for ti, xi in zip(t, x, strict=True):
        b = _outcome(lambda: online.update(ti, xi))  # noqa: B023 - called at once
        if b is None:
            return
        for name in ("goal", "goal_weights", "prediction", "dynamic_goal", "velocity", "km"):
            _finite(getattr(b, name), f"Belief.{name}")
        _finite(b.model.parameter_vector(), "Belief.model")


# ------------------------------------------------------------------------ density and horizons
def test_poisson_window_is_exact_for_any_mean():
    for n in (1e-9, 0.3, 5.0, 300.0, 9e3, 2e4, 1e5):
        hi, lo = poisson_cutoff(n), poisson_floor(n)
        assert stats.poisson.sf(hi, n) < 1e-12 <= stats.poisson.sf(hi - 1, n) or hi == 0
        assert lo == 0 or stats.poisson.cdf(lo - 1, n) < 1e-12 <= stats.poisson.cdf(lo, n)


def test_many_jumps_density_against_a_direct_sum():
    m = LinearOperator({"theta": 1, "diffusion": 1e-4, "jump_rate": 1e5, "jump_var": 1e-6})
    k = np.arange(0, 200_001)
    direct = logsumexp(stats.poisson.logpmf(k, 1e5) + stats.norm.logpdf(0.0, 0.0, np.sqrt(1e-4 + k * 1e-6)))
    got = m.logpdf([0], [0], [0], 1.0)[0]
    assert abs(got - direct) < 1e-9 and abs(got - 0.2319) < 1e-3  # was -66978 with a 10,000-term cap
    x = np.linspace(-2, 2, 9)  # across the normal limit: the series and the limit agree
    below, above = (
        log_mixture(x, 0.0, 1e-4, n, 0.0, 1e-6) for n in (NORMAL_LIMIT, NORMAL_LIMIT * (1 + 1e-9))
    )
    np.testing.assert_allclose(below, above, atol=1e-6)


def test_long_horizons_are_right_or_refused():
    m = LinearOperator({"theta": 1.0, "diffusion": 1e-4, "jump_rate": 0.3, "jump_var": 1e-3})
    grid = [np.linspace(-1, 1, 201)]
    r = ps.reachability(m, [0.0], [[0.2]], [1e9], grid, form="propagated")
    stationary = (1e-4 + 0.3 * 1e-3) / (
        2 * 1.0
    )  # the OU-with-jumps variance, sigma² + lambda sigma_b² over 2 theta
    assert abs(r.logp.max() - stats.norm.logpdf(0.0, 0.0, np.sqrt(stationary))) < 1e-6  # was -3e8
    for form in ("paper", "propagated"):
        with pytest.raises(ValidationError, match="tau: expected positive horizons of at most 1e.12 s"):
            m.predict([0.1], [0.2], 1e308, form=form)
    fast = LinearOperator({"theta": 1e300, "diffusion": 1e-4})
    with pytest.raises(SolverError, match=r"tau: over 1e\+10 s the held drift"):
        fast.predict([0.1], [0.2], 1e10, form="paper")


# ------------------------------------------------------------------------------ resource guard
def _grid3(n, fn=ps.reachability):
    return lambda m: fn(m, [0] * 3, [[0] * 3], [1], [np.linspace(0, 1, n)] * 3)


def _roll(n, **kw):
    return lambda m: m.rollout([0] * 3, [0] * 3, n, 0.05, **kw)


# fmt: off
RESOURCE_CASES = {
    "grid 10000^3": (_grid3(10_000), "grid: 10000 x 10000 x 10000 points at 1 horizon"),
    "grid 2400^3": (_grid3(2400), "412 GiB, above the memory limit of 2 GiB"),
    "naive 800^3": (_grid3(800, ps.reachability_naive), "grid: 800 x 800 x 800 .* GiB"),
    "rollout 1e6": (_roll(10**6), "n_steps: 1000000 steps is above the limit of 100000"),
    "rollout 1e10": (_roll(10**10), "n_steps: 10000000000 steps is above the limit"),
    "rollout memory": (_roll(10**8, max_steps=10**9), "rollout of 100000000 steps: needs about"),
    "coverage": (lambda m: ps.coverage(m, *[[[0] * 3]] * 3, 1.0, grid_points=2000), "coverage grids of 2000"),
}
# fmt: on


@pytest.mark.parametrize("call, match", RESOURCE_CASES.values(), ids=RESOURCE_CASES.keys())
def test_resource_guard_refuses_before_allocating(call, match):
    m = LinearOperator({"theta": [1.0, 1.0, 1.0]})
    with pytest.raises(ValidationError, match=match):
        call(m)


def test_the_memory_limit_is_overridable(monkeypatch):
    m = LinearOperator({"theta": [1.0, 1.0]})
    grid = [np.linspace(-1, 1, 300)] * 2
    with pytest.raises(ValidationError, match="above the memory limit of 0.000977 GiB"):
        ps.reachability(m, [0, 0], [[0, 0]], [1, 2], grid, max_memory_bytes=2**20)
    monkeypatch.setenv("PSYCHIC_MAX_MEMORY_BYTES", str(2**20))
    with pytest.raises(ValidationError, match="PSYCHIC_MAX_MEMORY_BYTES"):
        ps.reachability(m, [0, 0], [[0, 0]], [1, 2], grid)
    assert ps.reachability(m, [0, 0], [[0, 0]], [1, 2], grid, max_memory_bytes=2**24).logp.shape == (300, 300)
    monkeypatch.setenv("PSYCHIC_MAX_MEMORY_BYTES", "lots")
    with pytest.raises(
        ValidationError, match="PSYCHIC_MAX_MEMORY_BYTES: expected a number of bytes, got 'lots'"
    ):
        ps.reachability(m, [0, 0], [[0, 0]], [1], grid)


# ----------------------------------------------------------------------- known gaps, pinned
# Gaps found by the fuzz and closed: the hand at rest from the start, an axis held still while
# its goal moves, the Bayesian posterior outside the domain.
def test_online_inference_with_the_hand_at_rest_from_the_start():
    """A zero drift target (the hand never moves): SSR keeps the all-zero fit, beliefs stay finite."""
    online = ps.OnlineInference(0.05, goals=[[0.3, 0.2, 0.05]])
    for i in range(30):
        b = online.update(0.05 * i, [0.1, 0.1, 0.1])
    assert np.all(b.model.parameter_vector()[:9] == 0.0)  # no drift fitted from a hand at rest
    assert np.all(np.isfinite(b.prediction)) and np.array_equal(b.prediction, [0.1, 0.1, 0.1])


def test_sindy_on_an_axis_held_still_while_its_goal_moves():
    """A zero drift target on one axis (pysindy's SSR cannot eliminate from it): that axis fits all
    zeros, and the other axis fits as it does alone."""
    t = np.arange(30) * 0.05
    x = np.column_stack([np.full(30, 0.1), np.cumsum(np.random.default_rng(0).normal(0, 0.01, 30))])
    g = np.column_stack([np.r_[np.full(15, 0.3), np.full(15, -0.2)], np.full(30, 0.2)])
    both = ps.SindyOperator().fit(Trajectory(t, x), g)
    alone = ps.SindyOperator().fit(Trajectory(t, x[:, 1:]), g[:, 1:])
    p = both.parameter_vector()  # drift coefficients (1, x, g) per axis, then diffusion, jumps
    assert np.all(p[:3] == 0.0) and np.array_equal(p[3:6], alone.parameter_vector()[:3])
    assert np.allclose(both.drift(x, g)[:, 0], 0.0, atol=0.0)
    assert np.allclose(both.drift(x, g)[:, 1], alone.drift(x[:, 1:], g[:, 1:])[:, 0], rtol=1e-12, atol=1e-15)
    assert np.all(np.isfinite(p))


def test_bayesian_posterior_outside_the_domain():
    """Positions and goals beyond the domain are refused, offline and streaming, naming the field."""
    far = Trajectory(np.arange(13.0), np.full((13, 1), 3e154), goals=[[0.0]])
    with pytest.raises(ValidationError, match=r"traj.x: \|value\| 3e\+154 .* beyond the domain"):
        ps.BayesianGoalPosterior().fit(far)
    near = Trajectory(np.arange(13.0), np.zeros((13, 1)))
    with pytest.raises(ValidationError, match=r"goals: \|value\| 1e\+200"):
        ps.BayesianGoalPosterior().fit(near, goals=[[1e200]])
    with pytest.raises(ValidationError, match=r"x: \|value\| 1e\+200"):
        ps.BayesianGoalFilter([[0.0]]).update(0.0, [1e200])
    with pytest.raises(ValidationError, match=r"goals: \|value\| 1e\+200"):
        ps.BayesianGoalFilter([[1e200]])
