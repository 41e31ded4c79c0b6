"""Reachability (eq 14): fast path against the per-voxel reference, credible regions, calibration."""

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import stats
from scipy.special import logsumexp

from psychic import PsychicError, ReachSet, coverage, reachability, reachability_naive
from psychic.linear import LinearOperator

Z90 = 1.6448536269514722  # standard normal 95 % quantile: the 90 % central interval is ±Z90 sd

# The simulator's defaults (simulate_operator: theta 2.5/s, sigma 0.02 m/sqrt(s), per-axis jumps
# 0.3/s + synchronous 0.1/s, jump_var 9e-4 m^2).
THETA, SIGMA2, LAM, SIGMA_B2 = 2.5, 4e-4, 0.4, 9e-4


def per_goal_model(d: int) -> tuple[LinearOperator, np.ndarray]:
    """Three goals, each with its own parameters, nonzero jump means and per-axis jump rates."""
    goals = np.array([[0.20, -0.10, 0.05], [-0.15, 0.12, 0.10], [0.05, 0.20, -0.12]])[:, :d]
    k = np.arange(3)[:, None]
    a = np.arange(d)[None, :]
    model = LinearOperator(
        {
            "theta": 2.0 + 0.5 * k + 0.1 * a,
            "diffusion": (3e-4 + 1e-4 * k) * (1 + 0.2 * a),
            "jump_rate": 0.3 + 0.2 * k + 0.1 * a,
            "jump_var": (6e-4 + 3e-4 * k) * np.ones((1, d)),
            "jump_mean": 0.01 * (1 - k) + 0.004 * a,
        },
        goals=goals,
    )
    return model, goals


def small_grid(d: int) -> list[np.ndarray]:
    """At most ~1000 voxels; axis 0 non-uniform so cell widths are exercised."""
    n = {1: 61, 2: 23, 3: 10}[d]
    u = np.linspace(-1.0, 1.0, n)
    grid = [0.3 * np.sign(u) * np.abs(u) ** 1.5 + 0.02]
    grid += [np.linspace(-0.25 + 0.02 * i, 0.28, n + i) for i in range(1, d)]
    return grid


def simple_model(d: int, **kw) -> LinearOperator:
    p = {"theta": THETA, "diffusion": SIGMA2, "jump_rate": LAM, "jump_var": SIGMA_B2, "jump_mean": 0.0, **kw}
    return LinearOperator({k: np.full(d, float(v)) for k, v in p.items()})


# --------------------------------------------------------------------------- fast path = reference
@pytest.mark.parametrize("form", ["paper", "propagated"])
@pytest.mark.parametrize("d", [1, 2, 3])
def test_fast_path_equals_naive_reference(d, form):
    model, goals = per_goal_model(d)
    x_s = np.array([0.01, -0.02, 0.03])[:d]
    horizons = [0.1, 0.6, 1.7]
    grid = small_grid(d)
    fast = reachability(model, x_s, goals, horizons, grid, form)
    ref = reachability_naive(model, x_s, goals, horizons, grid, form, chunk=97)
    assert fast.logp.shape == tuple(len(a) for a in grid)
    assert fast.logp_per_horizon.shape == (3, *fast.logp.shape)
    assert np.abs(fast.logp - ref.logp).max() <= 1e-10
    assert np.abs(fast.logp_per_horizon - ref.logp_per_horizon).max() <= 1e-10
    # the horizons differ: the max over them is not one horizon's field
    assert len(set(np.argmax(fast.logp_per_horizon, axis=0).ravel().tolist())) > 1

    w = np.array([0.5, 0.3, 0.2])
    fast_w = reachability(model, x_s, goals, horizons, grid, form, goal_weights=w, keep_per_horizon=False)
    ref_w = reachability_naive(model, x_s, goals, horizons, grid, form, goal_weights=w)
    assert fast_w.logp_per_horizon is None
    assert np.abs(fast_w.logp - ref_w.logp).max() <= 1e-10


