"""The calibrated goal belief: its likelihood against numerical integration, the behaviour its
design promises (calm at rest, evidence from motion and from rest at a goal), invariances, the
core shared offline and online, and the reliability table against a slow reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from psychic import GoalTracker, JumpDetector, OnlineInference, PsychicError, Trajectory
from psychic.goal_belief import GoalBelief, belief_track, log_evidence, log_evidence_floats, logaddexp
from psychic.goal_calibration import reliability

DT = 0.05
STEP_STD = 0.02 * math.sqrt(DT)  # per-step diffusion standard deviation (sigma 0.02 m/sqrt(s))
GOALS = np.array([[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3]])


def _reference_log_evidence(x, v, s, goals, theta):
    """The density of v (D,) under each goal by quadrature over the speed u: (1 - 0.1) U[0, c] +
    0.1 U[0, 4 c] along the goal's direction, N(0, s^2 I) noise; a goal at the hand allows u = 0."""
    out = []
    for g in goals:
        r = g - x
        dist = np.linalg.norm(r)
        c = theta * dist
        if dist == 0:
            out.append(np.sum(stats.norm.logpdf(v, 0.0, s)))
            continue
        e = r / dist

        def dens(u, v=v, e=e):
            return float(np.prod(stats.norm.pdf(v - u * e, 0.0, s)))

        near = integrate.quad(dens, 0.0, c, epsabs=0, epsrel=1e-11, limit=200)[0] / c
        fast = integrate.quad(dens, 0.0, 4 * c, epsabs=0, epsrel=1e-11, limit=200)[0] / (4 * c)
        out.append(math.log(0.9 * near + 0.1 * fast))
    return np.array(out)


@pytest.mark.parametrize(
    ("x", "v"),
    [
        ([0.0, 0.0], [0.0, 0.0]),  # at rest between the goals
        ([0.1, 0.05], [0.4, -0.1]),  # moving toward goal 0
        ([0.29, 0.0], [0.02, 0.01]),  # near goal 0, slow
        ([0.0, 0.0], [1.5, 0.0]),  # faster than the linear drift allows toward goal 0
    ],
)
def test_log_evidence_equals_quadrature(x, v):
    """Up to a constant shared by the goals (the noise normalisation across the direction), the
    closed form equals numerical integration: the differences between goals agree to 1e-7."""
    x, v = np.asarray(x, float), np.asarray(v, float)
    ours = log_evidence(x, v, 0.06, GOALS, 4.0)
    ref = _reference_log_evidence(x, v, 0.06, GOALS, 4.0)
    # ours leaves out the (D - 1)-dimensional normal constant of the perpendicular noise
    np.testing.assert_allclose(ours - ours[0], ref - ref[0], rtol=0, atol=1e-7)


def test_log_evidence_at_a_goal_is_the_still_density():
    """A goal at the hand: the density is that of zero velocity plus noise, exactly."""
    x = GOALS[1].copy()
    v = np.array([0.03, -0.02])
    ours = log_evidence(x, v, 0.05, GOALS, 4.0)
    ref = _reference_log_evidence(x, v, 0.05, GOALS, 4.0)
    np.testing.assert_allclose(ours[1] - ours[0], ref[1] - ref[0], atol=1e-7)


def _stream(x, goals=GOALS, jumps=None, **kw):
    n = x.shape[0]
    jumps = np.zeros((n - 1, x.shape[1]), bool) if jumps is None else jumps
    return belief_track(x, np.full(n - 1, DT), jumps, goals, **kw)


def _noise(rng, n, scale=STEP_STD):
    return np.concatenate([np.zeros((1, 2)), np.cumsum(scale * rng.standard_normal((n - 1, 2)), axis=0)])


def test_rest_at_a_goal_is_evidence_for_it():
    """A hand resting on goal 1 with diffusion noise (sigma 0.02 m/sqrt(s)): from 0.5 s on goal 1
    holds at least 0.9 and the others under 0.05 (measured 0.94 at 0.5 s, 0.94-0.97 after)."""
    rng = np.random.default_rng(1)
    x = GOALS[1] + _noise(rng, 101)
    p = _stream(x).probs
    assert p[10:, 1].min() >= 0.9, p[10:, 1].min()
    assert np.delete(p[10:], 1, axis=1).max() < 0.05


