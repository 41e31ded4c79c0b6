"""psychic._ssr: SSR from the normal equations reproduces pysindy's SSR; streaming sums are exact.

Measured (pysindy 2.1.0, scikit-learn 1.9.1, scipy 1.17.1, numpy 2.4.6), max |ours − pysindy| on
the coefficients:
- psychic's drift fits ("tour", degree 2, seeds 0–5, 60 s and 240 s, prefixes 100/300/1000/all,
  both criteria, normalize_columns True/False): 9e-14 with the QR factor, 4e-12 from the Gram
  matrix alone. Degree 3: 1.1e-11 with the factor, 1.0e-7 (relative 2.4e-10) Gram-only: the
  Gram-only unbias step is a normal-equations solve, accurate to ε cond(X_S)² only, where pysindy's
  lstsq is accurate to ε cond(X_S) (cond(X_S) = 1.6e3 at 100 samples of x³).
- "two-goal" (two goal values, so g² is collinear with 1 and g): 1e-13 (degree 2), 2.5e-10
  (degree 3) with the factor.
- random sparse degree-3 models (60 seeds, alpha 1e-6 … 1, both normalisations and criteria):
  relative 5e-14, identical sparsity, except "model_residual" without normalisation on a
  rank-deficient library, where pysindy itself breaks an exact tie by rounding (see the tie test).
"""

import warnings

import numpy as np
import pytest

from psychic import simulate_operator
from psychic._ssr import NormalEquations, polynomial_features, polynomial_powers, ssr_normal

ps = pytest.importorskip("pysindy")


def _pysindy_sindy(x, u, y, t, degree, **ssr):
    """Exactly psychic.sindy._fit_sindy's call."""
    kw = {"alpha": 1e-6, "criteria": "coefficient_value", "normalize_columns": True, **ssr}
    model = ps.SINDy(optimizer=ps.SSR(**kw), feature_library=ps.PolynomialLibrary(degree=degree))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(x.reshape(-1, 1), t=t, x_dot=y.reshape(-1, 1), u=u.reshape(-1, 1))
    return np.asarray(model.coefficients())[0], np.asarray(model.feature_library.powers_)


def _pysindy_ssr(theta, y, **ssr):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ps.SSR(**ssr).fit(theta, y).coef_[0]


def _assert_same(ours, ref, atol):
    np.testing.assert_array_equal(ours != 0, ref != 0)
    assert np.max(np.abs(ours - ref)) <= atol, np.max(np.abs(ours - ref))


def _axis_data(scenario, seed, duration, k):
    s = simulate_operator(scenario, rng=seed, duration=duration, onset_s=0.0, hesitation_rate=0.0)
    traj = s.trajectory
    return traj.x[:-1, k], s.truth.goal[:-1, k], traj.increments[:, k] / traj.dt, traj.t[:-1]


# --------------------------------------------------------------------------- library
@pytest.mark.parametrize("degree", [1, 2, 3])
def test_powers_and_features_are_pysindys(degree):
    rng = np.random.default_rng(degree)
    x, u = rng.normal(size=50), rng.normal(size=50)
    lib = ps.PolynomialLibrary(degree=degree, include_bias=True)
    theta = np.asarray(lib.fit_transform(np.column_stack([x, u])))
    np.testing.assert_array_equal(polynomial_powers(degree), lib.powers_)
    np.testing.assert_array_equal(polynomial_features(x, u, lib.powers_), theta)  # bit for bit
    assert polynomial_features(0.5, 2.0, polynomial_powers(2)).tolist() == [[1, 0.5, 2, 0.25, 1, 4]]


def test_polynomial_powers_rejects_bad_degree():
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="degree"):
            polynomial_powers(bad)


