"""Kramers–Moyal estimates against ground truth, a slow reference and invariances."""

import math

import numpy as np
import pytest

from psychic import InsufficientDataError, KramersMoyal, NotFittedError, PsychicError, Trajectory


def rel_err(est, true):
    return np.abs(np.asarray(est) / np.asarray(true) - 1.0)


@pytest.fixture(scope="module")
def km_long(sim):
    s = sim("tour", 0, duration=5000.0, theta=1.0)  # 1e5 samples, ~2000 jumps per axis
    return s, KramersMoyal().fit(s.trajectory)


@pytest.mark.slow
def test_whole_record_recovery_on_1e5_samples(km_long):
    """Mixture (default): sigma^2 within 8 %, lambda within 10 %, sigma_b^2 within 12 %."""
    s, km = km_long
    p, g = s.truth.params, km.global_
    assert s.trajectory.n_samples >= 100_000
    assert rel_err(g.diffusion, p.diffusion).max() < 0.08
    assert rel_err(g.jump_rate, p.total_jump_rate).max() < 0.10
    assert rel_err(g.jump_var, p.jump_var).max() < 0.12


@pytest.mark.slow
def test_finite_dt_correction_improves_recovery(sim):
    """Fast reaching (theta = 2.5/s, peak ~1 m/s): raw eq 8-9 is swamped by drift leakage."""
    s = sim("tour", 1, duration=5000.0)
    p = s.truth.params
    raw = KramersMoyal(correction=False).fit(s.trajectory).global_
    mom = KramersMoyal(jump_method="moments").fit(s.trajectory).global_
    mix = KramersMoyal().fit(s.trajectory).global_
    for field, key in (
        ("diffusion", "diffusion"),
        ("jump_rate", "total_jump_rate"),
        ("jump_var", "jump_var"),
    ):
        e_raw = rel_err(getattr(raw, field), getattr(p, key))
        e_mom = rel_err(getattr(mom, field), getattr(p, key))
        e_mix = rel_err(getattr(mix, field), getattr(p, key))
        assert e_mom.mean() < e_raw.mean(), field  # the cumulant correction alone helps
        assert e_mix.mean() < 0.5 * e_raw.mean(), field
    # Raw lambda is off by an order of magnitude on the moving axes; corrected within 20 %.
    assert rel_err(raw.jump_rate, p.total_jump_rate).max() > 3.0
    assert rel_err(mix.jump_rate, p.total_jump_rate).max() < 0.20
    # The residual sigma^2 bias is the documented (1 + theta dt / 2)^2 feedback term (+13 %).
    assert rel_err(mix.diffusion, p.diffusion * (1 + 2.5 * 0.05 / 2) ** 2).max() < 0.10


def test_correction_is_exact_on_constant_drift():
    """Brownian motion with constant drift and jumps: the cumulant correction removes mu^2 dt."""
    rng = np.random.default_rng(4)
    n, dt, mu, s2, lam, jv = 200_000, 0.05, 0.8, 4e-4, 0.5, 9e-4
    k = rng.poisson(lam * dt, n)
    d = mu * dt + np.sqrt(s2 * dt) * rng.standard_normal(n) + np.sqrt(k * jv) * rng.standard_normal(n)
    traj = Trajectory(np.arange(n + 1) * dt, np.concatenate([[0.0], np.cumsum(d)])[:, None])
    raw = KramersMoyal(correction=False).fit(traj).global_
    mom = KramersMoyal(jump_method="moments").fit(traj).global_
    # Raw M2 carries the mu^2 dt leak; eq 8-9 on raw moments inherits it in sigma^2.
    np.testing.assert_allclose(raw.m2[0], s2 + lam * jv + mu**2 * dt, rtol=0.02)
    assert abs(raw.diffusion[0] / s2 - 1) > 0.5
    # Cumulants: exact in expectation (tolerance is the sampling error of M4/M6 from ~5000 jumps).
    assert abs(mom.diffusion[0] / s2 - 1) < 0.05
    assert abs(mom.jump_var[0] / jv - 1) < 0.15
    assert abs(mom.jump_rate[0] / lam - 1) < 0.30


