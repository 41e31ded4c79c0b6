"""Bayesian goal posterior (Dragan & Srinivasa 2013) and goal-inference metrics."""

import numpy as np
import pytest

from psychic import InsufficientDataError, NotFittedError, Trajectory, ValidationError
from psychic.goal_metrics import (
    BayesianGoalFilter,
    BayesianGoalPosterior,
    accuracy_curve,
    discovery_distance,
    goal_metrics,
)
from psychic.synthetic import default_goals
from psychic.trajectory import nearest_goal_index

START = np.array([0.0, 0.0, 0.25])  # the simulator's default start, metres


def _line(goal: np.ndarray, n: int = 101) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return START + s * (goal - START)


def _reference(x: np.ndarray, origin: np.ndarray, goals: np.ndarray, beta: float, prior) -> np.ndarray:
    """The formula term by term: P(g) exp(-C*(x_t -> g)) / exp(-C*(x_0 -> g)), then normalised."""
    post = np.empty((len(x), len(goals)))
    for i in range(len(x)):
        for k, g in enumerate(goals):
            post[i, k] = (
                prior[k]
                * np.exp(-beta * np.linalg.norm(g - x[i]))
                / np.exp(-beta * np.linalg.norm(g - origin[i]))
            )
        post[i] /= post[i].sum()
    return post