# --------------------------------------------------------------------------- sums
def test_streaming_sums_equal_batch():
    rng = np.random.default_rng(0)
    theta = polynomial_features(
        rng.normal(size=3000), rng.choice([-0.3, 0.1, 0.25], 3000), polynomial_powers(3)
    )
    y = theta @ rng.normal(size=10) + rng.normal(size=3000)
    ne = NormalEquations(10)
    for row, target in zip(theta, y, strict=True):
        ne.update(row, target)
    gram = theta.T @ theta
    assert ne.n == 3000
    assert np.max(np.abs(ne.gram - gram)) <= 1e-12 * np.max(np.abs(gram))  # measured 3e-16
    assert np.max(np.abs(ne.rhs - theta.T @ y)) <= 1e-12 * np.max(np.abs(theta.T @ y))
    assert abs(ne.yy - y @ y) <= 1e-12 * (y @ y)
    aug = np.column_stack([theta, y])
    r = ne.factor
    np.testing.assert_array_equal(np.tril(r, -1), 0.0)
    assert np.max(np.abs(r.T @ r - aug.T @ aug)) <= 1e-12 * np.max(np.abs(aug.T @ aug))
    block = NormalEquations(10)
    block.update_many(theta[:1234], y[:1234])
    block.update_many(theta[1234:], y[1234:])
    assert np.max(np.abs(block.gram - ne.gram)) <= 1e-12 * np.max(np.abs(gram))
    assert np.max(np.abs(block.factor.T @ block.factor - r.T @ r)) <= 1e-12 * np.max(np.abs(aug.T @ aug))
    np.testing.assert_allclose(block.coefficients(), ne.coefficients(), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- psychic's use
@pytest.mark.parametrize(
    ("scenario", "seed", "duration"),
    [pytest.param("tour", 0, 240.0, marks=pytest.mark.slow), ("tour", 1, 60.0), ("two-goal", 2, 60.0)],
)
def test_streaming_matches_pysindy_on_drift_fits(scenario, seed, duration):
    """Checkpoints 100, 300, 1000, all; psychic's call; both criteria and normalisations."""
    worst = {}
    for k in range(3):
        x, u, y, t = _axis_data(scenario, seed, duration, k)
        for degree in (2, 3):
            powers = polynomial_powers(degree)
            theta = polynomial_features(x, u, powers)
            streams = {True: NormalEquations(len(powers)), False: NormalEquations(len(powers), factor=False)}
            done = 0
            for n in (100, 300, 1000, len(x)):
                for i in range(done, n):
                    for ne in streams.values():
                        ne.update(theta[i], y[i])
                done = n
                for crit in ("coefficient_value", "model_residual"):
                    for norm in (True, False):
                        ref, lib_powers = _pysindy_sindy(
                            x[:n], u[:n], y[:n], t[:n], degree, criteria=crit, normalize_columns=norm
                        )
                        np.testing.assert_array_equal(lib_powers, powers)
                        for fac, ne in streams.items():
                            c = ne.coefficients(criteria=crit, normalize_columns=norm)
                            np.testing.assert_array_equal(c != 0, ref != 0)
                            key = (degree, fac)
                            worst[key] = max(
                                worst.get(key, 0.0), np.max(np.abs(c - ref) / np.max(np.abs(ref)))
                            )
                            if fac or degree == 2:
                                _assert_same(c, ref, 1e-8)
    # relative to max |coef|; measured 2e-14 / 5e-13 (degree 2), 2e-13 / 2.4e-10 (degree 3)
    assert worst[(2, True)] < 1e-12 and worst[(3, True)] < 1e-11
    assert worst[(2, False)] < 1e-10 and worst[(3, False)] < 1e-8


def test_drift_fit_from_batch_gram():
    """ssr_normal on BLAS sums (no factor) reproduces psychic's default fit too."""
    x, u, y, t = _axis_data("tour", 3, 240.0, 1)
    theta = polynomial_features(x, u, polynomial_powers(2))
    ref, _ = _pysindy_sindy(x, u, y, t, 2)
    c = ssr_normal(theta.T @ theta, theta.T @ y, y @ y, len(y))
    _assert_same(c, ref, 1e-8)
    assert np.count_nonzero(ref) == 2  # the drift theta (g - x): elimination down to x and g


# --------------------------------------------------------------------------- random sparse models
def _sparse_problem(seed, discrete_u):
    rng = np.random.default_rng(seed)
    n = (60, 300, 2000)[seed % 3]
    x = rng.uniform(-1.5, 1.5, n) + 0.5 * rng.normal()
    u = rng.choice([-1.0, 0.5, 2.0], n) if discrete_u else rng.normal(size=n)
    theta = polynomial_features(x, u, polynomial_powers(3))
    true = np.zeros(theta.shape[1])
    true[rng.choice(theta.shape[1], 3, replace=False)] = rng.normal(scale=2.0, size=3)
    y = theta @ true + rng.normal(scale=10 ** rng.uniform(-3, 0), size=n)
    return theta, y


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("criteria", ["coefficient_value", "model_residual"])
def test_random_sparse_models_match_pysindy(normalize, criteria):
    sizes = set()
    for seed in range(12):
        discrete = seed % 2 == 1  # three u values: u³ lies in span(1, u, u²)
        if discrete and criteria == "model_residual" and not normalize:
            continue  # an exact tie inside pysindy, see test_model_residual_tie_is_decided_by_rounding
        theta, y = _sparse_problem(seed, discrete)
        ne = NormalEquations(theta.shape[1])
        for row, target in zip(theta, y, strict=True):
            ne.update(row, target)
        for alpha in (1e-6, 1e-3, 0.05, 1.0):
            kw = {"alpha": alpha, "normalize_columns": normalize, "criteria": criteria}
            ref = _pysindy_ssr(theta, y, **kw)
            _assert_same(ne.coefficients(**kw), ref, 1e-8)  # measured relative 5e-14
            sizes.add(int(np.count_nonzero(ref)))
    assert max(sizes) < 10 and len(sizes) >= 2  # elimination happened, to various depths


def test_model_residual_tie_is_decided_by_rounding():
    """Unnormalised "model_residual" on a rank-deficient library (u has three values, so u³ is in
    span(1, u, u²)): dropping any of 1, u, u², u³ leaves the same column space, and alpha = 1e-6
    is far below the rounding of Θᵀ Θ, so the four trial residuals tie to ~1e-16 and pysindy's
    argmin among them is decided by rounding. Both sides drop a member of the tied group, not
    necessarily the same one; the paths may then diverge (seed 5: supports {1, u, x² u} vs
    {u², x² u, u³}), which is why this configuration is excluded from the 1e-8 comparisons."""
    from sklearn.linear_model import ridge_regression

    tied = [0, 2, 5, 9]  # 1, u, u², u³
    kw = {"alpha": 1e-6, "normalize_columns": False, "criteria": "model_residual"}
    for seed in (1, 5):
        theta, y = _sparse_problem(seed, True)
        trial = []
        for i in range(theta.shape[1]):
            keep = np.arange(theta.shape[1]) != i
            w = ridge_regression(theta[:, keep], y, 1e-6)
            trial.append(np.sum((y - theta[:, keep] @ w) ** 2))
        trial = np.array(trial)
        assert np.ptp(trial[tied]) <= 1e-12 * trial.min()  # measured 1e-16 and 6e-16
        assert np.sort(trial)[4] > trial.min() * (1 + 1e-6)  # the fifth is worse by > 4e-6
        ne = NormalEquations(theta.shape[1])
        ne.update_many(theta, y)
        for one_step in (
            _pysindy_ssr(theta, y, max_iter=1, unbias=False, **kw),
            ne.coefficients(max_iter=1, unbias=False, **kw),
        ):
            dropped = np.flatnonzero(one_step == 0)
            assert dropped.size == 1 and dropped[0] in tied


@pytest.mark.parametrize(
    "extra",
    [{"kappa": 1e-3}, {"kappa": 1.0}, {"max_iter": 3}, {"unbias": False}, {"max_iter": 2, "unbias": False}],
)
def test_other_options_match_pysindy(extra):
    for seed in (0, 2, 4):  # full-rank libraries
        theta, y = _sparse_problem(seed, False)
        ne = NormalEquations(theta.shape[1])
        ne.update_many(theta, y)
        for normalize in (True, False):
            kw = {"alpha": 1e-6, "normalize_columns": normalize, **extra}
            ref = _pysindy_ssr(theta, y, **kw)
            _assert_same(ne.coefficients(**kw), ref, 1e-8)
            _assert_same(ne.coefficients(factor=None, **kw), ref, 1e-8)


def test_ridge_only_output_on_rank_deficient_library():
    """unbias=False returns ridge coefficients; along a null direction of Θ they are fixed by
    alpha against the rounding of Θᵀ Θ, so agreement is ε λ_max / alpha, not 1e-8."""
    worst = 0.0
    for seed in (1, 3, 5):
        theta, y = _sparse_problem(seed, True)
        ne = NormalEquations(theta.shape[1])
        ne.update_many(theta, y)
        kw = {"alpha": 1e-6, "normalize_columns": True, "unbias": False}
        ref = _pysindy_ssr(theta, y, **kw)
        c = ne.coefficients(**kw)
        np.testing.assert_array_equal(c != 0, ref != 0)
        worst = max(worst, np.max(np.abs(c - ref)) / np.max(np.abs(ref)))
    assert worst < 1e-7  # measured 2.6e-9


def test_pysindy_full_model_quirk():
    """When the elbow picks the full model, pysindy returns the sparsest iterate (history_[0]
    aliases the array SSR keeps editing); mirrored by default, switchable off."""
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(200, 4))
    y = theta @ np.ones(4) + 1e-3 * rng.normal(size=200)
    ref = _pysindy_ssr(theta, y, alpha=1e-6)
    assert np.count_nonzero(ref) == 1  # pysindy: one term, although all four are needed
    ne = NormalEquations(4)
    ne.update_many(theta, y)
    _assert_same(ne.coefficients(alpha=1e-6, normalize_columns=False), ref, 1e-12)
    full = ne.coefficients(alpha=1e-6, normalize_columns=False, pysindy_history_alias=False)
    np.testing.assert_allclose(full, np.linalg.lstsq(theta, y, rcond=None)[0], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- windows, NaN, errors
def test_sliding_window_and_nan_samples():
    x, u, y, t = _axis_data("tour", 4, 60.0, 0)
    powers = polynomial_powers(2)
    theta = polynomial_features(x, u, powers)
    ne = NormalEquations(len(powers))
    for i in range(800):
        ne.update(theta[i], y[i])
    for i in range(300):
        ne.remove(theta[i], y[i])
    assert ne.n == 500 and ne.factor is None
    ref, _ = _pysindy_sindy(x[300:800], u[300:800], y[300:800], t[300:800], 2)
    _assert_same(ne.coefficients(), ref, 1e-8)  # measured 1e-11

    y_nan = y[:600].copy()
    y_nan[::7] = np.nan  # pysindy drops samples whose target is NaN
    ne = NormalEquations(len(powers))
    for row, target in zip(theta[:600], y_nan, strict=True):
        ne.update(row, target)
    assert ne.n == 600 - len(y_nan[::7])
    ref = _pysindy_ssr(theta[:600], y_nan, alpha=1e-6, normalize_columns=True)
    _assert_same(ne.coefficients(), ref, 1e-8)


def test_bad_input_is_refused():
    ne = NormalEquations(3)
    with pytest.raises(ValueError, match="no samples"):
        ne.coefficients()
    with pytest.raises(ValueError, match="3 features"):
        ne.update(np.ones(4), 1.0)
    with pytest.raises(ValueError, match="no samples to remove"):
        ne.remove(np.ones(3), 1.0)
    with pytest.raises(ValueError, match="criteria"):
        ssr_normal(np.eye(2), np.ones(2), 2.0, 5, criteria="nope")
    with pytest.raises(ValueError, match="gram"):
        ssr_normal(np.eye(3), np.ones(2), 2.0, 5)
    with pytest.raises(ValueError, match="factor"):
        ssr_normal(np.eye(2), np.ones(2), 2.0, 5, factor=np.eye(2))


# --------------------------------------------------------------------------- many targets at once
def _batch_problem(seed, degree, n_u, m=6):
    """m independent targets (as OnlineInference's axes): ``n_u`` distinct u values (0: continuous)."""
    rng = np.random.default_rng(seed)
    powers = polynomial_powers(degree)
    n = int(rng.choice([15, 60, 400]))
    thetas, ys = [], []
    for _ in range(m):
        x = rng.uniform(-1.0, 1.0, n) + rng.normal()
        u = rng.normal(size=n) if n_u == 0 else rng.choice(rng.normal(size=n_u), n)
        theta = polynomial_features(x, u, powers)
        true = np.zeros(len(powers))
        true[rng.choice(len(powers), 2, replace=False)] = rng.normal(scale=2.0, size=2)
        thetas.append(theta)
        ys.append(theta @ true + rng.normal(scale=10 ** rng.uniform(-3, 0), size=n))
    return np.array(thetas), np.array(ys)


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("degree", [1, 2])
def test_ssr_normal_many_equals_ssr_normal_per_target(degree, normalize):
    """Batched SSR against the per-target solver on the same sums: well-posed (continuous u) and
    collinear libraries (u with 1, 2 or 3 values: at degree 2 and two values u² is in span(1, u);
    with one value 1, u, u² are the same column). 20 seeds x 4 kinds x 2 alphas x 6 targets.

    Measured max |batch - single| / max(1, max |single|): normalised 1.9e-14 (degree 1) and
    3.6e-12 (degree 2); unnormalised 5.5e-15 and 6.7e-13 (rounding ~ ε cond(Θᵀ Θ): another seed,
    21, with cond 2e13 reaches 1.2e-10 unnormalised). With a constant u the normalised columns
    tie exactly and the pick between them is decided by rounding (the scalar path for small
    libraries rounds in another order than LAPACK: 10 (degree 1) and 28 (degree 2, three
    identical columns) of the 240 constant-u fits): the same model, fitted values equal to 1e-12.
    """
    from psychic._ssr_batch import ssr_normal_many

    worst, ties, sizes = 0.0, 0, set()
    for n_u in (0, 1, 2, 3):
        for seed in range(20):
            theta, y = _batch_problem(1000 * degree + 100 * n_u + seed, degree, n_u)
            gram = np.einsum("mni,mnj->mij", theta, theta)
            rhs = np.einsum("mni,mn->mi", theta, y)
            yy = np.einsum("mn,mn->m", y, y)
            n = theta.shape[1]
            for alpha in (1e-6, 1e-2):
                kw = {"alpha": alpha, "normalize_columns": normalize}
                batch = ssr_normal_many(gram, rhs, yy, n, **kw)
                for i in range(len(rhs)):
                    single = ssr_normal(gram[i], rhs[i], yy[i], n, **kw)
                    sizes.add(int(np.count_nonzero(single)))
                    if np.array_equal(batch[i] != 0, single != 0):
                        err = np.max(np.abs(batch[i] - single)) / max(1.0, np.max(np.abs(single)))
                        worst = max(worst, float(err))
                        continue
                    assert n_u == 1 and normalize, (n_u, seed, alpha, batch[i], single)
                    assert np.count_nonzero(batch[i]) == np.count_nonzero(single)
                    fit = theta[i] @ single
                    assert np.max(np.abs(theta[i] @ batch[i] - fit)) <= 1e-12 * np.max(np.abs(fit))
                    ties += 1
    assert worst <= 1e-10, worst
    assert ties <= 48  # at most a fifth of the 240 constant-u fits
    assert len(sizes) >= 2 * degree  # SSR eliminated to several depths


def test_ssr_normal_many_matches_pysindy():
    """The batch against pysindy's SSR directly (Θ and y, not sums), default arguments, degree
    2, continuous u and two u values (rank deficient). Measured 1.1e-12 absolute, same supports."""
    from psychic._ssr_batch import ssr_normal_many

    for seed, n_u in ((3, 0), (4, 2), (5, 0), (6, 2)):
        theta, y = _batch_problem(seed, 2, n_u)
        gram = np.einsum("mni,mnj->mij", theta, theta)
        batch = ssr_normal_many(
            gram, np.einsum("mni,mn->mi", theta, y), np.sum(y * y, axis=1), theta.shape[1]
        )
        for i in range(len(y)):
            ref = _pysindy_ssr(theta[i], y[i], alpha=1e-6, normalize_columns=True)
            _assert_same(batch[i], ref, 1e-8)
