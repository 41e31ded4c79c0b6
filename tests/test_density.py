"""The transition density (eq 3): normalisation, mode, truncation, and Monte Carlo of the SDE."""

import numpy as np
import pytest
from scipy import integrate, stats

from psychic.density import log_mixture, mixture_mode, n_terms, sample_mixture
from psychic.exceptions import ValidationError
from psychic.linear import LinearOperator

CASES = [
    # mean, var, n_jumps, jump_mean, jump_var
    (0.1, 1e-4, 0.4, 0.0, 9e-4),
    (0.1, 4e-4, 2.0, 0.03, 4e-4),
    (-0.2, 1e-3, 12.0, -0.02, 1e-4),
    (0.0, 2e-5, 0.0, 0.0, 0.0),
]


@pytest.mark.parametrize("case", CASES)
def test_integrates_to_one(case):
    mean, var, nj, jm, jv = case
    sd = np.sqrt(var + (nj + 6 * np.sqrt(nj + 1)) * (jv + jm**2))
    lo, hi = mean + min(0, 40 * jm) - 12 * sd, mean + max(0, 40 * jm) + 12 * sd
    val, _ = integrate.quad(lambda x: np.exp(log_mixture(x, *case)), lo, hi, points=[mean], limit=400)
    assert abs(val - 1.0) < 1e-9


def test_truncation_tail_below_1e_12():
    for nj in (0.02, 0.4, 3.0, 25.0):
        k = n_terms(nj)
        assert stats.poisson.sf(k - 1, nj) < 1e-12 <= stats.poisson.sf(k - 2, nj) or k == 1