# --------------------------------------------------------------------------------------- posterior
def test_straight_reach_posterior_rises_monotonically():
    """Default beta = 20 /m, the simulator's table-top goals. Reaching goal 0 (0.44 m away) the
    posterior rises strictly and is 0.9982 at half way (>= 0.99 from 39 % of the way on). The shorter
    reaches are less decisive at half way: goal 1 (0.35 m) 0.954, goal 2 (0.32 m) 0.929."""
    goals = default_goals()
    x = _line(goals[0])
    traj = Trajectory(np.arange(len(x)) * 0.05, x, goals=goals)
    p = BayesianGoalPosterior().fit(traj).posterior_
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.diff(p[:, 0]) > 0)
    assert p[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    assert np.all(p[50:, 0] > 0.99)
    assert p[50, 0] == pytest.approx(0.99824, abs=1e-5)
    for k, at_half in ((1, 0.95386), (2, 0.92874)):
        pk = BayesianGoalPosterior().fit(Trajectory(traj.t, _line(goals[k]), goals=goals)).posterior_[:, k]
        assert np.all(np.diff(pk) > 0)
        assert pk[50] == pytest.approx(at_half, abs=1e-5)


def test_closed_form_two_goals_on_a_line():
    """Goals at 0 and 1 m, hand between them: log P0 - log P1 = log(p0/p1) - 2 beta (x - x0)."""
    beta, prior, x0 = 3.0, np.array([0.25, 0.75]), 0.4
    x = np.array([0.4, 0.3, 0.55, 0.9, 0.05, 0.999])
    traj = Trajectory(np.arange(6) * 0.1, x[:, None], goals=[[0.0], [1.0]])
    p = BayesianGoalPosterior(beta=beta, prior=prior).fit(traj).posterior_
    want = 1.0 / (1.0 + (prior[1] / prior[0]) * np.exp(2 * beta * (x - x0)))
    np.testing.assert_allclose(p[:, 0], want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(p[:, 1], 1 - want, rtol=0, atol=1e-12)
    # Unnormalised prior weights are normalised; the hand outside the segment uses |.| as written.
    x_out = np.array([[0.4], [-0.5], [1.7], [2.0]])
    traj = Trajectory(np.arange(4) * 0.1, x_out, goals=[[0.0], [1.0]])
    p = BayesianGoalPosterior(beta=beta, prior=[1.0, 3.0]).fit(traj).posterior_
    ref = _reference(x_out, np.repeat(x_out[:1], 4, axis=0), np.array([[0.0], [1.0]]), beta, prior)
    np.testing.assert_allclose(p, ref, rtol=0, atol=1e-12)


def test_window_uses_the_sample_window_seconds_earlier(sim):
    s = sim("change-of-mind", 2, jitter=0.3)
    traj = s.trajectory
    est = BayesianGoalPosterior(beta=15.0, prior=[0.2, 0.3, 0.5], window_s=0.7).fit(traj)
    j = np.array([max(np.flatnonzero(traj.t <= ti - 0.7), default=0) for ti in traj.t])
    ref = _reference(traj.x, traj.x[j], traj.goals, 15.0, [0.2, 0.3, 0.5])
    np.testing.assert_allclose(est.posterior_, ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(est.goal_, traj.goals[est.goal_index_])
    assert est.n_switches_ == np.count_nonzero(np.diff(est.goal_index_))


def test_window_at_rest_returns_the_prior():
    """Our sliding-origin variant: a hand still for longer than the window carries no evidence."""
    goals = default_goals()
    x = np.vstack([_line(goals[1], 21), np.repeat(goals[1][None], 40, axis=0)])
    traj = Trajectory(np.arange(len(x)) * 0.05, x, goals=goals)
    prior = np.array([0.5, 0.2, 0.3])
    p = BayesianGoalPosterior(prior=prior, window_s=1.0).fit(traj).posterior_
    np.testing.assert_allclose(p[-15:], np.tile(prior, (15, 1)), rtol=0, atol=1e-15)
    assert BayesianGoalPosterior(prior=prior).fit(traj).posterior_[-1, 1] > 0.99  # the published form


def test_invariant_to_translation_rotation_and_goal_permutation(sim):
    s = sim("two-goal", 4)
    traj = s.trajectory
    prior = np.array([0.5, 0.3, 0.2])
    for window in (None, 0.8):
        p = BayesianGoalPosterior(prior=prior, window_s=window).fit(traj).posterior_
        shift = np.array([1.3, -7.0, 0.4])
        q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
        moved = Trajectory(traj.t, traj.x @ q.T + shift, goals=traj.goals @ q.T + shift)
        pm = BayesianGoalPosterior(prior=prior, window_s=window).fit(moved).posterior_
        np.testing.assert_allclose(pm, p, rtol=0, atol=1e-12)
        perm = np.array([2, 0, 1])
        pp = BayesianGoalPosterior(prior=prior[perm], window_s=window).fit(traj, goals=traj.goals[perm])
        np.testing.assert_allclose(pp.posterior_, p[:, perm], rtol=0, atol=1e-12)


@pytest.mark.parametrize("window", [None, 0.5, 1.0])
def test_streaming_equals_batch(sim, window):
    s = sim("tour", 1, duration=20.0, jitter=0.4)
    traj = s.trajectory
    batch = BayesianGoalPosterior(beta=25.0, prior=[1, 2, 3], window_s=window).fit(traj).posterior_
    filt = BayesianGoalFilter(traj.goals, beta=25.0, prior=[1, 2, 3], window_s=window)
    stream = np.array([filt.update(ti, xi) for ti, xi in zip(traj.t, traj.x, strict=True)])
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-12)
    filt.reset()  # a new record; and a caller reusing one buffer for every sample
    buf, stream = np.empty(3), []
    for ti, xi in zip(traj.t, traj.x, strict=True):
        buf[:] = xi
        stream.append(filt.update(ti, buf))
    np.testing.assert_allclose(np.array(stream), batch, rtol=0, atol=1e-12)
    if window is not None:  # the deque holds about window / dt samples, not the record
        filt.reset()
        for ti, xi in zip(traj.t, traj.x, strict=True):
            filt.update(ti, xi)
        assert len(filt._buf) <= window / (0.6 * 0.05) + 2


def test_huge_distances_do_not_overflow():
    """Goals 1 km apart: log-odds of order beta * 1e3 = 2e4 would overflow exp; logsumexp does not."""
    goals = np.array([[0.0, 0.0], [1e3, 0.0], [0.0, -1e3]])
    x = np.array([[0.0, 0.0], [600.0, 10.0], [1e3, 0.0], [-1e3, 1e3]])
    traj = Trajectory(np.arange(4) * 0.05, x, goals=goals)
    p = BayesianGoalPosterior(prior=[0.0, 1.0, 1.0]).fit(traj).posterior_
    assert np.all(np.isfinite(p))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(p[:, 0], 0.0)  # zero prior rules goal 0 out
    np.testing.assert_allclose(p[2], [0.0, 1.0, 0.0], atol=1e-12)
    f = BayesianGoalFilter(goals, window_s=0.05)
    assert np.all(np.isfinite([f.update(ti, xi) for ti, xi in zip(traj.t, x, strict=True)]))


def test_two_goal_records_windowed_beats_nearest_goal(sim):
    """20 pick-and-place records (default duration: each ends after its 1 s dwell at the place).
    Measured mean accuracy: windowed (1 s) Bayes 0.941 (worst record 0.816), full-origin Bayes 0.860,
    NN 0.836 (worst 0.790). Latency after the pick-to-place change: windowed 0.18 s, full-origin
    0.63 s, NN 0.61 s; from the record start 0.11 s for both Bayes forms and 0.24 s for NN. Beta does
    not change these (the argmax of a uniform-prior posterior does not depend on beta)."""
    acc = {"win": [], "full": [], "nn": []}
    lat = {"win": [], "full": [], "nn": []}
    for seed in range(20):
        s = sim("two-goal", seed)
        traj, truth = s.trajectory, s.truth
        preds = {
            "win": BayesianGoalPosterior(window_s=1.0).fit(traj).goal_index_,
            "full": BayesianGoalPosterior().fit(traj).goal_index_,
            "nn": nearest_goal_index(traj.x, traj.goals),
        }
        for key, pred in preds.items():
            m = goal_metrics(traj.t, pred, truth.goal_index)
            assert m.n_changes == 1 and m.n_missed == 0
            acc[key].append(m.accuracy)
            lat[key].append(m.latencies)
    mean = {k: float(np.mean(v)) for k, v in acc.items()}
    lat_mean = {k: np.mean(v, axis=0) for k, v in lat.items()}
    assert mean["win"] >= 0.93
    assert min(acc["win"]) >= 0.80
    assert mean["win"] - mean["nn"] >= 0.09
    assert mean["full"] == pytest.approx(0.860, abs=0.01)
    assert mean["nn"] == pytest.approx(0.836, abs=0.01)
    assert lat_mean["win"][1] <= 0.22
    assert lat_mean["nn"][1] >= 2.5 * lat_mean["win"][1]
    assert lat_mean["win"][0] <= lat_mean["nn"][0] - 0.1


# ----------------------------------------------------------------------------------------- metrics
T30 = np.arange(30) * 0.1
TRUE30 = np.repeat([0, 1, 2], 10)
PRED30 = np.concatenate(
    [[1, 1, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 1, 2, 1, 1, 1, 1, 1], [2, 2, 0, 0, 0, 0, 0, 2, 2, 1]]
)


def test_metrics_hand_built_sequence():
    m = goal_metrics(T30, PRED30, TRUE30)
    assert m.accuracy == pytest.approx(18 / 30, abs=1e-15)
    assert m.n_scored == 30
    # segment 0 locks on at 0.2 s; segment 1 at 1.5 s (the lone hit at 1.3 s lasts < 0.25 s);
    # segment 2 never holds for 0.25 s: censored at the record end, 2.9 - 2.0 s.
    np.testing.assert_allclose(m.latencies, [0.2, 0.5, 0.9], atol=1e-12)
    np.testing.assert_array_equal(m.censored, [False, False, True])
    assert m.mean_latency == pytest.approx(1.6 / 3, abs=1e-12)
    assert (m.n_missed, m.n_changes) == (1, 2)
    # switches at 0.2 (to 0, right), 1.3 (to 1, right), 1.4 (to 2, wrong), 1.5 (right), 2.0 (right),
    # 2.2 (to 0, wrong), 2.7 (right), 2.9 (to 1, wrong)
    assert (m.n_switches, m.false_switches) == (8, 3)
    m0 = goal_metrics(T30, PRED30, TRUE30, hold=0.0)
    np.testing.assert_allclose(m0.latencies, [0.2, 0.3, 0.0], atol=1e-12)
    assert m0.n_missed == 0


def test_metrics_settle_and_censoring_at_a_change():
    m = goal_metrics(T30, PRED30, TRUE30, settle=0.3)
    assert m.n_scored == 21 and m.accuracy == pytest.approx(15 / 21, abs=1e-15)
    # Never right before the change at 0.5 s: censored at the change, not at the record end.
    m = goal_metrics(np.arange(10) * 0.1, [1] * 10, [0] * 5 + [1] * 5)
    np.testing.assert_allclose(m.latencies, [0.5, 0.0], atol=1e-12)
    np.testing.assert_array_equal(m.censored, [True, False])
    assert (m.n_switches, m.false_switches, m.accuracy) == (0, 0, 0.5)
    # -1 (unknown / discovered) matches only a true -1
    m = goal_metrics([0.0, 1.0, 2.0, 3.0], [-1, 0, 0, -1], [-1, -1, 0, 0], hold=0.0)
    assert m.accuracy == 0.5 and (m.n_switches, m.false_switches) == (2, 2)  # both land on a wrong goal
    with pytest.raises(ValidationError, match="settle"):
        goal_metrics(T30, PRED30, TRUE30, settle=1.5)


def test_accuracy_curve():
    t = np.arange(10.0)
    true = np.zeros(10, dtype=int)
    pred = np.array([0, 0, 0, 0, 0, 1, 0, 1, 1, 0])
    centre, acc = accuracy_curve(t, pred, true, n_bins=2)
    np.testing.assert_allclose(centre, [0.25, 0.75])
    np.testing.assert_allclose(acc, [1.0, 0.4], atol=1e-15)
    # The same record at twice the rate and another duration gives the same curve (normalised time).
    t2 = np.arange(20) * 0.35
    np.testing.assert_allclose(accuracy_curve(t2, np.repeat(pred, 2), np.repeat(true, 2), 2).accuracy, acc)
    with pytest.raises(InsufficientDataError, match="n_bins"):
        accuracy_curve([0.0, 0.1, 0.2, 10.0], [0, 0, 0, 0], [0, 0, 0, 0], n_bins=4)


def test_discovery_distance():
    true = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    disc = np.array([[0.03, 0.04], [1.0, 0.5], [5.0, 5.0]])
    r = discovery_distance(disc, true, radius=0.6)
    np.testing.assert_allclose(r.to_discovered, [0.05, 0.5, np.sqrt(3.25)], atol=1e-12)
    np.testing.assert_allclose(r.to_true, [0.05, 0.5, np.sqrt(34.0)], atol=1e-12)
    np.testing.assert_array_equal(r.found, [True, True, False])
    assert (r.n_missed, r.n_spurious) == (1, 1)
    for none in (np.empty((0, 2)), []):
        r = discovery_distance(none, true)
        assert (r.n_missed, r.n_spurious, r.to_true.shape) == (3, 0, (0,))
        assert not r.found.any() and np.all(np.isfinite(r.to_discovered))


def test_errors_name_the_argument(sim):
    t = np.arange(5) * 0.1
    with pytest.raises(ValidationError, match="predicted_index: expected 5"):
        goal_metrics(t, [0, 0, 0, 0], [0] * 5)
    with pytest.raises(ValidationError, match="true_index: expected 5"):
        goal_metrics(t, [0] * 5, [0] * 6)
    with pytest.raises(ValidationError, match="predicted_index: expected integer"):
        goal_metrics(t, [0, 0.5, 0, 0, 0], [0] * 5)
    with pytest.raises(ValidationError, match="true_index"):
        accuracy_curve(t, [0] * 5, [0] * 4)
    with pytest.raises(ValidationError, match="hold"):
        goal_metrics(t, [0] * 5, [0] * 5, hold=-1.0)
    with pytest.raises(ValidationError, match="discovered: expected shape"):
        discovery_distance(np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(ValidationError, match="true_goals"):
        discovery_distance(np.zeros((2, 2)), np.zeros((0, 2)))
    traj = sim("two-goal", 0).trajectory
    with pytest.raises(ValidationError, match="goals: expected shape"):
        BayesianGoalPosterior().fit(traj, goals=np.zeros((3, 2)))
    with pytest.raises(ValidationError, match="goals: the posterior needs known goals"):
        BayesianGoalPosterior().fit(Trajectory(traj.t, traj.x))
    with pytest.raises(ValidationError, match="prior"):
        BayesianGoalPosterior(prior=[1.0, 2.0]).fit(traj)
    with pytest.raises(ValidationError, match="prior"):
        BayesianGoalPosterior(prior=[-1.0, 2.0, 1.0]).fit(traj)
    with pytest.raises(ValidationError, match="beta"):
        BayesianGoalPosterior(beta=0.0).fit(traj)
    with pytest.raises(ValidationError, match="window"):
        BayesianGoalPosterior(window_s=0.0).fit(traj)
    with pytest.raises(ValidationError, match="traj"):
        BayesianGoalPosterior().fit(traj.x)
    with pytest.raises(NotFittedError):
        BayesianGoalPosterior().accuracy(np.zeros(traj.n_samples))
    est = BayesianGoalPosterior(window_s=1.0)
    assert est.clone().get_params() == {"beta": 20.0, "prior": None, "window_s": 1.0}
    f = BayesianGoalFilter(traj.goals)
    f.update(0.0, traj.x[0])
    with pytest.raises(ValidationError, match="t: must be strictly increasing"):
        f.update(0.0, traj.x[1])
    with pytest.raises(ValidationError, match="x: expected shape"):
        f.update(0.1, traj.x[1, :2])
