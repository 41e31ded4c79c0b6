"""Goal tracker (work in progress for the goal-inference issue): the properties that hold today."""

import numpy as np
import pytest

from psychic import PsychicError, Trajectory, simulate_operator
from psychic.goals import GoalTracker
from psychic.settle import settledness


def test_disc_discovers_an_unlisted_settled_goal():
    """Pick at A, place at B with B left out of the known goals: one discovered goal, within 3 cm of B."""
    for seed in range(10):
        s = simulate_operator("two-goal", rng=seed, duration=15.0)
        hidden = s.truth.goal_sequence[1]
        goals = s.trajectory.goals
        traj = Trajectory(s.trajectory.t, s.trajectory.x, goals=np.delete(goals, hidden, axis=0))
        gt = GoalTracker("disc").fit(traj)
        assert gt.discovered_.shape == (1, 3), gt.discovered_
        assert np.linalg.norm(gt.discovered_[0] - goals[hidden]) < 0.03
        # The settled stay at the listed goal A is not "discovered".
        assert np.min(np.linalg.norm(gt.discovered_ - goals[s.truth.goal_sequence[0]], axis=1)) > 0.1


def test_settledness_separates_dwelling_from_reaching():
    """10 tours of 60 s: 83-94 % of dwelling samples settled, 63-69 % of reaching ones moving."""
    for seed in range(5):
        s = simulate_operator("tour", rng=seed, duration=60.0)
        S = settledness(s.trajectory)
        tr = s.truth
        assert np.all((S >= 0) & (S <= 1))
        reaching = ~tr.dwelling & ~tr.hesitating & (np.linalg.norm(s.trajectory.x - tr.goal, axis=1) > 0.08)
        assert np.mean(S[tr.dwelling] > 0.5) > 0.8
        assert np.mean(S[reaching] < 0.5) > 0.6


def test_nn_and_det_return_known_goals():
    s = simulate_operator("two-goal", rng=3, duration=15.0)
    for mode in ("nn", "det"):
        gt = GoalTracker(mode).fit(s.trajectory)
        assert set(np.unique(gt.goal_index_)) <= {0, 1, 2}
        np.testing.assert_array_equal(gt.goal_, s.trajectory.goals[gt.goal_index_])
        assert gt.accuracy(s.truth.goal_index) > 0.85


def test_bad_input():
    s = simulate_operator("two-goal", rng=3, duration=15.0)
    bare = Trajectory(s.trajectory.t, s.trajectory.x)
    with pytest.raises(PsychicError, match="needs known goals"):
        GoalTracker("det").fit(bare)
    with pytest.raises(PsychicError, match="mode: expected one of 'nn', 'det', 'disc'"):
        GoalTracker("bayes").fit(s.trajectory)
    with pytest.raises(PsychicError, match="xi: expected four non-negative"):
        GoalTracker(xi=(1.0, -1.0, 1.0, 1.0)).fit(s.trajectory)
    assert GoalTracker("disc").fit(bare).goal_index_.min() == -1


def test_det_beats_nn_on_two_goal_records(sim):
    """20 default two-goal records (pick, place; 0.2 s drift onset, hesitations). Measured:
    accuracy det 0.909, NN 0.836 (det better on all 20); mean post-switch latency (goal_metrics,
    hold 0.25 s) det 0.300 s, NN 0.605 s (det faster on all 20), none missed."""
    from psychic.goal_metrics import goal_metrics

    acc = {"det": [], "nn": []}
    latency = {"det": [], "nn": []}
    for seed in range(20):
        s = sim("two-goal", seed)
        for mode in ("det", "nn"):
            gt = GoalTracker(mode).fit(s.trajectory)
            m = goal_metrics(s.trajectory.t, gt.goal_index_, s.truth.goal_index)
            assert m.accuracy == gt.accuracy(s.truth.goal_index) and m.n_changes == 1
            acc[mode].append(m.accuracy)
            latency[mode].append(m.latencies[1])
            assert not m.censored[1]
    det, nn = np.array(acc["det"]), np.array(acc["nn"])
    assert det.mean() >= nn.mean() + 0.05, (det.mean(), nn.mean())
    assert np.sum(det > nn) >= 18
    lat_det, lat_nn = np.array(latency["det"]), np.array(latency["nn"])
    assert lat_det.mean() <= lat_nn.mean() - 0.2, (lat_det.mean(), lat_nn.mean())
    assert np.sum(lat_det < lat_nn) >= 18