@pytest.mark.parametrize("form", ["paper", "propagated"])
def test_naive_reference_is_eq14_with_the_full_jump_series(form):
    """Check the reference itself: eq 14 from the model's transitions with 80 Poisson terms (scipy.stats).

    log_mixture cuts the series where the Poisson tail mass drops below 1e-12; in the tails of
    the grid that costs up to ~5e-10 in log density here.
    """
    model, goals = per_goal_model(3)
    x_s = np.array([0.01, -0.02, 0.03])
    horizons = [0.3, 1.2]
    grid = [np.linspace(-0.1, 0.15, 5), np.linspace(-0.1, 0.12, 4), np.linspace(-0.08, 0.1, 3)]
    ref = reachability_naive(model, x_s, goals, horizons, grid, form)
    k = np.arange(80)[:, None, None]
    x = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1).reshape(-1, 3)  # (M, D) voxel centres
    for i, tau in enumerate(horizons):
        tr = model.transition(x_s, goals, tau, form)  # (K, D)
        sd = np.sqrt(tr.var + k * tr.jump_var)
        terms = stats.poisson.logpmf(k, tr.n_jumps)[None] + stats.norm.logpdf(
            x[:, None, None, :], (tr.mean + k * tr.jump_mean)[None], sd[None]
        )  # (M, jumps, K, D)
        eq14 = logsumexp(logsumexp(terms, axis=1), axis=1).sum(axis=1).reshape(ref.logp.shape)
        assert np.abs(eq14 - ref.logp_per_horizon[i]).max() < 1e-9


def test_goal_weights_are_a_normalised_mixture():
    model = simple_model(2, jump_mean=0.005)
    goals = np.array([[0.2, -0.1], [-0.1, 0.15], [0.0, 0.3]])
    x_s, grid = np.zeros(2), [np.linspace(-0.3, 0.4, 30), np.linspace(-0.3, 0.4, 31)]
    plain = reachability(model, x_s, goals, [0.5, 1.0], grid)
    equal = reachability(model, x_s, goals, [0.5, 1.0], grid, goal_weights=[2.0, 2.0, 2.0])
    assert np.abs(plain.logp - (equal.logp + 2 * np.log(3))).max() < 1e-12  # default = eq 14's plain sum
    one = reachability(model, x_s, goals[1:2], [0.5, 1.0], grid)
    picked = reachability(model, x_s, goals, [0.5, 1.0], grid, goal_weights=[0.0, 1.0, 0.0])
    assert np.abs(one.logp - picked.logp).max() < 1e-12


# --------------------------------------------------------------------------- credible regions
@pytest.fixture(scope="module")
def reach2d() -> ReachSet:
    model, goals = per_goal_model(2)
    grid = [np.linspace(-0.35, 0.45, 81), np.linspace(-0.3, 0.5, 75)]
    return reachability(model, np.array([0.0, 0.05]), goals, [0.4, 1.0], grid, "propagated")


@pytest.mark.parametrize("horizon", [None, 0.4, 1.0])
@pytest.mark.parametrize("level", [0.5, 0.9, 0.99])
def test_credible_region_is_the_smallest_set_holding_level(reach2d, level, horizon):
    p = reach2d.density(horizon)
    assert abs(p.sum() - 1.0) < 1e-12
    mask = reach2d.credible(level, horizon)
    assert p[mask].sum() >= level
    field = reach2d.logp if horizon is None else reach2d.logp_per_horizon[[0.4, 1.0].index(horizon)]
    weakest = np.unravel_index(np.argmin(np.where(mask, field, np.inf)), mask.shape)
    assert p[mask].sum() - p[weakest] < level
    # highest density: nothing outside the region is denser than anything inside it
    assert field[~mask].max() <= field[mask].min()


@pytest.mark.parametrize("horizon", [None, 1.0])
def test_credible_regions_are_nested_in_level(reach2d, horizon):
    masks = [reach2d.credible(q, horizon) for q in (0.3, 0.5, 0.8, 0.9, 0.99)]
    sizes = [int(m.sum()) for m in masks]
    assert sizes == sorted(sizes) and sizes[0] < sizes[-1]
    for small, big in itertools.pairwise(masks):
        assert np.all(big[small])


@pytest.mark.parametrize("form", ["paper", "propagated"])
def test_gaussian_90_region_is_the_analytic_interval(form):
    """No jumps, one goal, one horizon, D = 1: the 90 % region is mean ± 1.645 sd."""
    model = simple_model(1, jump_rate=0.0, jump_var=0.0)
    x_s, g, tau = np.array([0.05]), np.array([[0.3]]), 0.5
    if form == "paper":
        mean, var = 0.05 + THETA * 0.25 * tau, SIGMA2 * tau
    else:  # exact OU transition
        mean = 0.3 + (0.05 - 0.3) * np.exp(-THETA * tau)
        var = SIGMA2 / (2 * THETA) * (1 - np.exp(-2 * THETA * tau))
    sd = np.sqrt(var)
    axis = np.linspace(mean - 6 * sd, mean + 6 * sd, 1201)
    cell = axis[1] - axis[0]
    rs = reachability(model, x_s, g, [tau], [axis], form)
    inside = axis[rs.credible(0.9)]
    assert np.all(np.diff(np.flatnonzero(rs.credible(0.9))) == 1)  # one interval
    assert abs(inside[0] - (mean - Z90 * sd)) <= 2 * cell
    assert abs(inside[-1] - (mean + Z90 * sd)) <= 2 * cell
    assert abs(rs.density().sum() - 1) < 1e-12