def test_tremor_is_not_evidence():
    """A hand held between the goals with a tremor (5 mm at 8 Hz to 2 cm at 5 Hz, elliptical, and
    a little diffusion), 10 s each, ten phases: no goal passes 0.6 (measured at most 0.58; the
    prior is 1/3, and the nearest goal gains a little: a distant goal spreads its density over
    more speeds)."""
    t = np.arange(201) * DT
    for amp, freq in ((0.005, 8.0), (0.01, 6.0), (0.02, 5.0)):
        for seed in range(10):
            rng = np.random.default_rng(seed)
            phase = rng.uniform(0.0, 2 * np.pi)
            wave = np.column_stack(
                [np.sin(2 * np.pi * freq * t + phase), 0.5 * np.sin(2 * np.pi * freq * t + phase + 1.3)]
            )
            x = np.array([0.0, 0.05]) + amp * wave + _noise(rng, 201, scale=0.1 * STEP_STD)
            assert _stream(x).probs.max() <= 0.6, (amp, freq, seed)


def test_motion_toward_a_goal_is_evidence_for_it():
    """A linear drift toward goal 2 at theta 2.5/s from the origin (equidistant from all three
    goals): goal 2 passes 0.8 after 0.2 s (measured: the fourth step, the first with evidence)
    and the majority label moves to it and stays."""
    rng = np.random.default_rng(3)
    x = np.zeros((61, 2))
    for i in range(60):
        x[i + 1] = x[i] + 2.5 * (GOALS[2] - x[i]) * DT + STEP_STD * rng.standard_normal(2)
    track = _stream(x)
    first = int(np.argmax(track.probs[:, 2] >= 0.8))
    assert 0 < first <= 5 and np.all(track.probs[first:, 2] >= 0.8), first
    assert np.all(track.index[first:] == 2)
    assert track.index[0] == int(np.argmin(np.linalg.norm(GOALS - x[0], axis=1)))


def test_flagged_jumps_are_not_motion():
    """A 3 cm jump toward goal 0 of a hand resting between the goals, five seeds: unflagged it
    moves goal 0's probability by 0.40-0.59; flagged it leaves the window and moves it by at most
    0.13 (through the hand's new position), and not at all before the jump."""
    for seed in range(5):
        x = np.array([0.0, 0.05]) + _noise(np.random.default_rng(seed), 61)
        base = _stream(x).probs[:, 0]
        moved = x.copy()
        moved[31:] += np.array([0.03, 0.0])
        jumps = np.zeros((60, 2), bool)
        jumps[30] = True
        free, flagged = _stream(moved).probs[:, 0], _stream(moved, jumps=jumps).probs[:, 0]
        assert np.max(np.abs(free - base)) >= 0.35
        np.testing.assert_array_equal(flagged[:31], base[:31])
        assert np.max(np.abs(flagged - base)) <= 0.15, (seed, np.max(np.abs(flagged - base)))


def test_invariance_to_translation_and_goal_order():
    rng = np.random.default_rng(4)
    x = np.zeros((61, 2))
    for i in range(60):
        x[i + 1] = x[i] + 2.0 * (GOALS[0] - x[i]) * DT + STEP_STD * rng.standard_normal(2)
    p = _stream(x).probs
    shift = np.array([1.5, -0.7])
    np.testing.assert_allclose(_stream(x + shift, GOALS + shift).probs, p, rtol=0, atol=1e-9)
    order = [2, 0, 1]
    np.testing.assert_allclose(_stream(x, GOALS[order]).probs, p[:, order], rtol=0, atol=1e-12)
    # and the probabilities are a distribution at every sample
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)


def test_offline_and_online_share_the_core(sim):
    """GoalTracker.goal_probs_ is belief_track on its jump flags; OnlineInference.goal_probs is the
    same core on the streaming jump test's flags (bitwise equal to belief_track on those)."""
    s = sim("two-goal", 3)
    traj = s.trajectory
    det = JumpDetector().fit(traj)
    gt = GoalTracker("det", jumps=det.jumps_, jump_std=det.jump_std_).fit(traj)
    ref = belief_track(traj.x, traj.dt, det.jumps_, traj.goals)
    np.testing.assert_array_equal(gt.goal_probs_, ref.probs)
    np.testing.assert_array_equal(gt.goal_index_, ref.index)
    beliefs = OnlineInference(DT, traj.goals, "det").run(traj)
    flags = np.array([b.jump for b in beliefs[1:]])
    online = belief_track(traj.x, traj.dt, flags, traj.goals)
    np.testing.assert_array_equal(np.array([b.goal_probs for b in beliefs]), online.probs)
    np.testing.assert_array_equal([b.goal_index for b in beliefs], online.index)


