"""The closed-loop simulated operator: its kinds, latency, dropouts and ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from psychic.sim import make_scene
from psychic.sim.operator import OPERATOR_KINDS, SimulatedOperator, draw_operator_params

from psychic.exceptions import ValidationError


def _drive(operator, scene, n, seen_fn, seed=0):
    first = operator.reset(scene, seed)
    steps = [first]
    for k in range(n):
        steps.append(operator.step(scene.control_dt, seen_fn(k, steps[-1])))
    return steps


def test_params_drawn_like_the_cohort():
    thetas = np.array([draw_operator_params(s).theta[0] for s in range(400)])
    # lognormal about a 2 /s median with log-sd 0.25
    assert abs(np.median(thetas) - 2.0) < 0.1
    assert abs(np.std(np.log(thetas)) - 0.25) < 0.03
    p = draw_operator_params(3)
    assert p == draw_operator_params(3) and p.n_axes == 3


def test_closed_loop_hand_steers_what_it_sees():
    scene = make_scene("single-goal")
    goal = scene.operator_goals[scene.goal_sequence[0]]
    op = SimulatedOperator("proportional", max_speed=10.0)
    # The robot is held still away from the start: the hand moves along the robot's error.
    held = scene.start + np.array([0.1, 0.0, 0.0])
    steps = _drive(op, scene, 30, lambda k, s: held)
    direction = np.diff([s.hand for s in steps], axis=0)
    want = (goal - held) / np.linalg.norm(goal - held)
    cos = direction[5:] @ want / np.linalg.norm(direction[5:], axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


def test_proportional_speed_is_clipped_and_variants_differ_as_documented():
    scene = make_scene("single-goal")
    dt = scene.control_dt
    runs = {}
    for kind in OPERATOR_KINDS[1:]:
        op = SimulatedOperator(kind, max_speed=0.2, noise_speed=0.05, lag_prob=0.5)
        steps = _drive(op, scene, 60, lambda k, s: scene.start, seed=4)  # the robot never moves
        runs[kind] = np.diff([s.hand for s in steps], axis=0) / dt
    speed = np.linalg.norm(runs["proportional"], axis=1)
    assert speed.max() <= 0.2 + 1e-12 and speed.max() > 0.19
    # noisy = proportional + N(0, 0.05²) per axis
    noise = runs["noisy"] - runs["proportional"]
    assert 0.035 < noise.std() < 0.065 and abs(noise.mean()) < 0.015
    # laggy repeats its previous command with probability 0.5 (a robot that follows the hand
    # makes every fresh command differ from the last)
    op = SimulatedOperator("laggy", max_speed=10.0, lag_prob=0.5)
    velocity = np.diff([s.hand for s in _drive(op, scene, 200, lambda k, s: s.hand, seed=4)], axis=0) / dt
    repeats = np.all(velocity[1:] == velocity[:-1], axis=1)
    assert 0.4 < repeats.mean() < 0.6


def test_latency_delays_samples_and_dropouts_make_them_stale():
    scene = make_scene("single-goal")
    op = SimulatedOperator("proportional", latency_s=0.2)
    steps = _drive(op, scene, 40, lambda k, s: s.hand)
    hands = np.array([s.hand for s in steps])
    t = np.arange(len(steps)) * scene.control_dt
    for k in range(4, len(steps)):
        s = steps[k]
        assert s.fresh and s.sample_t == pytest.approx(t[k] - 0.2, abs=1e-9)
        np.testing.assert_array_equal(s.sample, hands[k - 4])
    op = SimulatedOperator("jdd", dropout=0.4)
    steps = _drive(op, scene, 400, lambda k, s: s.hand, seed=2)
    fresh = np.array([s.fresh for s in steps])
    assert 0.52 < fresh.mean() < 0.68
    # a dropped sample leaves the previous one, with its old time stamp
    k = int(np.flatnonzero(~fresh[1:])[0]) + 1
    assert steps[k].sample_t == steps[k - 1].sample_t
    np.testing.assert_array_equal(steps[k].sample, steps[k - 1].sample)


def test_ground_truth_of_a_change_of_mind():
    scene = make_scene("change-of-mind")
    op = SimulatedOperator("jdd", noiseless=True)
    steps = _drive(op, scene, 200, lambda k, s: s.hand)  # the robot follows the hand exactly
    idx = np.array([s.goal_index for s in steps])
    first, second = scene.goal_sequence
    switch = int(np.flatnonzero(idx == second)[0])
    assert np.all(idx[:switch] == first) and np.all(idx[switch:] == second)
    assert any(s.done for s in steps) and any(s.dwelling for s in steps)
    assert not any(s.jumped.any() for s in steps)
    # the switch came half-way (switch_fraction 0.5) along the first reach
    start, g0 = scene.start, scene.operator_goals[first]
    covered = np.linalg.norm(steps[switch].hand - start) / np.linalg.norm(g0 - start)
    assert 0.4 < covered < 0.65


def test_jdd_operator_jumps_and_is_seeded():
    scene = make_scene("single-goal")
    a = _drive(SimulatedOperator(), scene, 300, lambda k, s: s.hand, seed=11)
    b = _drive(SimulatedOperator(), scene, 300, lambda k, s: s.hand, seed=11)
    c = _drive(SimulatedOperator(), scene, 300, lambda k, s: s.hand, seed=12)
    np.testing.assert_array_equal([s.hand for s in a], [s.hand for s in b])
    assert not np.array_equal([s.hand for s in a], [s.hand for s in c])
    assert sum(s.jumped.any() for s in a) >= 3


def test_bad_operator_arguments():
    with pytest.raises(ValidationError, match="kind"):
        SimulatedOperator("telepathic")
    with pytest.raises(ValidationError, match="dropout"):
        SimulatedOperator(dropout=1.0)
    with pytest.raises(ValidationError, match="latency_s"):
        SimulatedOperator(latency_s=-0.1)
    with pytest.raises(ValidationError, match="reset"):
        SimulatedOperator().step(0.05, np.zeros(3))
    with pytest.raises(ValidationError, match="scene"):
        SimulatedOperator().reset("two-goal")
    with pytest.raises(ValidationError, match="params"):
        SimulatedOperator(params={"theta": 2.0})