def test_raw_moments_match_slow_reference(sim):
    """Windowed raw moments sum(d^n)/sum(dt) against a per-step loop, on irregular sampling."""
    s = sim("two-goal", 3, duration=20.0, dropout=0.2, jitter=0.3)
    traj = s.trajectory
    for mode in ("centred", "causal"):
        km = KramersMoyal(window_s=1.5, window_kind=mode).fit(traj)
        d, dt, te = traj.increments, traj.dt, traj.t[1:]
        for i in range(0, len(dt), 7):
            if mode == "centred":
                sel = np.abs(te - te[i]) <= 0.75
            else:
                sel = (te > te[i] - 1.5) & (te <= te[i])
            for n_pow, got in ((1, km.m1_), (2, km.m2_), (4, km.m4_), (6, km.m6_)):
                want = (d[sel] ** n_pow).sum(axis=0) / dt[sel].sum()
                np.testing.assert_allclose(got[i], want, rtol=1e-9, atol=1e-300)


def test_moments_are_raw_not_divided_by_factorial():
    """Pure Brownian motion: M2 = sigma^2 (a D^(2) convention would give sigma^2 / 2)."""
    rng = np.random.default_rng(0)
    n, dt, s2 = 100_000, 0.01, 2.0
    x = np.cumsum(np.sqrt(s2 * dt) * rng.standard_normal(n))[:, None]
    g = KramersMoyal().fit(Trajectory(np.arange(n) * dt, x)).global_
    assert abs(g.m2[0] / s2 - 1) < 0.02
    assert abs(g.m4[0] / (3 * s2**2 * dt) - 1) < 0.05  # Gaussian: E d^4 / dt = 3 s2^2 dt
    assert g.jump_rate[0] == 0.0 and g.jump_var[0] == 0.0
    assert abs(g.diffusion[0] / s2 - 1) < 0.02


@pytest.mark.slow
def test_time_local_estimates_track_a_change_of_parameters(sim):
    a = sim("tour", 5, duration=600.0, theta=1.0, jump_rate=0.1, sync_rate=0.1, diffusion=0.02**2)
    b = sim("tour", 6, duration=600.0, theta=1.0, jump_rate=1.9, sync_rate=0.1, diffusion=0.035**2)
    ta, tb = a.trajectory, b.trajectory
    t = np.concatenate([ta.t, ta.t[-1] + 0.05 + tb.t])
    x = np.concatenate([ta.x, tb.x - tb.x[0] + ta.x[-1]])
    traj = Trajectory(t, x)
    km = KramersMoyal(window_s=20.0, shrinkage=0.0).fit(traj)
    first = km.t_ < ta.t[-1] - 10
    second = km.t_ > ta.t[-1] + 10
    lam_a, lam_b = np.median(km.jump_rate_[first]), np.median(km.jump_rate_[second])
    dif_a, dif_b = np.median(km.diffusion_[first]), np.median(km.diffusion_[second])
    assert abs(lam_a / 0.2 - 1) < 0.35 and abs(lam_b / 2.0 - 1) < 0.2
    assert abs(dif_a / 0.02**2 - 1) < 0.15 and abs(dif_b / 0.035**2 - 1) < 0.15
    # The change is located: within a window width of the true change time.
    lam = km.jump_rate_.mean(axis=1)
    crossing = km.t_[np.argmax(lam > 0.5 * (lam_a + lam_b))]
    assert abs(crossing - ta.t[-1]) < 20.0
    # Shrinkage pulls local values toward the whole record, never beyond it.
    shrunk = KramersMoyal(window_s=20.0, shrinkage=20.0).fit(traj)
    assert lam_a < np.median(shrunk.jump_rate_[first]) < km.global_.jump_rate.mean()


def test_short_records_do_not_give_wildly_wrong_jump_rates(sim):
    """15 s at 20 Hz holds ~6 jumps per axis: lambda stays within a small factor of the truth."""
    ratios = []
    for seed in range(40):
        s = sim("tour", 100 + seed, duration=15.0)
        ratios.append(KramersMoyal().fit(s.trajectory).global_.jump_rate / s.truth.params.total_jump_rate)
    r = np.ravel(ratios)
    assert np.all(np.isfinite(r))
    assert np.quantile(r, 0.9) < 3.5 and r.max() < 8.0
    assert 0.6 < np.median(r) < 1.6


