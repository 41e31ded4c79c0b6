"""The stepping simulated operator: OperatorParams, HandProcess open and closed loop."""

import dataclasses

import numpy as np
import pytest

from psychic import (
    HandProcess,
    OperatorParams,
    PsychicError,
    ValidationError,
    default_goals,
    draw_step_noise,
    simulate_operator,
)


def closed_loop_run(scenario, seed, *, duration=None, dt=0.05, jitter=0.0, **params):
    """simulate_operator rebuilt from HandProcess with the operator steering what they see, here
    the hand itself (seen = hand): the draws in simulate_operator's order, then the same loop."""
    gen = np.random.default_rng(seed)
    p = OperatorParams.make(3, **params)
    hand = HandProcess(p, default_goals(3), scenario=scenario, rng=gen)
    if scenario == "tour" and duration is None:
        duration = 60.0
    if duration is not None:
        n = int(np.ceil(duration / dt))
    else:
        n = int(np.ceil((len(hand.goal_sequence) * (hand.max_reach_s + p.dwell_s) + 1.0) / dt))
    steps = dt * (1.0 + jitter * gen.uniform(-1.0, 1.0, n)) if jitter > 0 else np.full(n, dt)
    noise = draw_step_noise(p, steps, rng=gen)
    xs, intents, moves = [hand.x.copy()], [], []
    for i in range(n):
        intent = hand.observe(seen=hand.x)
        if intent.done and duration is None:
            break
        intents.append(intent)
        moves.append(hand.step(steps[i], seen=hand.x, noise=noise[i]))
        xs.append(moves[-1].x)
    intents.append(hand.observe(seen=hand.x))
    return np.array(xs), intents, moves, steps[: len(moves)]


CASES = [
    ("single-goal", 0, {}),
    ("two-goal", 1, {}),
    ("two-goal", 2, {"duration": 20.0, "onset_s": 0.0}),
    ("change-of-mind", 3, {"jitter": 0.3}),
    ("change-of-mind", 4, {"jump_dist": "fixed", "jump_var": 0.05**2, "onset_s": 0.5}),
    ("tour", 5, {"duration": 40.0, "jitter": 0.2, "hesitation_rate": 1.0}),
    ("tour", 6, {"duration": 30.0, "jump_dist": "fixed", "sync_rate": 0.5, "onset_s": 0.0}),
]


@pytest.mark.parametrize(("scenario", "seed", "kw"), CASES)
def test_closed_loop_seeing_the_hand_reproduces_simulate_operator_bitwise(scenario, seed, kw):
    x, intents, moves, steps = closed_loop_run(scenario, seed, **kw)
    ref = simulate_operator(scenario, rng=seed, **kw)
    tr = ref.truth
    assert np.array_equal(x, ref.trajectory.x)
    assert np.array_equal(np.concatenate([[0.0], np.cumsum(steps)]), ref.trajectory.t)
    assert np.array_equal([i.goal_index for i in intents], tr.goal_index)
    assert np.array_equal([i.hesitating for i in intents], tr.hesitating)
    assert np.array_equal([i.dwelling for i in intents], tr.dwelling)
    assert np.array_equal(np.array([m.drift for m in moves]), tr.drift)
    assert np.array_equal(np.array([m.jumped for m in moves]), tr.jumps)
    assert np.array_equal(np.array([m.jump_displacement for m in moves]), tr.jump_displacement)
    assert np.array_equal([m.synchronous for m in moves], tr.synchronous)
    # the step reports the intent that governed it
    assert [m.goal_index for m in moves] == [i.goal_index for i in intents[:-1]]


def follow(tau, dt):
    """A first-order follower (robot position lags the hand with time constant tau)."""
    a = 1.0 - np.exp(-dt / tau)
    return lambda robot, hand: robot + a * (hand - robot)


