"""NLLOperator (the NLL baseline: eq 3 per goal by maximum likelihood, EM over goals) against ground truth.

Tolerances were set from the spread of the estimator over seeds (10 seeds for the eq 3 paths, 8 for
the tour), with a margin; the figures measured are quoted in each docstring.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from psychic import (
    InsufficientDataError,
    ModelFileError,
    NotFittedError,
    PsychicError,
    Trajectory,
    ValidationError,
    default_goals,
)
from psychic.linear import LinearOperator
from psychic.nll import NLLOperator

GOALS = default_goals(3)
# Per-goal (rows) and per-axis (columns) parameters of the eq 3 law, all different, jump means non-zero.
LAW = {
    "theta": np.array([[1.5, 2.0, 2.5], [3.0, 1.0, 2.0], [2.0, 2.5, 1.5]]),  # 1/s
    "diffusion": np.array([[4e-4, 2e-4, 3e-4], [3e-4, 5e-4, 2e-4], [2e-4, 3e-4, 4e-4]]),  # m²/s
    "jump_rate": np.array([[1.0, 0.6, 0.8], [0.8, 1.2, 0.6], [0.6, 0.8, 1.0]]),  # 1/s
    "jump_var": np.array([[6e-4, 9e-4, 4e-4], [4e-4, 6e-4, 9e-4], [9e-4, 4e-4, 6e-4]]),  # m²
    "jump_mean": np.array([[0.02, -0.015, 0.01], [-0.02, 0.015, -0.01], [0.01, 0.02, -0.015]]),  # m
}
DT = 0.05


def law_path(seed: int, duration: float, hold: float = 3.0) -> tuple[Trajectory, np.ndarray]:
    """A path drawn step by step from eq 3 itself (``LinearOperator.sample``, paper form).

    The intended goal switches every ``hold`` seconds to one of the other two goals at random.
    Returns the trajectory and the goal index of every step (T-1,).
    """
    rng = np.random.default_rng(seed)
    law = LinearOperator(LAW, goals=GOALS)
    n, per = round(duration / DT), round(hold / DT)
    seq: list[int] = []
    k = int(rng.integers(3))
    while len(seq) < n:
        seq += [k] * per
        k = int(rng.choice([j for j in range(3) if j != k]))
    goal_index = np.array(seq[:n])
    x = np.empty((n + 1, 3))
    x[0] = (0.0, 0.0, 0.25)
    for i in range(n):
        x[i + 1] = law.sample(x[i], GOALS[goal_index[i]], DT, rng=rng)[0]
    return Trajectory(np.arange(n + 1) * DT, x, goals=GOALS), goal_index


def rel_err(est, true):
    return np.abs(np.asarray(est) / np.asarray(true) - 1.0)


def mean_logpdf(model, traj: Trajectory, goal_index: np.ndarray) -> float:
    """Mean per-step log density (nats) of ``traj`` under ``model`` given the true goal of each step."""
    x = traj.x
    return float(model.logpdf(x[1:], x[:-1], GOALS[goal_index], traj.dt).mean())


@pytest.fixture(scope="module")
def law_fit():
    traj, goal_index = law_path(100, 1200.0)  # 24 000 steps, ~300 jumps per goal and axis
    return traj, goal_index, NLLOperator().fit(traj)


@pytest.fixture(scope="module")
def tour_fit(sim):
    s = sim("tour", 0, duration=1200.0, onset_s=0.0, hesitation_rate=0.0)
    return s, NLLOperator().fit(s.trajectory)


@pytest.fixture(scope="module")
def small_fit(sim):
    s = sim("tour", 3, duration=30.0, onset_s=0.0, hesitation_rate=0.0)
    return s, NLLOperator().fit(s.trajectory)


# ------------------------------------------------------------------ recovery
@pytest.mark.slow
def test_recovers_all_five_parameters_of_eq3(law_fit):
    """1200 s drawn from eq 3 with per-goal parameters and non-zero jump means, 3 goals.

    Every goal and axis (9 blocks): theta within 6 % (10 seeds: max 3.1 %), sigma² within 7 %
    (4.1 %), lambda within 35 % (26 %), sigma_b² within 40 % (30 %), mu_b within 8 mm (5.4 mm;
    |mu_b| = 10-20 mm, so every sign is right). Pooled over the 9 blocks (geometric mean of the
    ratios), no bias beyond: theta 1.5 % (max 0.4 %), sigma² 2.5 % (1.1 %), lambda 8 % (3.5 %),
    sigma_b² 15 % (10.8 %).
    """
    _, _, m = law_fit
    p = m.params_
    assert set(p) == {"theta", "diffusion", "jump_rate", "jump_var", "jump_mean"}
    assert all(v.shape == (3, 3) for v in p.values())
    assert np.array_equal(m.goals_, GOALS)
    assert rel_err(p["theta"], LAW["theta"]).max() < 0.06
    assert rel_err(p["diffusion"], LAW["diffusion"]).max() < 0.07
    assert rel_err(p["jump_rate"], LAW["jump_rate"]).max() < 0.35
    assert rel_err(p["jump_var"], LAW["jump_var"]).max() < 0.40
    assert np.abs(p["jump_mean"] - LAW["jump_mean"]).max() < 0.008
    assert np.array_equal(np.sign(p["jump_mean"]), np.sign(LAW["jump_mean"]))
    for name, tol in (("theta", 0.015), ("diffusion", 0.025), ("jump_rate", 0.08), ("jump_var", 0.15)):
        pooled = np.exp(np.log(p[name] / LAW[name]).mean())
        assert abs(pooled - 1.0) < tol, (name, pooled)
    assert m.converged_ and 1 <= m.n_iter_ < 40


@pytest.mark.slow
def test_goal_posteriors_on_eq3_paths(law_fit):
    """Per-step classification: >= 99.5 % of steps (10 seeds: min 99.78 %); the weights are the
    share of steps each goal drives within 0.003 (max 0.0008); posteriors are distributions."""
    _, goal_index, m = law_fit
    assert m.posterior_.shape == (goal_index.shape[0], 3)
    np.testing.assert_allclose(m.posterior_.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.array_equal(m.goal_index_, m.posterior_.argmax(axis=1))
    assert (m.goal_index_ == goal_index).mean() > 0.995
    share = np.bincount(goal_index, minlength=3) / goal_index.shape[0]
    assert np.abs(m.weights_ - share).max() < 0.003
    assert m.weights_.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.slow
def test_loglik_is_the_protocol_logpdf_mixture(law_fit):
    """``loglik_`` and ``posterior_`` are eq 3 through the public ``logpdf`` (paper form), mixed
    by ``weights_``: agreement to 1e-9 relative (the same density code, another route)."""
    traj, _, m = law_fit
    x, dt = traj.x, traj.dt
    per_goal = np.column_stack([m.logpdf(x[1:], x[:-1], GOALS[k], dt) for k in range(3)])
    joint = per_goal + np.log(m.weights_)
    total = np.logaddexp.reduce(joint, axis=1)
    assert m.loglik_ == pytest.approx(total.sum(), rel=1e-9)
    np.testing.assert_allclose(m.posterior_, np.exp(joint - total[:, None]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.goal_posterior(traj), m.posterior_, rtol=0, atol=1e-12)
    assert m.score(traj) == pytest.approx(m.loglik_ / (traj.n_samples - 1), rel=1e-12)


def test_recovery_on_the_tour_simulator(tour_fit):
    """``simulate_operator("tour")`` 1200 s, abrupt switches (onset 0), no hesitations: the drift is
    exactly theta (g - x) toward the intended goal and mu_b = 0.

    Every goal and axis: theta within 6 % (8 seeds: max 3.7 %), sigma² within 7 % (4.9 %),
    lambda within 35 % (27 %), sigma_b² within 70 % (54 %), |mu_b| < 12 mm (9 mm; sigma_b = 30 mm).
    Pooled (geometric mean over the 9 blocks): theta 1 % (0.7 %), sigma² 1.5 % (0.9 %), lambda
    12 % (7.4 %), sigma_b² 18 % (12.9 %). The jump law is looser than on eq 3 paths because the
    simulator's synchronous jumps (0.1/s on all axes at once) break eq 3's independent axes: one is
    sometimes better explained as another goal's drift, which biases lambda down (-5 %) and
    sigma_b² up (+10 %) pooled.
    """
    s, m = tour_fit
    p, est = s.truth.params, m.params_
    for name, key, tol, pooled_tol in (
        ("theta", "theta", 0.06, 0.01),
        ("diffusion", "diffusion", 0.07, 0.015),
        ("jump_rate", "total_jump_rate", 0.35, 0.12),
        ("jump_var", "jump_var", 0.70, 0.18),
    ):
        assert rel_err(est[name], getattr(p, key)).max() < tol, name
        assert abs(np.exp(np.log(est[name] / getattr(p, key)).mean()) - 1.0) < pooled_tol, name
    assert np.abs(est["jump_mean"]).max() < 0.012


def test_goal_classification_while_moving(tour_fit, sim):
    """Steps where the hand is moving: not dwelling (``truth.dwelling``) and more than 5 cm from the
    intended goal (so past the 3 cm reach tolerance). ``goal_index_`` matches
    ``truth.goal_index[:-1]`` on >= 99 % of them (8 seeds of 1200 s: min 99.70 %) and on
    >= 99 % of all steps; on 30 s records >= 97 % (10 seeds: min 98.1 % moving, 99.0 % all)."""
    short = sim("tour", 3, duration=30.0, onset_s=0.0, hesitation_rate=0.0)
    for (s, m), floor in ((tour_fit, 0.99), ((short, NLLOperator().fit(short.trajectory)), 0.97)):
        truth = s.truth.goal_index[:-1]
        x = s.trajectory.x[:-1]
        moving = ~s.truth.dwelling[:-1] & (np.linalg.norm(x - s.truth.goal[:-1], axis=1) > 0.05)
        assert moving.mean() > 0.3
        assert (m.goal_index_[moving] == truth[moving]).mean() >= floor
        assert (m.goal_index_ == truth).mean() >= floor


def test_no_jumps_gives_lambda_exactly_zero():
    """Pure diffusion (lambda = 0): the likelihood-ratio test removes the jump law on every goal and
    axis (lambda = sigma_b² = mu_b = 0 exactly; 8 seeds: all 72 blocks) and theta, sigma² are
    within 12 % / 11 % on 300 s, ~100 s per goal (8 seeds: max 8.8 % / 7.8 %)."""
    rng = np.random.default_rng(7)
    law = LinearOperator({"theta": LAW["theta"], "diffusion": LAW["diffusion"]}, goals=GOALS)
    n = 6000
    seq = np.repeat(rng.integers(0, 3, n // 60 + 1), 60)[:n]
    x = np.empty((n + 1, 3))
    x[0] = 0.0
    for i in range(n):
        x[i + 1] = law.sample(x[i], GOALS[seq[i]], DT, rng=rng)[0]
    m = NLLOperator().fit(Trajectory(np.arange(n + 1) * DT, x, goals=GOALS))
    for name in ("jump_rate", "jump_var", "jump_mean"):
        assert np.all(m.params_[name] == 0.0), name
    assert rel_err(m.params_["theta"], LAW["theta"]).max() < 0.12
    assert rel_err(m.params_["diffusion"], LAW["diffusion"]).max() < 0.11
    assert np.all(np.isfinite(m.logpdf(x[1:], x[:-1], GOALS[seq], DT)))


def test_irregular_sampling(sim):
    """Jittered sampling intervals (±50 %): each step uses its own dt; theta within 8 % and sigma²
    within 13 % on 300 s (8 seeds: max 5.4 % / 9.4 %)."""
    s = sim("tour", 5, duration=300.0, onset_s=0.0, hesitation_rate=0.0, jitter=0.5)
    assert np.ptp(s.trajectory.dt) > 0.04
    m = NLLOperator().fit(s.trajectory)
    assert rel_err(m.params_["theta"], s.truth.params.theta).max() < 0.08
    assert rel_err(m.params_["diffusion"], s.truth.params.diffusion).max() < 0.13


# ------------------------------------------------------------------ the MLE is an MLE
def test_likelihood_gradient_matches_finite_differences():
    """The analytic score of eq 3 in the unconstrained parameters (theta, log sigma², log lambda,
    mu_b / scale, log sigma_b²) that the M-step's L-BFGS-B uses: central differences agree to
    1e-6 relative; and the per-step log density is ``log_mixture`` (1e-10)."""
    from psychic.density import log_mixture
    from psychic.nll_likelihood import step_scores

    rng = np.random.default_rng(3)
    m, d = 400, 3
    dt = rng.uniform(0.03, 0.07, (m, 1))
    h = rng.normal(0, 0.01, (m, d))
    y = (
        2.0 * h
        + rng.normal(0, 0.005, (m, d))
        + (rng.uniform(size=(m, d)) < 0.05) * rng.normal(0.01, 0.03, (m, d))
    )
    scale = np.array([0.02, 0.03, 0.025])
    u = np.array(
        [
            [2.0, 1.5, 2.5],
            np.log([3e-4, 4e-4, 2e-4]),
            np.log([0.8, 1.5, 0.4]),
            [0.5, -0.3, 0.1],
            np.log([6e-4, 9e-4, 4e-4]),
        ]
    )
    ll, g = step_scores(y, h, dt, u, scale)
    theta, s2, lam, mu_b, sb2 = u[0], np.exp(u[1]), np.exp(u[2]), u[3] * scale, np.exp(u[4])
    ref = log_mixture(y, theta * h, s2 * dt, lam * dt, mu_b, sb2)
    np.testing.assert_allclose(ll, ref, rtol=1e-10, atol=1e-10)
    total = g.sum(axis=1)
    for p in range(5):
        for a in range(d):
            eps = 1e-6
            up, um = u.copy(), u.copy()
            up[p, a] += eps
            um[p, a] -= eps
            fd = (step_scores(y, h, dt, up, scale)[0].sum() - step_scores(y, h, dt, um, scale)[0].sum()) / (
                2 * eps
            )
            assert total[p, a] == pytest.approx(fd, rel=1e-6, abs=1e-6), (p, a)


@pytest.mark.slow
def test_held_out_likelihood_beats_perturbed_parameters(law_fit):
    """On a fresh 300 s path of the same law (true goals given), the fitted model's mean log density
    per step is within 0.003 nats of the true law's (10 seeds: 0.0005 to 0.0016 below, the expected
    optimism of 45 fitted parameters, ~45 / (2 x 24 000)) and higher than with any parameter family
    perturbed: theta x1.2, sigma² x1.5, lambda x2, sigma_b² x2, mu_b + sigma_b (10 seeds: margins
    at least 0.35, 0.080, 0.019, 0.0068, 0.036 nats per step; asserted > 0.003)."""
    _, _, m = law_fit
    held, held_index = law_path(500, 300.0)
    fitted = mean_logpdf(m, held, held_index)
    assert fitted > mean_logpdf(LinearOperator(LAW, goals=GOALS), held, held_index) - 0.003
    perturb = {
        "theta": lambda p: p["theta"] * 1.2,
        "diffusion": lambda p: p["diffusion"] * 1.5,
        "jump_rate": lambda p: p["jump_rate"] * 2.0,
        "jump_var": lambda p: p["jump_var"] * 2.0,
        "jump_mean": lambda p: p["jump_mean"] + np.sqrt(p["jump_var"]),
    }
    for name, change in perturb.items():
        params = {**m.params_, name: change(m.params_)}
        worse = mean_logpdf(LinearOperator(params, goals=GOALS), held, held_index)
        assert fitted - worse > 0.003, name


# ------------------------------------------------------------------ protocol and persistence
def test_protocol_terms_follow_the_nearest_goal(small_fit):
    """drift = theta_k (g - x), diffusion/jump terms of goal k, for g at (or near) known goal k."""
    s, m = small_fit
    x = s.trajectory.x[:50]
    for k in range(3):
        g = np.broadcast_to(GOALS[k] + 1e-4, x.shape)
        np.testing.assert_allclose(m.drift(x, g), m.params_["theta"][k] * (g - x), rtol=1e-14, atol=0)
        for fn, name in (
            (m.diffusion, "diffusion"),
            (m.jump_rate, "jump_rate"),
            (m.jump_var, "jump_var"),
            (m.jump_mean, "jump_mean"),
        ):
            np.testing.assert_array_equal(fn(x, g), np.broadcast_to(m.params_[name][k], x.shape))
    r = m.rollout(x[0], GOALS[1], 20, DT)
    assert r.mean.shape == (21, 3) and np.all(np.isfinite(r.var)) and np.all(np.diff(r.var, axis=0) > 0)
    assert len(m.equations()) == 9 and all("dW" in line for line in m.equations())
    lin = m.to_linear()
    np.testing.assert_array_equal(lin.predict(x, GOALS[0], 0.2), m.predict(x, GOALS[0], 0.2))


def test_json_round_trip_is_exact(small_fit, tmp_path):
    """Saved and loaded: identical parameters, weights, predictions (MAP), logpdf in both forms and
    rollouts (to 1e-12; JSON floats round-trip exactly)."""
    s, m = small_fit
    path = m.save(tmp_path / "nll.json")
    doc = json.loads(path.read_text())
    assert doc["kind"] == "nll" and doc["schema_version"] == 1
    back = NLLOperator.load(path)
    assert back.get_params() == m.get_params()
    for name in m.params_:
        np.testing.assert_array_equal(back.params_[name], m.params_[name])
    np.testing.assert_array_equal(back.weights_, m.weights_)
    assert back.loglik_ == m.loglik_ and back.n_iter_ == m.n_iter_
    x = s.trajectory.x
    g = GOALS[s.truth.goal_index[:-1]]
    for form in ("paper", "propagated"):
        np.testing.assert_allclose(
            back.logpdf(x[1:], x[:-1], g, 0.3, form),
            m.logpdf(x[1:], x[:-1], g, 0.3, form),
            rtol=0,
            atol=1e-12,
        )
        np.testing.assert_allclose(
            back.predict(x, GOALS[2], 0.5, form), m.predict(x, GOALS[2], 0.5, form), atol=1e-12
        )
    np.testing.assert_allclose(
        back.rollout(x[0], GOALS[0], 10, DT).var, m.rollout(x[0], GOALS[0], 10, DT).var
    )
    np.testing.assert_allclose(back.goal_posterior(s.trajectory), m.posterior_, rtol=0, atol=1e-12)
    assert back.equations() == m.equations()


@pytest.mark.parametrize(
    "corrupt, match",
    [
        (lambda text: text[: len(text) // 2], "not valid JSON"),
        (lambda text: "\x00\x01 not json", "not valid JSON"),
        (lambda text: text.replace('"schema_version": 1', '"schema_version": 99'), "schema_version 99"),
        (lambda text: text.replace('"kind": "nll"', '"kind": "linear"'), "'linear' model"),
        (lambda text: text.replace('"jump_var"', '"sigma_b2_gone"'), "jump_var"),
        (lambda text: text.replace('"weights": [', '"weights": [2.0, '), "weights"),
        (lambda text: text.replace('"max_iter": 100', '"max_iter": -1'), "max_iter"),
    ],
    ids=["truncated", "not-json", "wrong-version", "wrong-kind", "missing-field", "bad-weights", "bad-hyper"],
)
def test_corrupt_model_files_are_refused(small_fit, tmp_path, corrupt, match):
    _, m = small_fit
    path = m.save(tmp_path / "nll.json")
    path.write_text(corrupt(path.read_text()))
    with pytest.raises(ModelFileError, match=match):
        NLLOperator.load(path)


def test_other_model_kinds_and_missing_files(small_fit, tmp_path):
    _, m = small_fit
    with pytest.raises(ModelFileError, match="expected one of linear"):
        LinearOperator.load(m.save(tmp_path / "nll.json"))
    with pytest.raises(ModelFileError, match="expected one of nll"):
        NLLOperator.load(LinearOperator(LAW, goals=GOALS).save(tmp_path / "linear.json"))
    with pytest.raises(ModelFileError, match="no such model file"):
        NLLOperator.load(tmp_path / "absent.json")


# ------------------------------------------------------------------ contract and bad input
def test_not_fitted_before_fit(tmp_path):
    m = NLLOperator()
    x = np.zeros((2, 3))
    calls = [
        lambda: m.drift(x, x),
        lambda: m.jump_rate(x, x),
        lambda: m.logpdf(x, x, x, 0.1),
        lambda: m.predict(x, x, 0.1),
        lambda: m.rollout(x[0], x[0], 5, 0.1),
        lambda: m.equations(),
        lambda: m.save(tmp_path / "m.json"),
        lambda: m.to_linear(),
        lambda: m.goal_posterior(Trajectory(np.arange(3.0), np.zeros((3, 3)))),
    ]
    for call in calls:
        with pytest.raises(NotFittedError, match="not fitted"):
            call()
    assert not (tmp_path / "m.json").exists()


def test_init_stores_parameters_only_and_fit_returns_self(small_fit):
    s, _ = small_fit
    m = NLLOperator(max_iter=3)
    assert vars(m) == {**NLLOperator().get_params(), "max_iter": 3}
    assert m.fit(s.trajectory) is m and m.n_iter_ <= 3
    assert m.clone().get_params() == m.get_params() and not hasattr(m.clone(), "params_")


def _traj(n: int = 200, d: int = 3, goals=None) -> Trajectory:
    rng = np.random.default_rng(0)
    return Trajectory(np.arange(n) * DT, np.cumsum(rng.normal(0, 0.005, (n, d)), axis=0), goals=goals)


@pytest.mark.parametrize(
    "make, match, kind",
    [
        (
            lambda: NLLOperator().fit(np.zeros((50, 3))),
            "traj: expected a psychic.Trajectory",
            ValidationError,
        ),
        (lambda: NLLOperator().fit(_traj()), "traj: NLLOperator needs the known goals", ValidationError),
        (
            lambda: NLLOperator().fit(_traj(goals=GOALS[:, :2])),
            r"goals: expected shape \(K, 3\)",
            ValidationError,
        ),
        (
            lambda: NLLOperator().fit(_traj(goals=np.empty((0, 3)))),
            "traj: NLLOperator needs the known goals",
            ValidationError,
        ),
        (
            lambda: NLLOperator().fit(_traj(goals=GOALS[[0, 1, 0]])),
            "goals: rows 0 and 2 coincide",
            ValidationError,
        ),
        (
            lambda: NLLOperator().fit(_traj(goals=[[np.nan, 0, 0]])),
            "goals: contains 1 non-finite",
            ValidationError,
        ),
        (
            lambda: NLLOperator().fit(_traj(goals=np.zeros((2, 2, 3)))),
            "goals: expected a 1-D or 2-D",
            ValidationError,
        ),
        (
            lambda: NLLOperator().fit(_traj(5, goals=GOALS[:1])),
            "traj: needs at least 10 samples",
            InsufficientDataError,
        ),
        (
            lambda: NLLOperator().fit(_traj(12, goals=GOALS)),
            "cannot fit five parameters",
            InsufficientDataError,
        ),
        (
            lambda: NLLOperator(max_iter=0).fit(_traj(goals=GOALS)),
            "max_iter: expected an integer >= 1",
            ValidationError,
        ),
        (
            lambda: NLLOperator(tol=-1.0).fit(_traj(goals=GOALS)),
            "tol: expected a finite positive",
            ValidationError,
        ),
        (
            lambda: NLLOperator(max_jump_prob=1.0).fit(_traj(goals=GOALS)),
            r"max_jump_prob: .*\(0, 1\)",
            ValidationError,
        ),
    ],
)
def test_bad_input_names_the_argument(make, match, kind):
    with pytest.raises(kind, match=match) as info:
        make()
    assert isinstance(info.value, PsychicError) and isinstance(info.value, ValueError)


def test_wrong_shapes_after_fit(small_fit):
    _, m = small_fit
    with pytest.raises(ValidationError, match="x_s: expected 3 columns"):
        m.predict(np.zeros((4, 2)), GOALS[0], 0.1)
    with pytest.raises(ValidationError, match="traj: expected 3 axes"):
        m.goal_posterior(_traj(d=2))


def test_degenerate_records_stay_finite():
    """A constant record (zero increments) and a goal never visited: finite parameters, no NaN,
    no warnings (RuntimeWarnings are errors here), lambda = 0 where there are no jumps."""
    const = Trajectory(np.arange(40) * DT, np.tile([0.1, 0.2, 0.3], (40, 1)))
    m = NLLOperator().fit(const.with_goals(GOALS))
    assert all(np.all(np.isfinite(v)) for v in m.params_.values())
    assert np.all(m.params_["jump_rate"] == 0.0) and np.all(m.params_["diffusion"] >= m.diffusion_floor)
    assert np.isfinite(m.loglik_) and np.all(np.isfinite(m.posterior_))
    far = np.vstack([GOALS, [[5.0, 5.0, 5.0]]])  # never the target
    t = law_path(1, 30.0)[0]
    m2 = NLLOperator().fit(t.with_goals(far))
    assert m2.weights_[3] < 1e-6 and all(np.all(np.isfinite(v)) for v in m2.params_.values())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(10, 80),
    d=st.integers(1, 3),
    k=st.integers(1, 3),
    seed=st.integers(0, 2**16),
    kind=st.sampled_from(["walk", "jumps", "quantised", "still", "irregular"]),
)
def test_any_finite_record_fits_or_raises(n, d, k, seed, kind):
    """Random short records (random walks, big jumps, quantised to 1 mm, partly constant,
    irregular time stamps): a fit either raises a PsychicError or gives finite parameters in
    range, finite posteriors summing to 1, and a finite log-likelihood."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.1, n)) if kind == "irregular" else np.arange(n) * DT
    steps = rng.normal(0, 0.004, (n, d))
    if kind == "jumps":
        steps += (rng.uniform(size=(n, d)) < 0.1) * rng.normal(0, 0.05, (n, d))
    if kind == "still":
        steps[: n // 2] = 0.0
    x = np.cumsum(steps, axis=0)
    if kind == "quantised":
        x = np.round(x, 3)
    goals = rng.uniform(-0.3, 0.3, (k, d))
    try:
        m = NLLOperator().fit(Trajectory(t, x, goals=goals))
    except PsychicError:
        return
    for name, v in m.params_.items():
        assert np.all(np.isfinite(v)), name
    assert np.all(m.params_["diffusion"] > 0) and np.all(m.params_["jump_rate"] >= 0)
    assert np.all(m.params_["jump_var"] >= 0) and np.all(
        (m.params_["jump_rate"] > 0) <= (m.params_["jump_var"] > 0)
    )
    assert np.isfinite(m.loglik_)
    np.testing.assert_allclose(m.posterior_.sum(axis=1), 1.0, atol=1e-12)


# ------------------------------------------------------------------ speed
def test_short_record_fits_fast(sim):
    """15 s at 20 Hz, 3 axes, 3 goals: 10 seeds, median 0.09 s, max 0.20 s per fit; asserted < 2 s."""
    s = sim("tour", 11, duration=15.0, onset_s=0.0, hesitation_rate=0.0)
    t0 = time.perf_counter()
    NLLOperator().fit(s.trajectory)
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.slow
def test_long_record_fits_within_a_minute(sim):
    """2000 s (40 000 samples), 3 goals: measured ~6 s; asserted < 60 s."""
    s = sim("tour", 12, duration=2000.0, onset_s=0.0, hesitation_rate=0.0)
    t0 = time.perf_counter()
    m = NLLOperator().fit(s.trajectory)
    assert time.perf_counter() - t0 < 60.0
    assert rel_err(m.params_["theta"], s.truth.params.theta).max() < 0.05


@pytest.mark.slow
def test_fit_on_a_goal_track_uses_the_given_assignments(law_fit):
    """``fit(traj, goal_track)``: each step belongs to the known goal nearest its track row, no EM.

    With the true goal of every step as the track, the per-goal parameters recover the law as
    well as the EM does (same tolerances as the EM recovery test), the mixing weights are the
    goals' shares of the steps, and the fit's assignments are the track's."""
    traj, goal_index, em = law_fit
    track = np.vstack([GOALS[goal_index], GOALS[goal_index[-1]]])
    m = NLLOperator().fit(traj, track)
    p = m.params_
    assert rel_err(p["theta"], LAW["theta"]).max() < 0.06
    assert rel_err(p["diffusion"], LAW["diffusion"]).max() < 0.07
    assert rel_err(p["jump_rate"], LAW["jump_rate"]).max() < 0.35
    assert np.abs(p["jump_mean"] - LAW["jump_mean"]).max() < 0.008
    np.testing.assert_allclose(m.weights_, np.bincount(goal_index, minlength=3) / goal_index.size, atol=1e-12)
    assert np.array_equal(m.goal_index_, goal_index)
    # the EM, which does not see the track, lands close to the conditioned fit
    assert np.abs(em.params_["theta"] - p["theta"]).max() < 0.05 * np.abs(p["theta"]).max()
    with pytest.raises(ValidationError, match=r"goal_track: expected shape \(24001, 3\)"):
        NLLOperator().fit(traj, track[:-1])