def test_constant_and_pure_drift_records_have_no_jumps():
    t = np.arange(200) * 0.05
    for x in (np.zeros((200, 2)), np.column_stack([0.3 * t, -0.1 * t])):
        km = KramersMoyal().fit(Trajectory(t, x))
        for arr in (km.jump_rate_, km.jump_var_, km.diffusion_, km.m1_, km.m6_, km.residuals_):
            assert np.all(np.isfinite(arr))
        assert np.all(km.global_.jump_rate == 0) and np.all(km.jump_rate_ == 0)
        assert np.all(km.global_.diffusion <= 1e-10)


def test_invariances(sim):
    s = sim("two-goal", 8, duration=60.0)
    traj = s.trajectory
    base = KramersMoyal().fit(traj)
    # Time shift and translation leave every estimate unchanged.
    shifted = KramersMoyal().fit(Trajectory(traj.t + 1234.5, traj.x + np.array([1.0, -2.0, 0.5])))
    for f in ("diffusion_", "jump_rate_", "jump_var_", "m2_"):
        np.testing.assert_allclose(getattr(shifted, f), getattr(base, f), rtol=1e-6, atol=1e-12)
    # Axes are independent: permuting them permutes the estimates.
    perm = [2, 0, 1]
    permuted = KramersMoyal().fit(Trajectory(traj.t, traj.x[:, perm]))
    for f in ("diffusion_", "jump_rate_", "jump_var_"):
        np.testing.assert_allclose(getattr(permuted, f), getattr(base, f)[:, perm], rtol=1e-9, atol=1e-15)
    # Scaling space by c scales sigma^2 and sigma_b^2 by c^2 and leaves lambda alone.
    c = 3.0
    scaled = KramersMoyal(diffusion_floor=1e-12 * c**2).fit(Trajectory(traj.t, c * traj.x))
    # (to the EM's stopping tolerance, 1e-6 relative change of the parameters)
    np.testing.assert_allclose(scaled.global_.diffusion, c**2 * base.global_.diffusion, rtol=1e-5)
    np.testing.assert_allclose(scaled.global_.jump_var, c**2 * base.global_.jump_var, rtol=1e-5)
    np.testing.assert_allclose(scaled.global_.jump_rate, base.global_.jump_rate, rtol=1e-5)


def test_causal_estimates_use_only_the_past(sim):
    traj = sim("two-goal", 9, duration=30.0).trajectory
    full = KramersMoyal(window_kind="causal", jump_method="moments", shrinkage=0.0).fit(traj)
    k = 300
    # Changing the future must not change a causal raw moment at step k.
    x = traj.x.copy()
    x[k + 2 :] += np.random.default_rng(0).normal(0, 0.05, x[k + 2 :].shape)
    other = KramersMoyal(window_kind="causal", jump_method="moments", shrinkage=0.0).fit(
        Trajectory(traj.t, x)
    )
    for f in ("m1_", "m2_", "m4_", "m6_"):
        np.testing.assert_array_equal(getattr(other, f)[:k], getattr(full, f)[:k])


def test_bad_input():
    with pytest.raises(InsufficientDataError, match="traj: needs at least 10 samples"):
        KramersMoyal().fit(Trajectory(np.arange(3.0), np.zeros((3, 1))))
    with pytest.raises(PsychicError, match="traj: expected a psychic.Trajectory, got ndarray"):
        KramersMoyal().fit(np.zeros((10, 2)))
    traj = Trajectory(np.arange(20.0), np.zeros((20, 1)))
    with pytest.raises(PsychicError, match="window_kind: expected one of 'centred', 'causal'; got 'forward'"):
        KramersMoyal(window_kind="forward").fit(traj)
    with pytest.raises(PsychicError, match="window_s: expected a finite positive number"):
        KramersMoyal(window_s=-1).fit(traj)
    with pytest.raises(PsychicError, match="jump_method"):
        KramersMoyal(jump_method="kernel").fit(traj)
    with pytest.raises(NotFittedError, match="KramersMoyal is not fitted"):
        KramersMoyal().summary()
    assert math.isclose(KramersMoyal(window_s=2.0).clone().window_s, 2.0)