@pytest.mark.parametrize(("jumps", "max_dist"), [(True, 0.10), (False, 0.05)])
def test_closed_loop_with_a_lagging_robot_reaches_each_goal_and_dwells(jumps, max_dist):
    """The operator steers a robot that follows the hand with a 0.15 s lag: the drift acts on
    the robot's error, so the robot (not the hand) reaches each goal and settles there.
    Measured over seeds 0-7: episodes 4.4-5.2 s (4.3-5.6 s without jumps), robot-to-goal
    distance during dwells median 0.018 m, max 0.065 m (0.015 m and 0.033 m without jumps)."""
    dt, goals = 0.05, default_goals(3)
    p = OperatorParams.make(3) if jumps else OperatorParams.make(3, jump_rate=0.0, sync_rate=0.0)
    lag = follow(0.15, dt)
    dwell_dist = []
    for seed in range(8):
        hand = HandProcess(p, goals, scenario="two-goal", rng=seed)
        robot = hand.x.copy()
        log = []
        for _ in range(600):  # 30 s cap
            step = hand.step(dt, seen=robot)
            robot = lag(robot, step.x)
            log.append((step.goal_index, step.dwelling, robot.copy()))
            if step.done:
                break
        assert step.done and len(log) * dt < 8.0, len(log) * dt  # theta-scale reaches, not the cap
        idx = np.array([r[0] for r in log])
        dwelling = np.array([r[1] for r in log])
        robots = np.array([r[2] for r in log])
        assert list(dict.fromkeys(idx.tolist())) == hand.goal_sequence  # goals in order
        for k in hand.goal_sequence:
            at = dwelling & (idx == k)
            assert 20 <= at.sum() <= 21, at.sum()  # dwell_s = 1 s at 20 Hz at each goal
            dwell_dist.append(np.linalg.norm(robots[at] - goals[k], axis=1))
    dist = np.concatenate(dwell_dist)
    assert np.median(dist) < 0.025, np.median(dist)
    assert dist.max() < max_dist, dist.max()


def test_closed_loop_drift_acts_on_what_the_operator_sees():
    p = OperatorParams.make(2, diffusion=0.0, jump_rate=0.0, sync_rate=0.0, onset_s=0.0, hesitation_rate=0.0)
    goals = np.array([[0.3, 0.0], [0.0, 0.3]])
    hand = HandProcess(p, goals, [0, 1], scenario="two-goal", rng=0, start=[0.0, 0.0])
    seen = np.array([0.1, -0.1])
    step = hand.step(0.05, seen=seen)
    np.testing.assert_allclose(step.drift, 2.5 * (goals[0] - seen), rtol=1e-15)
    np.testing.assert_allclose(step.x, 0.05 * 2.5 * (goals[0] - seen), rtol=1e-15)
    # seen at the goal: the operator is done reaching, dwells, and the hand stops drifting
    step = hand.step(0.05, seen=goals[0])
    assert step.dwelling and np.all(step.drift == 0.0)


def test_own_noise_has_the_stated_increment_law():
    """Open loop with its own rng (no pre-drawn noise): Wiener part var diffusion dt, jumps at
    jump_rate + sync_rate per axis (20 000 steps x 3 axes)."""
    p = OperatorParams.make(3, hesitation_rate=0.0)
    hand = HandProcess(p, default_goals(3), scenario="tour", rng=3)
    dt = 0.05
    moves, x = [], [hand.x.copy()]
    for _ in range(20_000):
        moves.append(hand.step(dt))
        x.append(moves[-1].x)
    dx = np.diff(np.array(x), axis=0)
    drift = np.array([m.drift for m in moves])
    jd = np.array([m.jump_displacement for m in moves])
    wiener = dx - drift * dt - jd
    np.testing.assert_allclose(wiener.var(axis=0) / dt, p.diffusion, rtol=0.04)  # SE 1 %
    jumped = np.array([m.jumped for m in moves])
    np.testing.assert_allclose(jumped.mean(axis=0), 1 - np.exp(-p.total_jump_rate * dt), rtol=0.15)
    sync = np.array([m.synchronous for m in moves])
    assert np.all(jumped[sync].all(axis=1))
    np.testing.assert_allclose(sync.mean(), 1 - np.exp(-p.sync_rate * dt), rtol=0.25)
    assert len(set(hand.goal_sequence)) == 3  # the tour went on to draw its next goals


def test_reset_restarts_the_scenario():
    p = OperatorParams.make(3)
    hand = HandProcess(p, default_goals(3), [2, 0], scenario="two-goal", rng=1)
    noise = draw_step_noise(p, np.full(300, 0.05), rng=9)
    first = [hand.step(0.05, noise=n).x for n in noise]
    assert hand.stage == 1
    hand.reset()
    assert hand.goal_sequence == [2, 0] and hand.stage == 0
    second = [hand.step(0.05, noise=n).x for n in noise]
    assert np.array_equal(first, second)