def test_contains_agrees_with_the_mask(reach2d):
    rng = np.random.default_rng(3)
    a0, a1 = reach2d.axes
    for horizon in (None, 1.0):
        # points drawn from the gridded density, jittered within their cells
        flat = rng.choice(a0.size * a1.size, size=300, p=reach2d.density(horizon).ravel())
        i, j = np.unravel_index(flat, reach2d.logp.shape)
        step = np.array([a0[1] - a0[0], a1[1] - a1[0]])
        pts = np.column_stack([a0[i], a1[j]]) + rng.uniform(-0.45, 0.45, (300, 2)) * step
        mask = reach2d.credible(0.8, horizon)
        many = reach2d.contains(pts, 0.8, horizon)  # vectorised, through the mask
        one_by_one = np.array([reach2d.contains(p, 0.8, horizon) for p in pts])  # O(N) rank rule
        assert np.array_equal(many, one_by_one)
        assert np.array_equal(many, mask[i, j])
        assert 0.7 < many.mean() < 0.9  # ~ the level: the points follow the density
    i, j = np.argwhere(mask)[0]
    assert reach2d.contains([a0[i] + 0.4 * (a0[1] - a0[0]), a1[j]], 0.8, 1.0)
    assert not reach2d.contains([a0[-1] + 0.02, a1[j]], 0.8, 1.0)  # off the grid


def test_contains_on_a_non_uniform_grid():
    model, goals = per_goal_model(1)
    rs = reachability(model, np.array([0.01]), goals, [0.5], small_grid(1), "propagated")
    a, mask = rs.axes[0], rs.credible(0.9)
    # just inside each cell, on both sides of every grid point
    left = a[1:] - 0.49 * np.diff(a)
    right = a[:-1] + 0.49 * np.diff(a)
    assert np.array_equal(rs.contains(left[:, None], 0.9), mask[1:])
    assert np.array_equal(rs.contains(right[:, None], 0.9), mask[:-1])
    assert not rs.contains(a[-1:] + 0.51 * (a[-1] - a[-2]), 0.9)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x_s=hnp.arrays(float, 2, elements=st.floats(-1, 1)),
    goals=hnp.arrays(float, (2, 2), elements=st.floats(-1, 1)),
    horizons=st.lists(st.floats(1e-3, 5.0), min_size=1, max_size=3),
    lo=st.floats(-2, 1),
    width=st.floats(1e-3, 3),
    n=st.integers(1, 12),
)
def test_any_finite_input_gives_a_finite_result_equal_to_the_reference(x_s, goals, horizons, lo, width, n):
    model = simple_model(2, jump_mean=0.01)
    grid = [np.linspace(lo, lo + width, n), np.linspace(lo - 0.1, lo + 0.5 * width, n + 1)]
    if n == 1:
        grid[0] = np.array([lo])
    for form in ("paper", "propagated"):
        fast = reachability(model, x_s, goals, horizons, grid, form)
        ref = reachability_naive(model, x_s, goals, horizons, grid, form)
        assert np.all(np.isfinite(fast.logp))
        assert np.abs(fast.logp_per_horizon - ref.logp_per_horizon).max() <= 1e-10
        mask = fast.credible(0.9)
        assert mask.any() and np.all(np.isfinite(fast.density()))


# --------------------------------------------------------------------------- calibration
def simulate_futures(
    rng, starts, goals, horizons, *, theta, diffusion, jump_rate, jump_var, dt=0.05, substeps=20
):
    """True futures of dX = theta (g - X) dt + sigma dW + beta dP by Euler–Maruyama.

    The continuous-time process: ``substeps`` steps per ``dt`` (2.5 ms here, theta h = 0.006),
    per-axis Poisson jump counts per substep, each jump N(0, jump_var), axes independent.
    """
    h = dt / substeps
    record = {round(t / h): t for t in horizons}
    x, out = starts.copy(), {}
    for i in range(1, max(record) + 1):
        k = rng.poisson(jump_rate * h, x.shape)
        x = x + theta * (goals - x) * h + np.sqrt(diffusion * h) * rng.standard_normal(x.shape)
        x = x + np.sqrt(k * jump_var) * rng.standard_normal(x.shape)
        if i in record:
            out[record[i]] = x.copy()
    return out