# ------------------------------------------------------------- Python floats against numpy
def _numpy_belief_track(x, dt, jumps, goals, theta=4.0, hazard=1.0, evidence_s=0.25, speed_floor=0.05):
    """The goal belief written with numpy arrays throughout (log_evidence, np.logaddexp, np.mean),
    step for step as GoalBelief: the reference for its Python-float state."""
    from collections import deque

    from psychic.settle import SortedWindow

    n, dim = x.shape
    k = goals.shape[0]
    logp = np.full(k, -math.log(k))
    index = int(np.argmin(np.sum((goals - x[0]) ** 2, axis=1)))
    steps, total, time, now, prev = deque(), np.zeros(dim), 0.0, 0.0, None
    noise = [SortedWindow(200) for _ in range(dim)]
    probs, labels, reach = [np.exp(logp)], [index], [speed_floor / theta]
    for i in range(n - 1):
        d, step, jump = x[i + 1] - x[i], float(dt[i]), bool(jumps[i].any())
        now += step
        if not jump:
            if prev is not None:
                q = (d - prev[0]) ** 2 / (step + prev[1])
                for a, w in enumerate(noise):
                    w.push(float(q[a]))
            prev = (d, step)
            steps.append((now, step, d))
            total = total + d
            time += step
        while len(steps) > 1 and steps[0][0] <= now - evidence_s + 1e-9:
            _, old_dt, old = steps.popleft()
            total = total - old
            time -= old_dt
        v = total / time if time > 0 else np.zeros(dim)
        h = -math.expm1(-hazard * step)
        lp = np.logaddexp(-hazard * step + logp, math.log(h / k))
        if time > 0 and len(noise[0]) >= 3:
            var = (
                float(np.mean([w.median() for w in noise])) / 0.454936423119572 if len(noise[0]) >= 5 else 0.0
            )
            s = math.sqrt(var / time + speed_floor**2)
            lp = lp + min(step / evidence_s, 1.0) * log_evidence(x[i + 1], v, s, goals, theta)
        top = float(np.max(lp))
        logp = lp - (top + math.log(float(np.sum(np.exp(lp - top)))))
        best = int(np.argmax(logp))
        if best != index and logp[best] > math.log(0.5):
            index = best
        probs.append(np.exp(logp))
        labels.append(index)
        reach.append(max(math.sqrt(float(v @ v)), speed_floor) / theta)
    return np.array(probs), np.array(labels), np.array(reach)


def test_log_evidence_floats_is_log_evidence_bitwise():
    """The Python-float likelihood against the numpy one on 3000 random cases: 1 to 5 goals on
    1 to 4 axes, the hand on a goal, at rest or faster than the drift allows, noise 1e-4 to 1
    m/s: the same bits."""
    rng = np.random.default_rng(0)
    for case in range(3000):
        k, dim = int(rng.integers(1, 6)), int(rng.integers(1, 5))
        goals = rng.normal(scale=0.3, size=(k, dim))
        x = goals[rng.integers(k)].copy() if case % 7 == 0 else rng.normal(scale=0.3, size=dim)
        v = np.zeros(dim) if case % 5 == 0 else rng.normal(scale=10 ** rng.uniform(-3, 0.5), size=dim)
        s, theta = 10 ** rng.uniform(-4, 0), float(rng.uniform(0.5, 8.0))
        ref = log_evidence(x, v, s, goals, theta)
        ours = np.array(log_evidence_floats(x, v, float(v @ v), s, goals, theta))
        assert ours.tobytes() == ref.tobytes(), (case, ours, ref)


def test_logaddexp_is_numpys_bitwise():
    rng = np.random.default_rng(1)
    a = rng.normal(size=20000) * 10 ** rng.uniform(-3, 3, 20000)
    b = np.where(rng.random(20000) < 0.1, a, a + rng.normal(size=20000) * 10 ** rng.uniform(-8, 2, 20000))
    ours = np.array([logaddexp(p, q) for p, q in zip(a.tolist(), b.tolist(), strict=True)])
    assert ours.tobytes() == np.logaddexp(a, b).tobytes()


@pytest.mark.parametrize(("scenario", "dim", "k"), [("change-of-mind", 3, 2), ("tour", 2, 4), ("tour", 9, 3)])
def test_goal_belief_equals_the_numpy_reference_bitwise(sim, scenario, dim, k):
    """GoalBelief (Python-float state) against the numpy reference over whole records with
    flagged jumps: probabilities, labels and reach bit for bit (9 axes: the noise mean is
    numpy's pairwise sum)."""
    traj = sim(scenario, 3).trajectory
    x = np.tile(traj.x, (1, 3))[:, :dim] * np.linspace(1.0, 1.3, dim)
    goals = np.tile(traj.goals, (2, 3))[:k, :dim] * np.linspace(1.0, 1.3, dim)
    jumps = np.random.default_rng(2).random((x.shape[0] - 1, dim)) < 0.02
    ours = belief_track(x, traj.dt, jumps, goals)
    probs, labels, reach = _numpy_belief_track(x, traj.dt, jumps, goals)
    assert ours.probs.tobytes() == probs.tobytes()
    np.testing.assert_array_equal(ours.index, labels)
    assert ours.reach.tobytes() == reach.tobytes()
    assert len(set(labels.tolist())) >= 2  # the label moved: the comparison covers the switches


