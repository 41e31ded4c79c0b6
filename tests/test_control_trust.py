"""The MPC's reference: trust in the rollout earned by its measured errors, the workspace cut,
the bounded assist points, the arbitrated reference against the sum of terms it stands for, a
Hessian that never changes, the yield measured from the robot and calibrated goal probabilities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from psychic.control import MPCConfig, SharedControlMPC, arbitration
from psychic.control.native import find_compiler
from psychic.control.qp import arbitrated_reference, assist_points, assist_radii, qp_data, trusted_hand
from psychic.control.trust import RolloutTrust

import psychic

CFG = MPCConfig()
N, D, DT = CFG.horizon, CFG.n_axes, CFG.dt


def line(t0: float, x0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A rollout (N+1, D) moving at constant velocity ``v`` from ``x0``."""
    return x0 + np.arange(N + 1)[:, None] * DT * v


def test_trust_is_earned_by_predicting_and_lost_by_erring():
    trust = RolloutTrust(CFG)
    np.testing.assert_array_equal(trust.mse, CFG.trust_prior_var)  # nothing scored: the prior
    v, x0 = np.array([0.1, -0.05, 0.0]), np.array([0.0, 0.0, 0.2])
    offset = np.array([0.004, 0.0, 0.0])  # every prediction 4 mm off on x
    n_samples = 400
    for i in range(n_samples):
        t = i * DT
        hand = x0 + t * v
        trust.observe(t, hand)
        trust.remember(t, line(t, hand, v) + offset)
    # each step k has seen ~n_samples - k scores; the EMA of a constant error is that error
    # squared up to (1 - rate)^n of the prior
    left = (1 - trust.rate) ** (n_samples - N)
    np.testing.assert_allclose(trust.mse[:, 0], 0.004**2 + left * CFG.trust_prior_var, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(trust.mse[:, 1:], left * CFG.trust_prior_var, atol=1e-12)
    zero = np.zeros((N + 1, D))
    tau = trust.trust(line(0.0, x0, v), zero)
    s = CFG.track_var_scale
    np.testing.assert_allclose(tau[:, 0], s / (s + trust.mse[:, 0]), rtol=1e-12)
    # the model's own variance counts when it is the larger
    var = np.full((N + 1, D), 1e-3)
    np.testing.assert_allclose(trust.trust(line(0.0, x0, v), var), s / (s + 1e-3), rtol=1e-12)
    # a repeated or older time stamp is not scored again
    before = trust.mse.copy()
    trust.observe((n_samples - 1) * DT, x0 + 5.0)
    trust.observe(0.0, x0 + 5.0)
    np.testing.assert_array_equal(trust.mse, before)
    # a wild error counts as the prior, no more: trust is lost but recovers within the memory
    wild = RolloutTrust(CFG)
    wild.remember(0.0, line(0.0, x0, v) + 100.0)
    wild.observe(DT, x0 + DT * v)
    assert wild.mse[0, 0] == pytest.approx(CFG.trust_prior_var)


def reference_observe(times, means, mse, rate, prior, t, hand):
    """The scoring rule written out with arrays: every stored rollout at k = rint((t - t0) / dt)
    steps ahead when t lies within a quarter step of t0 + k dt, k in 1..N."""
    steps = (t - np.asarray(times)) / DT
    k = np.rint(steps)
    slots = ((np.abs(steps - k) < 0.25) & (k >= 1) & (k <= N)).nonzero()[0]
    if slots.size:
        k = k[slots].astype(int)
        err = hand - means[slots, k]
        mse[k] = mse[k] + rate * (np.minimum(err * err, prior) - mse[k])


@pytest.mark.parametrize("native", [False, True])
@pytest.mark.parametrize("regular", [False, True])
def test_scoring_equals_the_array_rule_on_irregular_late_and_repeated_samples(regular, native):
    """Jittered stamps near the quarter-step edges, dropouts, repeats and older stamps; and
    regular 20 Hz stamps with a small jitter (the common case, which takes a shortcut: in numpy,
    and with ``native`` in native code when a compiler is found)."""
    rng = np.random.default_rng(4)
    trust = RolloutTrust(CFG, native=native)
    if native and find_compiler() is not None:
        assert trust.native
    shortcuts = 0
    mse = np.full((N + 1, D), CFG.trust_prior_var)
    times, means, slot, last, t, scored = [math.nan] * N, np.zeros((N, N + 1, D)), 0, -math.inf, 0.0, 0
    for i in range(3000):
        if regular:
            t = (i + 1) * DT + rng.uniform(-0.1, 0.1) * DT
        else:
            t += (
                DT * rng.choice([1.0, 1.0, 2.0, 0.0, -1.0])
                + rng.choice([0.0, 0.0, 1.0, -1.0]) * rng.uniform(0.2, 0.3) * DT
            )
        hand = rng.normal(0, 0.05, D)
        before = mse.copy()
        if trust.native:
            shortcuts += trust._scorer.score(t, hand, trust._next) if t > last else 0
            trust._mse[1:] = before[1:]  # the score was a probe: observe decides below
        trust.observe(t, hand)
        if math.isfinite(t) and t > last:
            last = t
            reference_observe(times, means, mse, trust.rate, CFG.trust_prior_var, t, hand)
        scored += not np.array_equal(before, mse)
        mean = rng.normal(0, 0.05, (N + 1, D))
        if t > times[slot - 1] or math.isnan(times[slot - 1]):
            times[slot], means[slot] = t, mean
            slot = (slot + 1) % N
        trust.remember(t, mean)
        np.testing.assert_array_equal(trust.mse, mse[1:])
    assert scored > 1000
    if trust.native and regular:  # the native scorer took the regular samples
        assert shortcuts > 2900, shortcuts


def test_a_rollout_is_not_tracked_beyond_where_it_leaves_the_workspace():
    trust = RolloutTrust(CFG.replace(track_var_scale=1e9))  # trust everything but the box
    x0 = np.array([0.4, 0.0, 0.2])
    mean = line(0.0, x0, np.array([1.0, 0.0, 0.0]))  # leaves x <= 0.5 after 0.1 s
    tau = trust.trust(mean, np.zeros((N + 1, D)))
    outside = np.flatnonzero(mean[1:, 0] > CFG.workspace_hi[0])
    assert outside[0] == 2 and np.all(tau[: outside[0]] > 0.99) and np.all(tau[outside[0] :] == 0)
    hand = x0
    target = trusted_hand(mean, tau, hand)
    np.testing.assert_array_equal(target[outside[0] :], np.broadcast_to(hand, target[outside[0] :].shape))


def test_assist_points_pull_to_the_goal_near_it_and_a_bounded_way_far_from_it():
    r, s = 0.04, 0.15
    goal = np.array([0.3, 0.25, 0.05])
    direction = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    dists = np.linspace(0.0, 0.5, 101)
    hands = goal - dists[:, None] * direction
    pts = np.vstack([assist_points(h[None], goal, np.array([r]), s) for h in hands])
    pull = np.linalg.norm(pts - hands, axis=1)
    want = np.minimum(dists, np.maximum(r, 2 * s - dists))  # the documented closed form
    np.testing.assert_allclose(pull, want, atol=1e-12)
    near = dists <= s
    np.testing.assert_allclose(pts[near], np.broadcast_to(goal, pts[near].shape), atol=1e-12)
    far = dists >= 2 * s - r
    np.testing.assert_allclose(pull[far], r, atol=1e-12)
    # always toward the goal, never past it, and continuous in the hand's position
    ahead = np.einsum("kd,d->k", pts - hands, direction)
    np.testing.assert_allclose(ahead, pull, atol=1e-12)
    assert np.max(np.abs(np.diff(pull))) <= np.max(np.diff(dists)) + 1e-12
    # an infinite radius is the goal itself
    np.testing.assert_array_equal(assist_points(hands[:3], goal, math.inf, 0.0), np.tile(goal, (3, 1)))


def test_the_arbitrated_reference_is_the_sum_of_the_terms_it_stands_for():
    """(w + aQ) ||p - c||² = w tau ||p - ĥ||² + w (1 - tau) ||p - h||² + aQ ||p - g_k||² + const."""
    rng = np.random.default_rng(4)
    radius = assist_radii(CFG)
    w = CFG.track_weight
    for _ in range(5):
        rollout = rng.normal(0, 0.2, (N + 1, D))
        tau, hand, goal = rng.uniform(0, 1, (N, D)), rng.normal(0, 0.2, D), rng.normal(0, 0.2, D)
        alpha = rng.uniform(0.0, CFG.alpha_max)
        aq = alpha * CFG.goal_weight
        target = trusted_hand(rollout, tau, hand)
        c = arbitrated_reference(target, alpha, goal, CFG, radius)
        g = assist_points(target, goal, radius, CFG.assist_snap)

        ps = rng.normal(0, 0.3, (4, N, D))
        lhs = [(w + aq) * np.sum((p - c) ** 2) for p in ps]
        rhs = [
            np.sum(w * tau * (p - rollout[1:]) ** 2 + w * (1 - tau) * (p - hand) ** 2 + aq * (p - g) ** 2)
            for p in ps
        ]
        # equal up to a constant
        np.testing.assert_allclose(np.diff(lhs), np.diff(rhs), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(arbitrated_reference(target, 0.0, goal, CFG), target)
    np.testing.assert_array_equal(arbitrated_reference(target, 0.5, None, CFG), target)


@pytest.fixture(scope="module")
def stream(change_of_mind_stream):
    sim, beliefs, model = change_of_mind_stream(6.0)
    return sim.trajectory, beliefs, model


def _drive(mpc, traj, beliefs):
    x = np.concatenate([traj.x[0], np.zeros(D)])
    px, alphas = [], []
    for t, h, b in zip(traj.t, traj.x, beliefs, strict=True):
        c = mpc.step(x, h, b, t)
        px.append(mpc.last_problem.data.Px.copy())
        alphas.append(c.alpha)
        x = np.concatenate([x[:D] + x[D:] * DT + 0.5 * DT**2 * c.u, x[D:] + c.u * DT])
    return np.array(px), np.array(alphas)


def test_the_fixed_hessian_never_changes_and_the_exact_one_moves_with_alpha(stream):
    traj, beliefs, model = stream
    cfg = CFG.replace(deadline_s=1.0)
    px, alphas = _drive(SharedControlMPC(model, cfg), traj, beliefs)
    assert np.ptp(alphas) > 0.3  # assistance came and went
    np.testing.assert_array_equal(px, np.broadcast_to(px[0], px.shape))  # OSQP never refactorises
    mpc = SharedControlMPC(model, cfg.replace(fixed_hessian=False))
    px_exact, alphas_exact = _drive(mpc, traj, beliefs)
    changed = np.any(px_exact != px_exact[0], axis=1)
    assert changed.sum() > 0.3 * len(changed)
    # its position diagonal is 2 (w + alpha Q) wherever alpha is given
    p_slots = mpc.qp.px_p_slots
    want = 2.0 * (cfg.track_weight + alphas_exact * cfg.goal_weight)
    np.testing.assert_allclose(px_exact[:, p_slots], np.repeat(want[:, None], len(p_slots), axis=1))


def _belief(weights, velocity, probs=None, goal=(0.3, 0.25, 0.05)):
    goal = np.asarray(goal, dtype=float)
    extra = {} if probs is None else {"goal_probs": np.asarray(probs, dtype=float)}
    return psychic.Belief(
        t=1.0, n_samples=20, goal=goal, goal_index=0, goal_weights=np.asarray(weights, dtype=float),
        jump=np.zeros(D, bool), synchronous=False, settled=1.0, settled_axes=np.ones(D),
        velocity=np.asarray(velocity, dtype=float), dynamic_goal=goal, km=None, model=None, prediction=goal,
        **extra,
    )  # fmt: skip


def test_yield_is_judged_from_the_robot_and_calibrated_probabilities_come_first():
    goal = np.array([0.3, 0.25, 0.05])
    along = np.array([-0.6, -0.7, 0.4]) / np.linalg.norm([-0.6, -0.7, 0.4])
    hand = goal + 0.3 * along  # the hand lags 30 cm behind the goal ...
    robot = goal - 0.05 * along  # ... the robot, assisted, is 5 cm beyond it
    onward = -0.3 * along  # the operator pushes on, past the goal: toward it from the hand
    b = _belief((1.0, 0.0, 0.0), onward)
    # seen from the hand the motion is toward the goal (no yield) ...
    assert arbitration(b, CFG, hand=hand).yield_factor == 1.0
    # ... seen from the robot it opposes the assistance: full yield
    a = arbitration(b, CFG, hand=hand, robot=robot)
    assert a.yield_factor == 0.0 and a.alpha == 0.0 and a.goal is None
    # goal_probs, when the belief has them, are the confidence; empty ones fall back to the weights
    lo, hi = CFG.confidence_ramp
    still = np.zeros(D)
    probs = arbitration(_belief((1.0, 0.0, 0.0), still, probs=(0.5, 0.3, 0.2)), CFG)
    assert probs.confidence == pytest.approx(0.2)
    assert probs.alpha == pytest.approx(CFG.alpha_max * (0.2 - lo) / (hi - lo))
    empty = arbitration(_belief((0.9, 0.1, 0.0), still, probs=()), CFG)
    assert empty.confidence == pytest.approx(0.8)


def test_qp_values_come_fresh_every_step(stream):
    """The per-step values are new arrays (kept by LastProblem and the reference solve)."""
    model = stream[2]
    mpc = SharedControlMPC(model, CFG.replace(deadline_s=1.0))
    qp = mpc.qp
    a = qp_data(qp, np.zeros(D), np.zeros(D), np.zeros(D), np.zeros((N, D)), np.ones((N, D)), 0.0, None)
    b = qp_data(qp, np.ones(D), np.zeros(D), np.zeros(D), np.ones((N, D)), np.ones((N, D)), 0.0, None)
    assert not any(np.shares_memory(x, y) for x, y in zip(a[:4], b[:4], strict=True))
    assert not np.shares_memory(a.l, qp.l) and not np.shares_memory(a.Px, qp.P.data)


def test_a_native_trust_copies_and_pickles_and_keeps_numpys_nan():
    """Copies form their own scorer on their own arrays; a NaN hand gives numpy's NaN errors
    (np.minimum keeps NaN), natively too."""
    import copy
    import pickle

    rng = np.random.default_rng(1)
    a, b = RolloutTrust(CFG, native=True), RolloutTrust(CFG)
    for i in range(N + 5):
        h, mean = rng.normal(0, 0.05, D), rng.normal(0, 0.05, (N + 1, D))
        for tr in (a, b):
            tr.observe(i * DT, h)
            tr.remember(i * DT, mean)
    for c in (copy.deepcopy(a), pickle.loads(pickle.dumps(a))):
        assert c.native == a.native and c._scorer is not a._scorer
        h = rng.normal(0, 0.05, D)
        c.observe((N + 5) * DT, h)
        ref = copy.deepcopy(b)
        ref.observe((N + 5) * DT, h)
        np.testing.assert_array_equal(c.mse, ref.mse)
        assert not np.shares_memory(c.mse, a.mse)
    nan = np.array([np.nan, 0.0, 0.0])
    a.observe((N + 5) * DT, nan)
    b.observe((N + 5) * DT, nan)
    np.testing.assert_array_equal(a.mse, b.mse)
    assert np.isnan(a.mse[:, 0]).all() and not np.isnan(a.mse[:, 1:]).any()