def test_bounded_dynamic_goal_and_its_fit(sim):
    """The run-ahead bounded by the reach the hand's velocity implies (|g - X| <= max(|v|,
    speed_floor) / theta): on 10 default two-goal records the dynamic goal's largest distance from
    the hand is 0.11-0.22 m (1.08-1.23 m unbounded) and the intended goal's one-step RSS from it
    30.3 m² (402.0 m² unbounded, over 1013 steps). Fitting the xi by SINDy on 10 other records
    (measured xi (104.1, 2.1, 0, 0)) no longer lowers it: 31.1 m² held out, 35.7 against 34.2 m²
    in sample; the fit's linear terms do not see the bound."""
    from psychic import JumpDetector, fit_goal_dynamics
    from psychic.goals import DEFAULT_XI, goal_inputs, integrate_goal

    def pairs(seeds):
        return [(sim("two-goal", s).trajectory, sim("two-goal", s).truth.goal) for s in seeds]

    train, test = pairs(range(10)), pairs(range(100, 110))
    rss_bounded = rss_free = 0.0
    for traj, ref in test:
        det = JumpDetector().fit(traj)
        inp = goal_inputs(traj, 0.5, det.jumps_, det.jump_std_)
        free = inp._replace(belief=inp.belief._replace(reach=np.full(traj.n_samples, np.inf)))
        g, g_free = (
            integrate_goal(inp, np.array(DEFAULT_XI), 0.1),
            integrate_goal(free, np.array(DEFAULT_XI), 0.1),
        )
        ahead = np.linalg.norm(g - traj.x, axis=1)
        assert np.all(ahead <= inp.belief.reach + 1e-12) and ahead.max() <= 0.25, ahead.max()
        assert np.linalg.norm(g_free - traj.x, axis=1).max() >= 1.0
        rss_bounded += float(np.sum((g[1:] - ref[1:]) ** 2))
        rss_free += float(np.sum((g_free[1:] - ref[1:]) ** 2))
    fit = fit_goal_dynamics(train, test)
    assert fit.n_steps == sum(traj.n_samples - 1 for traj, _ in test)
    assert fit.rss_equal == pytest.approx(rss_bounded, rel=1e-12)
    assert rss_bounded <= 0.1 * rss_free, (rss_bounded, rss_free)
    np.testing.assert_array_equal(fit.xi_used, np.maximum(fit.xi, 0.0))
    assert abs(fit.rss_fitted / fit.rss_equal - 1.0) <= 0.1, (fit.xi, fit.rss_fitted, fit.rss_equal)
    own = fit_goal_dynamics(train)
    assert own.rss_fitted <= 1.1 * own.rss_equal


def test_goal_step_equals_the_numpy_reference_bitwise():
    """Eq 13's step in Python floats against the same step in numpy arrays, 4000 random cases: 1
    to 9 axes, none or 1 to 5 known goals, settled or moving, with or without a jump push, the
    reach bound and a workspace box, numpy or Python scalars: the same bits. Also the proximity
    weights against numpy's softmax of the distances."""
    from psychic.goal_motion import goal_step, goal_step_reference, goal_weights

    rng = np.random.default_rng(0)
    bound = 0
    for case in range(4000):
        dim = int(rng.integers(1, 10))
        goals = None if case % 6 == 0 else rng.normal(scale=0.3, size=(int(rng.integers(1, 6)), dim))
        g, x = rng.normal(scale=0.3, size=dim), rng.normal(scale=0.3, size=dim)
        v = rng.normal(size=dim)
        v_dir = v / np.linalg.norm(v)
        s_set = float(rng.choice([0.0, 1.0, rng.random()]))
        leap = float(rng.choice([0.0, rng.exponential(0.05)]))
        xi = rng.uniform(0.0, 10.0, 4)
        reach = float(rng.choice([np.inf, rng.exponential(0.1)]))
        box = None if case % 3 else np.array([np.full(dim, -0.2), np.full(dim, 0.25)])
        dt = rng.uniform(0.01, 0.1)
        if case % 2:  # the offline tracker passes numpy scalars
            s_set, leap, dt = np.float64(s_set), np.float64(leap), np.float64(dt)
        args = (g, x, v_dir, s_set, leap, goals, xi, 0.1, dt, reach, box)
        ours, ref = goal_step(*args), goal_step_reference(*args)
        assert ours.tobytes() == ref.tobytes(), (case, ours, ref)
        bound += bool(np.linalg.norm(ref - x) >= reach * (1 - 1e-12))
        if goals is not None:
            weights = goal_weights(g, goals, 0.1)
            assert goal_step(*args, weights).tobytes() == ref.tobytes()
            dist = np.linalg.norm(g - goals, axis=1)
            w = np.exp(-(dist - dist.min()) / 0.1)
            assert weights.tobytes() == (w / w.sum()).tobytes()
    assert bound >= 200  # the reach bound was active in many cases