def test_no_known_goals_gives_empty_probabilities():
    core = GoalBelief(None, 2)
    assert core.start(np.zeros(2)).probs.shape == (0,)
    ev = core.update(np.array([0.01, 0.0]), np.array([0.01, 0.0]), DT, False)
    assert ev.probs.shape == (0,) and ev.index == -1
    assert ev.reach == pytest.approx(max(0.2, 0.05) / 4.0)  # |v| = 0.01 / 0.05 m/s


# --------------------------------------------------------------------------- reliability
def _slow_reliability(probs, truth, n_bins):
    values, right = [], []
    for row, k in zip(probs, truth, strict=True):
        for j, p in enumerate(row):
            values.append(p)
            right.append(j == k)
    ece, n = 0.0, len(values)
    for b in range(n_bins):
        lo, hi = b / n_bins, (b + 1) / n_bins
        inside = [i for i, v in enumerate(values) if lo <= v < hi or (b == n_bins - 1 and v == 1.0)]
        if inside:
            mean = sum(values[i] for i in inside) / len(inside)
            freq = sum(right[i] for i in inside) / len(inside)
            ece += len(inside) / n * abs(freq - mean)
    return ece


def test_reliability_equals_a_slow_reference():
    rng = np.random.default_rng(0)
    probs = rng.dirichlet([0.5, 0.5, 0.5], size=500)
    truth = np.array([rng.choice(3, p=p) for p in probs])  # calibrated by construction
    rel = reliability(probs, truth)
    assert rel.ece == pytest.approx(_slow_reliability(probs, truth, 10), abs=1e-12)
    assert rel.count.sum() == rel.n == 1500 and rel.ece < 0.05
    # an overconfident belief: the most probable goal pushed to 0.99
    sharp = np.full_like(probs, 0.005)
    sharp[np.arange(500), probs.argmax(axis=1)] = 0.99
    assert reliability(sharp, truth, kind="top").ece > 0.2


def test_reliability_on_hand_built_cases():
    probs = np.array([[1.0, 0.0], [0.5, 0.5], [0.5, 0.5], [0.0, 1.0]])
    rel = reliability(probs, np.array([0, 0, 1, 1]), n_bins=2)
    np.testing.assert_array_equal(rel.count, [2, 6])  # 0.0 twice; 0.5 four times and 1.0 twice
    np.testing.assert_allclose(rel.mean, [0.0, 4 / 6])
    np.testing.assert_allclose(rel.frequency, [0.0, 4 / 6])
    assert rel.ece == 0.0
    top = reliability(probs, np.array([1, 0, 1, 1]), n_bins=2, kind="top")
    assert top.n == 4 and top.count.tolist() == [0, 4]
    assert top.ece == pytest.approx(abs(2 / 4 - 3 / 4))  # mean 0.75, two of four right


@pytest.mark.parametrize(
    ("probs", "truth", "match"),
    [
        (np.full((3, 2), 0.5), [0, 1], "truth: expected 3 goal indices"),
        (np.full((2, 2), 0.7), [0, 1], "probs: expected non-negative rows that sum to 1"),
        (np.full((2, 2), 0.5), [0, 2], r"truth: expected integer goal indices in \[0, 2\)"),
        (np.zeros((0, 2)), [], "probs: nothing to score"),
    ],
)
def test_reliability_bad_input(probs, truth, match):
    with pytest.raises(PsychicError, match=match):
        reliability(probs, np.asarray(truth, float))


def test_goal_belief_parameters_are_validated():
    x = np.zeros((20, 2))
    traj = Trajectory(np.arange(20) * DT, x, goals=GOALS)
    for name in ("theta", "hazard", "evidence_s", "speed_floor"):
        with pytest.raises(PsychicError, match=f"{name}: expected a finite positive number"):
            GoalTracker("det", **{name: 0.0}).fit(traj)
        with pytest.raises(PsychicError, match=f"{name}: expected a finite positive number"):
            OnlineInference(DT, GOALS, "det", **{name: -1.0})
    with pytest.raises(PsychicError, match="workspace: expected"):
        GoalTracker("det", workspace=([0.0, 0.0], [-1.0, 1.0])).fit(traj)
    with pytest.raises(PsychicError, match="workspace: expected"):
        OnlineInference(DT, GOALS, "det", workspace=[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
