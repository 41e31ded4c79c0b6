"""The simulated operator is the project's ground truth: its increments must have the
statistics its parameters state."""

import numpy as np
import pytest

from psychic import PsychicError, simulate_operator


@pytest.fixture(scope="module")
def long_tour():
    return simulate_operator("tour", rng=11, duration=5000.0)  # 100 000 samples


def test_increment_statistics_match_parameters(long_tour):
    traj, tr = long_tour.trajectory, long_tour.truth
    p = tr.params
    dt = traj.dt[:, None]
    e = traj.increments - tr.drift * dt  # remove the drift the hand actually followed
    diffusion_part = e - tr.jump_displacement
    # Diffusion: Gaussian with variance sigma^2 dt (SE of a variance from 1e5 Gaussians: 0.45 %).
    np.testing.assert_allclose(diffusion_part.var(axis=0) / 0.05, p.diffusion, rtol=0.02)
    np.testing.assert_allclose(np.abs(diffusion_part.mean(axis=0)), 0.0, atol=4 * 0.02 * np.sqrt(0.05 / 1e5))
    kurt = (diffusion_part**4).mean(axis=0) / diffusion_part.var(axis=0) ** 2
    np.testing.assert_allclose(kurt, 3.0, atol=0.1)
    # Jumps: Poisson steps with per-axis rate lambda (axis + synchronous).
    rate = 1.0 - np.exp(-p.total_jump_rate * 0.05)
    np.testing.assert_allclose(tr.jumps.mean(axis=0), rate, rtol=0.07)  # ~2000 jumps per axis: SE 2.2 %
    single = tr.jumps & (np.abs(tr.jump_displacement) > 0)
    # Sizes N(0, sigma_b^2) (a few double jumps inflate slightly: E[k | k >= 1] = 1.01 here).
    np.testing.assert_allclose(
        (tr.jump_displacement**2).sum(axis=0) / tr.jumps.sum(axis=0), p.jump_var * 1.01, rtol=0.08
    )
    assert single.sum() > 0.95 * tr.jumps.sum()
    # Whole-step law: variance (sigma^2 + lambda sigma_b^2) dt.
    np.testing.assert_allclose(e.var(axis=0) / 0.05, p.diffusion + p.total_jump_rate * p.jump_var, rtol=0.08)
    # Synchronous events hit every axis, at sync_rate.
    assert np.all(tr.jumps[tr.synchronous].all(axis=1))
    np.testing.assert_allclose(tr.synchronous.mean(), 1 - np.exp(-p.sync_rate * 0.05), rtol=0.12)
    # The drift is theta (g - x) scaled by the smooth gain in [0, 1].
    gain = tr.drift / (p.theta * (tr.goal[:-1] - traj.x[:-1]))
    ok = np.abs(tr.goal[:-1] - traj.x[:-1]) > 1e-3
    assert gain[ok].min() >= -1e-9 and gain[ok].max() <= 1 + 1e-9


def test_fixed_jumps_have_exact_size():
    s = simulate_operator("tour", rng=2, duration=600.0, jump_dist="fixed", jump_var=0.05**2)
    sizes = np.abs(s.truth.jump_displacement[s.truth.jumps])
    assert np.mean(np.isclose(sizes, 0.05)) > 0.97  # the rest are double jumps: 0 or 0.1


def test_reproducible_from_seed_and_generator():
    a = simulate_operator("two-goal", rng=5)
    b = simulate_operator("two-goal", rng=np.random.default_rng(5))
    c = simulate_operator("two-goal", rng=6)
    assert a.trajectory == b.trajectory
    assert not np.array_equal(a.trajectory.x[:10], c.trajectory.x[:10])


@pytest.mark.parametrize("seed", range(5))
def test_two_goal_is_pick_then_place(seed):
    s = simulate_operator("two-goal", rng=seed, jump_rate=0.0, sync_rate=0.0)
    idx = s.truth.goal_index
    first, second = s.truth.goal_sequence
    assert first != second
    switches = np.flatnonzero(np.diff(idx))
    assert len(switches) == 1 and idx[0] == first and idx[-1] == second
    # The operator reached and dwelt at the first goal before leaving for the second.
    at_switch = s.trajectory.x[switches[0]]
    assert np.linalg.norm(at_switch - s.trajectory.goals[first]) < 0.06
    assert np.linalg.norm(s.trajectory.x[-1] - s.trajectory.goals[second]) < 0.06
    assert s.truth.dwelling[-5:].all()


@pytest.mark.parametrize("seed", range(5))
def test_change_of_mind_switches_mid_reach(seed):
    s = simulate_operator("change-of-mind", rng=seed, jump_rate=0.0, sync_rate=0.0, switch_fraction=0.5)
    a, b = s.truth.goal_sequence
    idx = s.truth.goal_index
    k = int(np.flatnonzero(np.diff(idx))[0]) + 1
    x0, ga = s.trajectory.x[0], s.trajectory.goals[a]
    # At the switch about half of the distance to A is covered, and A was never reached.
    remaining = np.linalg.norm(s.trajectory.x[k] - ga) / np.linalg.norm(ga - x0)
    assert 0.3 < remaining <= 0.5
    assert not s.truth.dwelling[:k].any()
    assert np.linalg.norm(s.trajectory.x[-1] - s.trajectory.goals[b]) < 0.06


def test_single_goal_and_axes():
    for d in (1, 2, 3):
        s = simulate_operator("single-goal", rng=1, n_axes=d)
        assert s.trajectory.n_axes == d and s.trajectory.goals.shape == (3, d)
        assert len(set(s.truth.goal_index.tolist())) == 1
        assert s.truth.jumps.shape == (s.trajectory.n_samples - 1, d)


def test_dropout_and_jitter_give_irregular_sampling_with_aligned_truth():
    s = simulate_operator("tour", rng=3, duration=120.0, dropout=0.2, jitter=0.3)
    dt = s.trajectory.dt
    assert dt.min() < 0.05 * 0.8 and dt.max() > 0.09  # jitter and dropped frames
    n = s.trajectory.n_samples
    assert s.truth.goal.shape == (n, 3) and s.truth.jumps.shape == (n - 1, 3)
    full = simulate_operator("tour", rng=3, duration=120.0, jitter=0.3)
    # Dropping samples merges steps: roughly the same number of jump events survive.
    assert abs(int(s.truth.jumps.sum()) - int(full.truth.jumps.sum())) < 0.25 * full.truth.jumps.sum()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scenario": "three-goal"}, "scenario: expected one of 'single-goal', 'two-goal'"),
        ({"n_axes": 4}, "n_axes: default goals exist for 1 to 3 axes"),
        ({"diffusion": -0.1}, "diffusion: expected non-negative"),
        ({"theta": [1.0, 2.0]}, "theta: expected a scalar or 3 values"),
        ({"rng": "seed"}, "rng: expected None, an int seed or a numpy Generator"),
        ({"dt": 0.0}, "dt: expected a finite positive number"),
        ({"goals": [[0.1, 0.2, 0.3]], "scenario": "two-goal"}, "needs at least 2 known goals"),
        ({"goal_sequence": [0, 7]}, "goal_sequence: expected indices into 3 goals"),
        ({"jump_dist": "cauchy"}, "jump_dist: expected one of 'normal', 'fixed'"),
        ({"dropout": 0.9}, r"dropout: expected a number in \[0, 0.5\]"),
    ],
)
def test_bad_parameters(kwargs, match):
    kwargs = {"scenario": "two-goal", **kwargs}
    with pytest.raises(PsychicError, match=match):
        simulate_operator(kwargs.pop("scenario"), **kwargs)
