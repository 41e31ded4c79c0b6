"""SINDy operator: drift recovery, agreement with pysindy and CasADi, persistence."""

import json
import warnings

import numpy as np
import pytest

from psychic import ModelFileError, NotFittedError, PsychicError, Trajectory, simulate_operator
from psychic.sindy import SindyOperator


@pytest.fixture(scope="module")
def fitted():
    s = simulate_operator("tour", rng=0, duration=120.0, onset_s=0.0, hesitation_rate=0.0)
    return s, SindyOperator().fit(s.trajectory, s.truth.goal)


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drift_recovers_theta_without_spurious_terms(seed, degree):
    """theta (g - x) with goal switches: 240 s at 20 Hz (4800 samples) recovers theta within 5 %.

    Degree 2 (1, x, g, x², x g, g²) must also select exactly {x, g}. Measured over 10 seeds x 3
    axes at degree 2: max error 3.5 % at 240 s (8 % at 120 s, 12 % at 60 s).
    """
    s = simulate_operator("tour", rng=seed, duration=240.0, onset_s=0.0, hesitation_rate=0.0)
    m = SindyOperator(degree=degree).fit(s.trajectory, s.truth.goal)
    for k, ax in enumerate(s.trajectory.axes):
        terms = m.drift_[k]
        assert sorted(terms.active()) == sorted([ax, f"g_{ax}"]), terms.format()
        by_name = dict(zip(terms.term_names(), terms.coef, strict=True))
        assert abs(-by_name[ax] / 2.5 - 1) < 0.05
        assert abs(by_name[f"g_{ax}"] / 2.5 - 1) < 0.05