@pytest.fixture(scope="module")
def trials():
    n, d = 1000, 3
    rng = np.random.default_rng(20240611)
    starts = rng.uniform(-0.3, 0.3, (n, d))
    goals = rng.uniform(-0.3, 0.3, (n, d))
    p = {"theta": THETA, "diffusion": SIGMA2, "jump_rate": LAM, "jump_var": SIGMA_B2}
    futures = simulate_futures(rng, starts, goals, (0.5, 1.0, 2.0), **p)
    return simple_model(d), starts, goals, futures


def test_simulated_futures_have_the_exact_moments(trials):
    """The harness: mean and variance at 2 s match the OU-with-jumps closed form."""
    _, starts, goals, futures = trials
    e = np.exp(-THETA * 2.0)
    resid = futures[2.0] - (goals + (starts - goals) * e)
    var = (SIGMA2 + LAM * SIGMA_B2) * (1 - e**2) / (2 * THETA)
    assert np.abs(resid.mean(axis=0)).max() < 4 * np.sqrt(var / len(starts))
    assert np.abs(resid.var(axis=0) / var - 1).max() < 0.15


@pytest.mark.slow
def test_propagated_form_is_calibrated_and_paper_form_is_not(trials):
    model, starts, goals, futures = trials
    table = {
        (form, h): coverage(model, starts, goals, futures[h], h, 0.9, form, 40).rate
        for form in ("propagated", "paper")
        for h in (0.5, 1.0, 2.0)
    }
    print("\n90% coverage over 1000 trials:", {f"{f} {h}s": round(r, 3) for (f, h), r in table.items()})
    assert abs(table["propagated", 0.5] - 0.9) <= 0.03
    assert abs(table["propagated", 1.0] - 0.9) <= 0.03
    assert abs(table["propagated", 2.0] - 0.9) <= 0.05
    # eq 3 holds the drift: it overshoots a mean-reverting operator's goal (by 4x at 2 s).
    assert table["paper", 2.0] < 0.05
    assert table["paper", 0.5] < 0.2


@pytest.mark.slow
def test_propagated_calibration_on_4000_trials():
    n, d = 4000, 3
    rng = np.random.default_rng(11)
    starts, goals = rng.uniform(-0.3, 0.3, (n, d)), rng.uniform(-0.3, 0.3, (n, d))
    p = {"theta": THETA, "diffusion": SIGMA2, "jump_rate": LAM, "jump_var": SIGMA_B2}
    futures = simulate_futures(rng, starts, goals, (0.5, 1.0, 2.0), **p)
    for h in (0.5, 1.0, 2.0):
        assert (
            abs(coverage(simple_model(d), starts, goals, futures[h], h, 0.9, "propagated").rate - 0.9) < 0.02
        )


# --------------------------------------------------------------------------- slices and invariances
def test_slice_returns_the_plane_nearest_the_value():
    model, goals = per_goal_model(3)
    grid = [np.linspace(-0.2, 0.2, 9), np.linspace(-0.1, 0.3, 11), np.linspace(-0.15, 0.15, 7)]
    rs = reachability(model, np.zeros(3), goals, [0.5, 1.0], grid, "propagated")
    s = rs.slice(1, 0.123)
    i = int(np.argmin(np.abs(grid[1] - 0.123)))
    assert (s.axis, s.index, s.value) == (1, i, grid[1][i])
    assert np.array_equal(s.values, rs.logp[:, i, :])
    assert s.values.shape == (9, 7)
    assert np.array_equal(s.axes[0], grid[0]) and np.array_equal(s.axes[1], grid[2])
    s2 = rs.slice(2, -1.0, horizon=0.5)  # beyond the grid: the edge plane
    assert s2.index == 0 and np.array_equal(s2.values, rs.logp_per_horizon[0][:, :, 0])


@pytest.mark.parametrize("form", ["paper", "propagated"])
def test_translation_invariance(form):
    model, goals = per_goal_model(3)
    x_s, grid = np.array([0.02, 0.0, -0.01]), small_grid(3)
    c = np.array([0.37, -0.21, 0.05])
    moved = LinearOperator(model.params, goals=goals + c)
    a = reachability(model, x_s, goals, [0.2, 1.0], grid, form)
    b = reachability(
        moved, x_s + c, goals + c, [0.2, 1.0], [g + ci for g, ci in zip(grid, c, strict=True)], form
    )
    assert np.abs(a.logp - b.logp).max() < 1e-12
    assert np.abs(a.logp_per_horizon - b.logp_per_horizon).max() < 1e-12