def test_matches_explicit_long_series():
    x = np.linspace(-0.3, 0.5, 101)
    mean, var, nj, jm, jv = 0.05, 3e-4, 1.7, 0.02, 5e-4
    ks = np.arange(80)
    ref = np.log(
        np.sum(
            stats.poisson.pmf(ks, nj)[:, None]
            * stats.norm.pdf(x[None], mean + ks[:, None] * jm, np.sqrt(var + ks[:, None] * jv)),
            axis=0,
        )
    )
    np.testing.assert_allclose(log_mixture(x, mean, var, nj, jm, jv), ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("case", CASES)
def test_mode_is_the_argmax(case):
    mean, _, nj, jm, _ = case
    mode = mixture_mode(*case)
    xs = np.linspace(mode - 0.01, mode + 0.01, 20001)
    grid_best = xs[np.argmax(log_mixture(xs, *case))]
    assert abs(mode - grid_best) < 2e-6
    if jm == 0:
        assert mode == mean  # centred components: the mode is the mean
    else:
        assert mode != pytest.approx(mean + nj * jm, abs=1e-6)  # not simply the mean


def test_samples_follow_the_density():
    rng = np.random.default_rng(0)
    case = (0.0, 4e-4, 1.5, 0.01, 9e-4)
    draws = sample_mixture(rng, *(np.full(40_000, v) for v in case))
    xs = np.sort(draws)
    grid = np.linspace(xs[0] - 0.01, xs[-1] + 0.01, 20001)
    cdf = integrate.cumulative_trapezoid(np.exp(log_mixture(grid, *case)), grid, initial=0.0)
    ks = np.max(np.abs(np.interp(xs, grid, cdf) - np.arange(1, xs.size + 1) / xs.size))
    assert ks < 1.36 / np.sqrt(xs.size) * 1.2  # KS 5 % critical value (with slack for the grid)


def test_paper_form_matches_monte_carlo_of_the_sde_with_drift_held():
    """Eq 3 is exact for a drift held at its start value: simulate that SDE and compare."""
    model = LinearOperator(
        {"theta": [2.5], "diffusion": [4e-4], "jump_rate": [0.8], "jump_var": [9e-4], "jump_mean": [0.005]}
    )
    x_s, g, tau = np.array([[0.05]]), np.array([[0.3]]), 0.4
    rng = np.random.default_rng(1)
    n, steps = 50_000, 40
    h = tau / steps
    mu = float(model.drift(x_s, g)[0, 0])
    x = np.full(n, 0.05)
    for _ in range(steps):
        k = rng.poisson(0.8 * h, n)
        x += (
            mu * h
            + np.sqrt(4e-4 * h) * rng.standard_normal(n)
            + k * 0.005
            + np.sqrt(k * 9e-4) * rng.standard_normal(n)
        )
    tr = model.transition(x_s, g, tau, "paper")
    xs = np.sort(x)
    grid = np.linspace(xs[0] - 0.01, xs[-1] + 0.01, 20001)
    cdf = integrate.cumulative_trapezoid(np.exp(log_mixture(grid, *(a[0, 0] for a in tr))), grid, initial=0)
    ks = np.max(np.abs(np.interp(xs, grid, cdf) - np.arange(1, n + 1) / n))
    assert ks < 1.36 / np.sqrt(n) * 1.2


def test_propagated_form_matches_monte_carlo_of_the_mean_reverting_sde():
    """With the drift integrated along the path, mean and variance match the OU SDE with jumps.

    Monte Carlo with the exact OU step over h = 2.5 ms and Poisson jumps per step (so only the
    jump times are discretised).
    """
    model = LinearOperator({"theta": [2.5], "diffusion": [4e-4], "jump_rate": [0.4], "jump_var": [9e-4]})
    x_s, g = np.array([[0.0]]), np.array([[0.3]])
    rng = np.random.default_rng(2)
    n, h, theta = 40_000, 0.0025, 2.5
    decay, step_sd = np.exp(-theta * h), np.sqrt(4e-4 * (1 - np.exp(-2 * theta * h)) / (2 * theta))
    for tau in (0.5, 2.0):
        x = np.zeros(n)
        for _ in range(round(tau / h)):
            k = rng.poisson(0.4 * h, n)
            x = (
                0.3
                + (x - 0.3) * decay
                + step_sd * rng.standard_normal(n)
                + np.sqrt(k * 9e-4) * rng.standard_normal(n)
            )
        tr = model.transition(x_s, g, tau, "propagated")
        mean = tr.mean[0, 0] + tr.n_jumps[0, 0] * tr.jump_mean[0, 0]
        var = tr.var[0, 0] + tr.n_jumps[0, 0] * tr.jump_var[0, 0]
        assert abs(x.mean() - mean) < 4 * x.std() / np.sqrt(n)
        assert abs(x.var() / var - 1) < 4 * np.sqrt(2.0 / n) * 3  # heavy tails: ~3x the Gaussian SE
        # The paper's held drift overshoots: its mean lies far beyond the goal at 2 s.
        if tau == 2.0:
            assert model.transition(x_s, g, tau, "paper").mean[0, 0] > 0.3 + 0.5


def _cases_with_every_window(rng, n):
    """Columns mixing small and large jump counts (lower tails), none, the normal limit and far points."""
    nj = np.concatenate([rng.uniform(0, 2, n), rng.uniform(200, 400, n), np.zeros(n), np.full(n, 2e6)])
    mean = rng.normal(0, 0.1, nj.size)
    var = rng.uniform(1e-5, 1e-2, nj.size)
    jm, jv = rng.normal(0, 0.05, nj.size), rng.uniform(0, 1e-3, nj.size)
    x = mean + rng.normal(0, 1, nj.size) * rng.choice([0.01, 0.3, 3.0], nj.size)  # some deep in the tails
    return x, mean, var, nj, jm, jv


@pytest.mark.parametrize("seed", range(4))
def test_groups_give_the_bits_of_one_call_per_group(seed):
    rng = np.random.default_rng(seed)
    args = _cases_with_every_window(rng, 30)
    for labels in (rng.integers(0, 3, args[0].size) * 5, np.repeat(np.arange(4), 30), np.zeros(120, int)):
        got = log_mixture(*args, groups=labels)
        ref = np.empty_like(got)
        for g in np.unique(labels):
            sel = labels == g
            ref[sel] = log_mixture(*(a[sel] for a in args))
        assert np.array_equal(got.view(np.int64), ref.view(np.int64))  # bit for bit (and -0.0, inf alike)


def test_groups_whose_windows_lie_far_apart_give_the_bits_of_one_call_per_group():
    # One group's window ends near k = 10, the other's starts near k = 2e5, more than
    # MAX_EXTRA_TERMS later: the earlier group's end must not count against the later one.
    nj = np.array([1.0, 1.0, 2e5, 2e5])
    x, mean, var, jm, jv = np.array([0.0, 0.5, 0.0, -0.5]), 0.0, 1.0, 0.0, 1e-6
    got = log_mixture(x, mean, var, nj, jm, jv, groups=np.array([0, 0, 1, 1]))
    ref = np.concatenate(
        [log_mixture(x[:2], mean, var, nj[:2], jm, jv), log_mixture(x[2:], mean, var, nj[2:], jm, jv)]
    )
    assert np.array_equal(got.view(np.int64), ref.view(np.int64))


def test_groups_broadcast_and_are_checked():
    x = np.linspace(-0.2, 0.2, 7)
    params = (np.array([[0.0], [0.05]]), 1e-4, np.array([[0.3], [30.0]]), 0.02, 1e-4)  # (2, 1) rows
    got = log_mixture(x[None, :], *params, groups=np.arange(2)[:, None])
    for r in range(2):
        row = log_mixture(x, *(np.asarray(p)[r, 0] if np.ndim(p) else p for p in params))
        assert np.array_equal(got[r], row)
    with pytest.raises(ValidationError, match="groups"):
        log_mixture(x, *params, groups=np.arange(3))