def test_numpy_terms_agree_with_pysindy_predict(fitted):
    """Our evaluation from powers_ and coefficients reproduces pysindy's own predict."""
    import pysindy as ps

    s, m = fitted
    traj, goal = s.trajectory, s.truth.goal
    x, g, d, dt = traj.x[:-1, :1], goal[:-1, :1], traj.increments[:, :1], traj.dt
    ref = ps.SINDy(
        optimizer=ps.SSR(alpha=1e-6, criteria="coefficient_value", normalize_columns=True),
        feature_library=ps.PolynomialLibrary(degree=m.degree),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref.fit(x, t=traj.t[:-1], x_dot=d / dt[:, None], u=g, feature_names=["x", "g_x"])
    rng = np.random.default_rng(1)
    xq, gq = rng.uniform(-0.5, 0.5, (200, 1)), rng.uniform(-0.5, 0.5, (200, 1))
    np.testing.assert_allclose(m.drift_[0](xq[:, 0], gq[:, 0]), ref.predict(xq, u=gq)[:, 0], atol=1e-12)
    np.testing.assert_allclose(m.drift_[0].coef, ref.coefficients()[0], atol=0)


@pytest.mark.parametrize("method", ["mixture", "moments"])
def test_to_casadi_matches_python_and_its_jacobian_finite_differences(method):
    import casadi as ca

    s = simulate_operator("tour", rng=3, duration=120.0, onset_s=0.0, hesitation_rate=0.0)
    m = SindyOperator(jump_method=method, moment_degree=1).fit(s.trajectory, s.truth.goal)
    f = m.to_casadi()
    assert f.name() == "operator" and f.n_in() == 2 and f.n_out() == 5
    assert all(f.size1_out(i) == 3 for i in range(5)) and f.size1_in(0) == 3 and f.size1_in(1) == 3
    rng = np.random.default_rng(0)
    xs, gs = rng.uniform(-0.4, 0.4, (100, 3)), rng.uniform(-0.4, 0.4, (100, 3))
    fmap = f.map(100)
    outs = fmap(xs.T, gs.T)
    py = (m.drift(xs, gs), m.diffusion(xs, gs), m.jump_rate(xs, gs), m.jump_var(xs, gs), m.jump_mean(xs, gs))
    for got, want in zip(outs, py, strict=True):
        np.testing.assert_allclose(np.array(got).T, want, rtol=1e-10, atol=1e-14)
    # Jacobian of the drift wrt x (and g) against central differences of the Python model.
    x, g = ca.SX.sym("x", 3), ca.SX.sym("g", 3)
    drift = f(x, g)[0]
    jac = ca.Function("drift_jacobian", [x, g], [ca.jacobian(drift, x), ca.jacobian(drift, g)])
    h = 1e-6
    for i in range(5):
        jx, jg = (np.array(a) for a in jac(xs[i], gs[i]))
        fd_x = np.column_stack(
            [(m.drift(xs[i] + h * e, gs[i]) - m.drift(xs[i] - h * e, gs[i]))[0] / (2 * h) for e in np.eye(3)]
        )
        fd_g = np.column_stack(
            [(m.drift(xs[i], gs[i] + h * e) - m.drift(xs[i], gs[i] - h * e))[0] / (2 * h) for e in np.eye(3)]
        )
        np.testing.assert_allclose(jx, fd_x, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(jg, fd_g, rtol=1e-6, atol=1e-8)
        assert np.count_nonzero(jx - np.diag(np.diag(jx))) == 0  # axes are independent


def test_casadi_file_and_c_code(fitted, tmp_path):
    import casadi as ca

    _, m = fitted
    path = m.save_casadi(tmp_path / "operator.casadi", c_code=True)
    loaded = ca.Function.load(str(path))
    xq, gq = np.array([0.1, -0.2, 0.15]), np.array([0.3, 0.25, 0.05])
    for a, b in zip(loaded(xq, gq), m.to_casadi()(xq, gq), strict=True):
        np.testing.assert_array_equal(np.array(a), np.array(b))
    c_src = (tmp_path / "operator.c").read_text()
    assert "operator" in c_src and "casadi_real" in c_src


def test_json_round_trip_gives_identical_predictions(fitted, tmp_path):
    _, m = fitted
    m.save(tmp_path / "m.json")
    back = SindyOperator.load(tmp_path / "m.json")
    rng = np.random.default_rng(2)
    xs, gs = rng.uniform(-0.4, 0.4, (50, 3)), rng.uniform(-0.4, 0.4, (50, 3))
    for form in ("paper", "propagated"):
        np.testing.assert_array_equal(back.predict(xs, gs, 0.5, form), m.predict(xs, gs, 0.5, form))
        np.testing.assert_array_equal(
            back.logpdf(xs, 0.9 * xs, gs, 0.5, form), m.logpdf(xs, 0.9 * xs, gs, 0.5, form)
        )
    assert back.equations() == m.equations()
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["schema_version"] == 1 and doc["kind"] == "sindy" and doc["units"]["drift"] == "m/s"


def test_corrupt_and_foreign_files_are_rejected(fitted, tmp_path):
    _, m = fitted
    good = m.save(tmp_path / "good.json")
    text = good.read_text()
    cases = {
        "truncated.json": (text[: len(text) // 2], "not valid JSON"),
        "binary.json": ("\x00\x01garbage", "not valid JSON|not a text"),
        "other.json": (json.dumps({"hello": 1}), "not a Psychic operator model"),
        "v2.json": (text.replace('"schema_version": 1', '"schema_version": 2'), "schema_version 2"),
        "nll.json": (text.replace('"kind": "sindy"', '"kind": "nll"'), "holds a 'nll' model"),
        "nodrift.json": (text.replace('"drift":', '"drift_gone":'), "'drift' is missing"),
    }
    for name, (content, match) in cases.items():
        p = tmp_path / name
        p.write_text(content)
        with pytest.raises(ModelFileError, match=match):
            SindyOperator.load(p)
    with pytest.raises(ModelFileError, match="no such model file"):
        SindyOperator.load(tmp_path / "absent.json")


def test_equations_are_readable(fitted):
    _, m = fitted
    eqs = m.equations()
    assert eqs[0].startswith("drift     dx/dt = ") and "g_x" in eqs[0] and "[m/s]" in eqs[0]
    assert any("sigma^2_y" in e for e in eqs) and any("lambda_z" in e for e in eqs)


def test_mixture_jump_terms_are_close_to_truth():
    """600 s (~240 jumps per axis): sigma^2 within 5 %, lambda and sigma_b^2 within 25 %.

    Measured over 3 seeds: sigma^2 0.97-1.02, lambda 0.89-1.17, sigma_b^2 0.86-1.12 of the truth.
    """
    s = simulate_operator("tour", rng=1, duration=600.0, onset_s=0.0, hesitation_rate=0.0)
    m = SindyOperator().fit(s.trajectory, s.truth.goal)
    p = s.truth.params
    x0, g0 = np.zeros((1, 3)), np.zeros((1, 3))
    np.testing.assert_allclose(m.diffusion(x0, g0)[0], p.diffusion, rtol=0.05)
    np.testing.assert_allclose(m.jump_var(x0, g0)[0], p.jump_var, rtol=0.25)
    np.testing.assert_allclose(m.jump_rate(x0, g0)[0], p.total_jump_rate, rtol=0.25)


def test_default_library_fits_stable_drifts_on_short_pick_and_place():
    """Degree 1 never fits a locally repelling drift on 15-30 s two-goal records (degree 2 does)."""
    unstable = {1: 0, 2: 0}
    for seed in range(6):
        s = simulate_operator("two-goal", rng=seed, duration=20.0)
        for degree in (1, 2):
            m = SindyOperator(degree=degree).fit(s.trajectory, s.truth.goal)
            xs = np.linspace(-0.4, 0.4, 9)
            for k, terms in enumerate(m.drift_):
                unstable[degree] += bool(
                    np.any(terms.derivative_x(xs, np.full_like(xs, s.trajectory.goals[0, k])) > 0)
                )
    assert unstable[1] == 0 and unstable[2] > 0, unstable


def test_diverging_model_raises_instead_of_nan():
    """A repelling drift overflows the propagated moments: a SolverError, never NaN."""
    from psychic import SolverError
    from psychic.polynomial import PolynomialTerms

    s = simulate_operator("two-goal", rng=0, duration=20.0)
    m = SindyOperator().fit(s.trajectory, s.truth.goal)
    m.drift_ = [PolynomialTerms([[1, 0]], [400.0], ("x", "g_x"))] * 3  # dx/dt = 400 x
    with pytest.raises(SolverError, match="diverges"):
        m.transition(np.full((1, 3), 0.1), np.zeros((1, 3)), 5.0, "propagated")
    with pytest.raises(SolverError, match="diverges"):
        m.rollout(np.full(3, 0.1), np.zeros(3), n_steps=400, dt=0.05)


def test_bad_input_and_not_fitted(fitted):
    s, m = fitted
    with pytest.raises(NotFittedError):
        SindyOperator().drift(np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(NotFittedError):
        SindyOperator().to_casadi()
    with pytest.raises(PsychicError, match=r"goal_track: expected shape \(2401, 3\)"):
        SindyOperator().fit(s.trajectory, s.truth.goal[:-1])
    with pytest.raises(PsychicError, match="jump_method"):
        SindyOperator(jump_method="em").fit(s.trajectory, s.truth.goal)
    with pytest.raises(PsychicError, match="x: expected 3 columns"):
        m.drift(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(PsychicError, match="tau: expected positive"):
        m.predict(np.zeros(3), np.zeros(3), 0.0)
    t = np.arange(40) * 0.05
    flat = Trajectory(t, np.zeros((40, 1)))
    with pytest.raises(PsychicError, match="never change"):
        SindyOperator().fit(flat, np.zeros((40, 1)))


@pytest.mark.parametrize("degree", [1, 2])
def test_snapshot_vector_and_structure_equal_the_terms_and_follow_a_refit(degree):
    """A snapshot (from_coefficients) forms its parameter vector and CasADi structure once: they
    equal those read off its terms, its coefficients are read-only, and after a refit the model
    reports the refitted terms' again."""
    rng = np.random.default_rng(degree)
    p = 3 if degree == 1 else 6
    powers = np.array([[0, 0], [1, 0], [0, 1], [2, 0], [1, 1], [0, 2]])[:p]
    drift, s2, lam, jv = rng.normal(size=(3, p)), np.abs(rng.normal(size=3)), rng.random(3), rng.random(3)
    snaps = [
        SindyOperator.from_coefficients(
            powers, drift * (1 + i), s2, lam, jv, axes=("x", "y", "z"), degree=degree
        )
        for i in range(2)
    ]
    for i, m in enumerate(snaps):
        terms = [t for _, lists in m._term_lists() for t in lists]
        np.testing.assert_array_equal(m.parameter_vector(), np.concatenate([t.coef for t in terms]))
        np.testing.assert_array_equal(m.parameter_vector()[: 3 * p], (drift * (1 + i)).ravel())
        assert m.casadi_structure() == m._structure()
        with pytest.raises(ValueError, match="read-only"):
            m.drift_[0].coef[0] = 1.0
    assert snaps[0].casadi_structure() is snaps[1].casadi_structure()  # one per library, shared
    v = snaps[0].parameter_vector()
    v[0] = 123.0  # a copy: the snapshot is untouched
    assert snaps[0].parameter_vector()[0] == drift[0, 0]
    s = simulate_operator("tour", rng=0, duration=30.0)
    m = snaps[0].fit(s.trajectory, s.truth.goal)
    np.testing.assert_array_equal(
        m.parameter_vector(), np.concatenate([t.coef for _, lists in m._term_lists() for t in lists])
    )
    assert m.casadi_structure() == m._structure()


def test_snapshot_terms_are_built_on_first_read_and_survive_copies():
    """A snapshot answers parameter_vector and casadi_structure without building its terms;
    reading a term list builds them all (views of the vector); pickled and deep-copied snapshots
    built or not give the same rollouts; a list assigned before the build wins and the memo
    gives way."""
    import copy
    import pickle

    powers = np.array([[0, 0], [1, 0], [0, 1]])
    drift = np.array([[0.1, -2.0, 2.0], [0.0, -1.5, 1.5], [0.05, -3.0, 3.0]])
    s2, lam, jv = np.full(3, 1e-4), np.array([0.2, 0.0, 0.1]), np.full(3, 4e-4)
    make = lambda: SindyOperator.from_coefficients(powers, drift, s2, lam, jv, axes=("x", "y", "z"), degree=1)  # noqa: E731
    make()  # the first snapshot of a library forms the structure (from its terms)
    m = make()
    assert "drift_" not in vars(m)
    v = m.parameter_vector()
    assert m.casadi_structure() == make()._structure() and "drift_" not in vars(m)
    x0, g = np.array([0.0, 0.1, 0.2]), np.array([0.3, -0.1, 0.1])
    want = make().rollout(x0, g, 20, 0.05)
    for other in (pickle.loads(pickle.dumps(m)), copy.deepcopy(m), m):
        got = other.rollout(x0, g, 20, 0.05)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    assert "drift_" in vars(m) and np.shares_memory(m.drift_[0].coef, m._snapshot.flat)
    np.testing.assert_array_equal(m.parameter_vector(), v)
    early = make()
    early.drift_ = [t for t in make().drift_]  # assigned before the build: the memo gives way
    early.drift_[0] = type(early.drift_[0])(powers, [9.0, 0.0, 0.0], ("x", "g_x"))
    assert early.parameter_vector()[0] == 9.0 and early.drift_[0].coef[0] == 9.0
    with pytest.raises(AttributeError, match="no attribute 'nothing_'"):
        make().nothing_  # noqa: B018