def test_operator_params_value():
    p = OperatorParams.make(2, theta=[1.0, 2.0], diffusion=1e-4)
    assert p.n_axes == 2 and p.diffusion.tolist() == [1e-4, 1e-4] and p.theta.tolist() == [1.0, 2.0]
    np.testing.assert_array_equal(p.total_jump_rate, p.jump_rate + p.sync_rate)
    assert p == OperatorParams.make(2, theta=[1.0, 2.0], diffusion=1e-4)
    assert p != OperatorParams.make(2, theta=[1.0, 2.5], diffusion=1e-4)
    assert dataclasses.replace(p, dwell_s=2.0).dwell_s == 2.0
    with pytest.raises(ValidationError, match="dwell_s: expected a finite non-negative number"):
        dataclasses.replace(p, dwell_s=-1.0)
    with pytest.raises(ValueError):
        p.theta[0] = 3.0  # read-only: the value cannot change under a running process
    # The keywords of simulate_operator are the fields: a record's params regenerate it.
    a = simulate_operator("two-goal", rng=4, theta=1.5, jump_var=4e-4, n_axes=2)
    b = simulate_operator("two-goal", rng=4, n_axes=2, **a.truth.params.to_dict())
    assert a.truth.params == b.truth.params and a.trajectory == b.trajectory


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: OperatorParams.make(3, sigma=0.02), "sigma: not an operator parameter"),
        (lambda: OperatorParams(theta=[1.0, 2.0], diffusion=[1.0, 2.0, 3.0]), "inconsistent numbers of axes"),
        (lambda: OperatorParams.make(3, jump_var=-1.0), "jump_var: expected non-negative"),
        (
            lambda: OperatorParams.make(3, switch_fraction=1.0),
            r"switch_fraction: expected a number in \(0, 1\)",
        ),
        (lambda: HandProcess({"theta": 1.0}, default_goals(3)), "params: expected an OperatorParams"),
        (lambda: HandProcess(OperatorParams.make(2), default_goals(3)), r"goals: expected shape \(K, 2\)"),
        (
            lambda: HandProcess(OperatorParams.make(3), default_goals(3), [1], scenario="change-of-mind"),
            "goal_sequence: a change of mind needs 2 goals",
        ),
        (
            lambda: HandProcess(OperatorParams.make(3), default_goals(3)).step(0.0),
            "dt: expected a finite positive",
        ),
        (
            lambda: HandProcess(OperatorParams.make(3), default_goals(3)).step(0.05, seen=[0.0, np.nan, 0.0]),
            "seen: expected 3 finite values",
        ),
        (
            lambda: HandProcess(OperatorParams.make(3), default_goals(3)).reset([0.0, 0.0]),
            r"x0: expected shape",
        ),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(PsychicError, match=match):
        call()


def _numpy_step(hand, dt, seen, noise):
    """The step's Euler-Maruyama loop written on numpy vectors (the reference of the per-axis
    float arithmetic), from the hand's state and intent before the step."""
    p, n_sub = hand.params, hand.substeps
    h = dt / n_sub
    target = 0.0 if hand.intent.hesitating else 1.0
    relax = 1.0 - np.exp(-h / p.onset_s) if p.onset_s > 0 else 1.0
    xi, drift, gain, lead = hand.x.copy(), np.zeros(p.n_axes), hand._gain, hand._lead
    for s in range(n_sub):
        lead += (target - lead) * relax
        gain += (lead - gain) * relax
        mu = gain * p.theta * (hand.goal - (xi if seen is None else seen))
        drift += mu / n_sub
        xi = xi + mu * h + np.sqrt(p.diffusion) * np.sqrt(h) * noise.normal[s] + noise.axis_jump[s]
        xi = xi + noise.sync_jump[s]
    sync = bool(noise.sync_jumped.any())
    return xi, drift, noise.axis_jumped.any(axis=0) | sync, (noise.axis_jump + noise.sync_jump).sum(axis=0)


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("closed", [False, True])
def test_step_equals_the_numpy_reference_bitwise(substeps, closed):
    p = OperatorParams.make(3, sync_rate=0.5, hesitation_rate=1.0, onset_s=0.3)
    gen = np.random.default_rng(9)
    hand = HandProcess(p, default_goals(3), scenario="tour", rng=gen, substeps=substeps)
    steps = 0.05 * (1.0 + 0.3 * gen.uniform(-1.0, 1.0, 400))
    noise = draw_step_noise(p, steps, substeps=substeps, rng=gen)
    robot, jumped = hand.x.copy(), 0
    for dt, nz in zip(steps, noise, strict=True):
        seen = robot if closed else None
        hand.observe(seen)  # judge the last step first, as step() does
        x, drift, jumps, disp = _numpy_step(hand, dt, seen, nz)
        out = hand.step(dt, seen, noise=nz)
        for a, b in ((out.x, x), (out.drift, drift), (out.jumped, jumps), (out.jump_displacement, disp)):
            assert np.array_equal(a, b)
        robot = robot + 0.4 * (out.x - robot)
        jumped += int(out.jumped.any())
    assert jumped >= 10  # jumps and synchronous jumps were exercised
