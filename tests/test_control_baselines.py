"""The baselines against their formulas: direct teleoperation's PD law, policy blending's
threshold and linear blend, hindsight assistance's Huber gradient (against finite differences
of the value) and its belief-weighted sum."""

from __future__ import annotations

import numpy as np
import pytest
from psychic.control import DirectTeleop, HindsightAssistance, MPCConfig, PolicyBlending

import psychic

CFG = MPCConfig()
GOALS = psychic.default_goals(3)


def belief(weights, goal=GOALS[0], index=0):
    goal = np.asarray(goal, float)
    return psychic.Belief(
        t=0.0, n_samples=10, goal=goal, goal_index=index, goal_weights=np.asarray(weights, float),
        jump=np.zeros(3, bool), synchronous=False, settled=1.0, settled_axes=np.ones(3),
        velocity=np.zeros(3), dynamic_goal=goal, km=None, model=None, prediction=goal,
    )  # fmt: skip


X = np.array([0.0, 0.05, 0.2, 0.1, -0.05, 0.0])
HAND = np.array([0.04, 0.08, 0.19])
KV = CFG.track_kp / CFG.track_kd


def test_direct_teleop_is_the_pd_law():
    c = DirectTeleop(CFG).step(X, HAND, None, 0.0)
    want = CFG.track_kp * (HAND - X[:3]) - CFG.track_kd * X[3:]
    np.testing.assert_allclose(c.u, np.clip(want, -CFG.max_accel, CFG.max_accel), atol=1e-12)
    assert c.alpha == 0 and c.fallback is None


def test_policy_blending_threshold_and_blend():
    pb = PolicyBlending(CFG)
    below = pb.step(X, HAND, belief((0.65, 0.3, 0.05)), 0.0)  # margin 0.35 <= 0.4: no assistance
    np.testing.assert_allclose(below.u, DirectTeleop(CFG).step(X, HAND, None, 0.0).u)
    assert below.alpha == 0
    pb.reset()
    c = pb.step(X, HAND, belief((0.75, 0.2, 0.05)), 0.0)  # margin 0.55
    a = CFG.alpha_max
    v = a * np.clip(KV * (GOALS[0] - X[:3]), -CFG.max_speed, CFG.max_speed) + (1 - a) * KV * (HAND - X[:3])
    want = np.clip(CFG.track_kd * (v - X[3:]), -CFG.max_accel_change, CFG.max_accel_change)  # jerk from 0
    np.testing.assert_allclose(c.u, want, atol=1e-12)
    assert c.alpha == a and np.array_equal(c.goal, GOALS[0])


def _value(h: HindsightAssistance, x, g):
    d = np.linalg.norm(x - g)
    if d > h.delta:
        return (h.c_lin + h.c_add) * d - h.c_lin * h.delta / 2
    return h.c_lin / (2 * h.delta) * d**2 + h.c_add * d


def test_hindsight_gradient_matches_finite_differences_of_the_huber_value():
    h = HindsightAssistance(CFG, GOALS)
    rng = np.random.default_rng(0)
    for _ in range(50):
        g = GOALS[rng.integers(3)]
        x = g + rng.normal(0, 0.1, 3) * rng.choice([0.3, 1, 3])
        if np.linalg.norm(x - g) < h.fade:
            continue  # the fade scales the gradient on purpose there
        eps = 1e-7
        fd = np.array(
            [(_value(h, x + eps * e, g) - _value(h, x - eps * e, g)) / (2 * eps) for e in np.eye(3)]
        )
        np.testing.assert_allclose(h.gradient(x, g), fd, rtol=1e-5, atol=1e-7)
    # the value is continuous with a continuous slope at delta
    g, e = GOALS[0], np.array([1.0, 0, 0])
    assert _value(h, g + (h.delta - 1e-9) * e, g) == pytest.approx(
        _value(h, g + (h.delta + 1e-9) * e, g), abs=1e-7
    )


def test_hindsight_assistance_is_the_belief_weighted_negative_gradient():
    h = HindsightAssistance(CFG, GOALS)
    w = np.array([0.6, 0.3, 0.1])
    c = h.step(X, HAND, belief(w), 0.0)
    user = KV * (HAND - X[:3])
    x_next = X[:3] + user * h.apply_time
    assist = -sum(wi * h.gradient(x_next, g) for wi, g in zip(w, GOALS, strict=True)) / h.action_cost
    want = np.clip(CFG.track_kd * (user + assist - X[3:]), -CFG.max_accel_change, CFG.max_accel_change)
    np.testing.assert_allclose(c.u, want, atol=1e-12)
    assert c.alpha == pytest.approx(1.0) and np.array_equal(c.goal, GOALS[0])
    # far from every goal, full confidence assists at half the speed limit
    far = HindsightAssistance(CFG, GOALS[:1])
    x_far = GOALS[0] + np.array([-0.5, 0, 0])
    grad = far.gradient(x_far, GOALS[0])
    assert np.linalg.norm(grad) / far.action_cost == pytest.approx(0.5 * CFG.max_speed)