def test_axis_permutation_invariance():
    model, goals = per_goal_model(3)
    perm = [2, 0, 1]
    permuted = LinearOperator({k: v[:, perm] for k, v in model.table_.items()}, goals=goals[:, perm])
    x_s, grid = np.array([0.02, 0.0, -0.01]), small_grid(3)
    a = reachability(model, x_s, goals, [0.3, 1.1], grid, "propagated")
    b = reachability(permuted, x_s[perm], goals[:, perm], [0.3, 1.1], [grid[i] for i in perm], "propagated")
    assert np.abs(np.transpose(a.logp, perm) - b.logp).max() < 1e-12


# --------------------------------------------------------------------------- bad input
GOOD = {
    "x_s": np.zeros(2),
    "goals": np.array([[0.1, 0.2]]),
    "horizons": [0.5, 1.0],
    "grid": [np.linspace(-0.2, 0.2, 5), np.linspace(-0.2, 0.3, 6)],
}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"grid": [np.linspace(0, 1, 5)]}, r"grid: expected 2 1-D arrays"),
        ({"grid": np.linspace(0, 1, 5)}, r"grid: expected a sequence of 2 1-D arrays"),
        ({"grid": [np.linspace(0, 1, 5), np.array([0.0, 0.2, 0.1])]}, r"grid\[1\]: .*strictly increasing"),
        ({"grid": [np.linspace(0, 1, 5), np.ones((2, 2))]}, r"grid\[1\]: expected a 1-D array"),
        ({"grid": [np.linspace(0, 1, 5), [0.0, np.nan]]}, r"grid\[1\]: contains 1 non-finite"),
        ({"horizons": [0.5, 0.0]}, r"horizons: expected one or more positive"),
        ({"horizons": []}, r"horizons: expected one or more positive"),
        ({"goals": np.zeros((2, 3))}, r"goals: expected shape \(K, 2\)"),
        ({"x_s": np.zeros(3)}, r"x_s: the model has 2 axes"),
        ({"form": "exact"}, r"form: expected one of 'paper', 'propagated'; got 'exact'"),
        ({"goal_weights": [1.0, 2.0]}, r"goal_weights: expected shape \(1\)"),
        ({"goal_weights": [-1.0]}, r"goal_weights: expected non-negative"),
        ({"model": object()}, r"model: expected an OperatorModel"),
    ],
)
@pytest.mark.parametrize("fn", [reachability, reachability_naive])
def test_bad_arguments_are_named(fn, change, match):
    kw = {"model": simple_model(2), **GOOD, **change}
    with pytest.raises(PsychicError, match=match):
        fn(**kw)


def test_bad_queries_are_named():
    rs = reachability(simple_model(2), **GOOD)
    for level in (0.0, 1.0, 1.5, -0.1):
        with pytest.raises(PsychicError, match=r"level: expected a number in \(0, 1\)"):
            rs.credible(level)
        with pytest.raises(PsychicError, match=r"level"):
            rs.contains([0.0, 0.0], level)
    with pytest.raises(PsychicError, match=r"horizon: expected one of the computed horizons \[0.5, 1.0\]"):
        rs.credible(0.9, horizon=0.7)
    with pytest.raises(PsychicError, match=r"axis: expected 0 <= axis < 2"):
        rs.slice(2, 0.0)
    with pytest.raises(PsychicError, match=r"point: expected 2 coordinates"):
        rs.contains([0.0, 0.0, 0.0], 0.9)
    lean = reachability(simple_model(2), **GOOD, keep_per_horizon=False)
    with pytest.raises(PsychicError, match=r"keep_per_horizon=False"):
        lean.credible(0.9, horizon=0.5)
    with pytest.raises(PsychicError, match=r"goals: expected shape \(5, 2\)"):
        coverage(simple_model(2), np.zeros((5, 2)), np.zeros((4, 2)), np.zeros((5, 2)), 0.5)


def test_result_is_immutable():
    rs = reachability(simple_model(2), **GOOD)
    with pytest.raises(ValueError, match="read-only"):
        rs.logp[0, 0] = 0.0
    with pytest.raises(AttributeError):
        rs.form = "paper"
