"""Arbitration: the confidence ramp, jump yield and recovery with its time constant, motion,
opposition, the workspace and discovered goals, against the closed forms of its docstring."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from psychic.control import NO_JUMP, MPCConfig, arbitration, confidence_ramp

import psychic

CFG = MPCConfig()
GOAL = np.array([0.3, 0.25, 0.05])


def belief(weights=(0.7, 0.2, 0.1), goal=GOAL, index=0, jump=(0, 0, 0), sync=False, settled=1.0,
           velocity=(0.0, 0.0, 0.0), t=0.0):  # fmt: skip
    goal = np.asarray(goal, dtype=float)
    return psychic.Belief(
        t=t, n_samples=10, goal=goal, goal_index=index, goal_weights=np.asarray(weights, dtype=float),
        jump=np.asarray(jump, bool), synchronous=sync, settled=settled, settled_axes=np.full(3, settled),
        velocity=np.asarray(velocity, float), dynamic_goal=goal, km=None, model=None, prediction=goal,
    )  # fmt: skip


def test_ramp_on_the_margin_and_on_the_top_weight():
    lo, hi = CFG.confidence_ramp
    for p1, p2 in [(0.5, 0.45), (0.55, 0.3), (0.7, 0.2), (0.9, 0.05), (1.0, 0.0)]:
        a = arbitration(belief((p1, p2, 1 - p1 - p2)), CFG)
        margin = p1 - p2
        want = CFG.alpha_max * min(max((margin - lo) / (hi - lo), 0), 1)
        assert a.alpha == pytest.approx(want, abs=1e-12) and a.confidence == pytest.approx(margin)
    top = CFG.replace(confidence="top", confidence_ramp=(0.5, 0.9))
    a = arbitration(belief((0.7, 0.2, 0.1)), top)
    assert a.alpha == pytest.approx(CFG.alpha_max * (0.7 - 0.5) / 0.4)
    # a ramp, not the argmax: alpha moves continuously with the weights
    alphas = [arbitration(belief((p, 1 - p - 0.05, 0.05)), CFG).alpha for p in np.linspace(0.5, 0.9, 41)]
    assert np.all(np.diff(alphas) >= 0) and np.max(np.diff(alphas)) < 0.05 and alphas[-1] > alphas[0]
    assert confidence_ramp(math.nan, 0.2, 0.6) == 0.0


def test_jump_yield_and_recovery_with_the_time_constant():
    tau = CFG.jump_recovery_s
    full = arbitration(belief((1.0, 0, 0)), CFG).alpha
    a = arbitration(belief((1.0, 0, 0), jump=(1, 0, 0), t=1.0), CFG, t=1.0)
    assert a.alpha == pytest.approx(full * (1 - CFG.jump_depth)) and a.memory == (1.0, CFG.jump_depth)
    later = arbitration(belief((1.0, 0, 0), t=1.0 + tau), CFG, memory=a.memory, t=1.0 + tau)
    assert later.alpha == pytest.approx(full * (1 - CFG.jump_depth * math.exp(-1)))
    # a synchronous jump removes more; the same belief seen twice is not a second jump
    s = arbitration(belief((1.0, 0, 0), jump=(1, 1, 1), sync=True, t=2.0), CFG, t=2.0)
    assert s.alpha == pytest.approx(full * (1 - CFG.sync_jump_depth))
    again = arbitration(belief((1.0, 0, 0), jump=(1, 1, 1), sync=True, t=2.0), CFG, memory=s.memory, t=2.1)
    assert again.memory == s.memory
    # a small jump soon after a big one keeps what is left of the big one
    small = arbitration(belief((1.0, 0, 0), jump=(0, 1, 0), t=2.1), CFG, memory=s.memory, t=2.1)
    assert small.memory.depth == pytest.approx(
        max(CFG.jump_depth, CFG.sync_jump_depth * math.exp(-0.1 / tau))
    )
    # recovered after 5 tau to within exp(-5)
    late = arbitration(belief((1.0, 0, 0), t=9.0), CFG, memory=small.memory, t=2.1 + 5 * tau)
    assert late.alpha == pytest.approx(full * (1 - small.memory.depth * math.exp(-5)))


def test_motion_and_opposition():
    hand = np.array([0.0, 0.0, 0.05])
    to_goal = (GOAL - hand) / np.linalg.norm(GOAL - hand)
    full = arbitration(belief((1.0, 0, 0)), CFG, hand=hand).alpha
    fast_toward = arbitration(belief((1.0, 0, 0), settled=0.0, velocity=to_goal * 1.0), CFG, hand=hand)
    assert fast_toward.alpha == pytest.approx(full * (1 - CFG.motion_depth)) and fast_toward.yield_factor == 1
    half_settled = arbitration(belief((1.0, 0, 0), settled=0.5, velocity=to_goal * 0.25), CFG, hand=hand)
    assert half_settled.motion_factor == pytest.approx(1 - CFG.motion_depth * 0.5 * 0.25 / CFG.fast_speed)
    away = arbitration(belief((1.0, 0, 0), velocity=-to_goal * 0.2), CFG, hand=hand)
    assert away.alpha == 0 and away.goal is None and away.yield_factor == 0
    slow_away = arbitration(belief((1.0, 0, 0), velocity=-to_goal * 0.05), CFG, hand=hand)
    assert slow_away.yield_factor == pytest.approx(1 - 0.05 / CFG.yield_speed)
    side = np.cross(to_goal, [0, 0, 1.0])
    oblique = -to_goal * 0.5 + side * 0.5
    o = arbitration(belief((1.0, 0, 0), velocity=oblique), CFG, hand=hand)
    assert o.yield_factor == pytest.approx(1 - 0.5 / np.linalg.norm(oblique) * 1.0)


def test_a_direction_beyond_float_range_gives_no_assistance_and_no_nan():
    """A finite velocity or position so large that the cosine to the goal overflows (inf / inf):
    the yield factor is 0, not NaN, and nothing is assisted."""
    hand = np.array([0.0, 0.0, 0.05])
    far = np.array([-1e300, -1e300, 0.0])
    for velocity, robot in (((1e300, 1e300, 0.0), far), ((1e300, -1e300, 0.0), -far)):
        a = arbitration(belief((1.0, 0, 0), velocity=velocity), CFG, hand=hand, robot=robot)
        fields = [a.alpha, a.confidence, a.ramp, a.jump_factor, a.motion_factor, a.yield_factor]
        assert all(math.isfinite(f) for f in fields), a
        assert a.yield_factor == 0.0 and a.alpha == 0.0 and a.goal is None and a.reason == "yielded"
    assert arbitration(belief((1.0, 0, 0), velocity=(0.01, 0, 0)), CFG, hand=hand).alpha > 0  # the same, sane


def test_workspace_disc_and_bad_beliefs():
    assert arbitration(belief((1.0, 0, 0), goal=(0.3, 0.25, -0.1)), CFG).alpha == 0  # below the table
    assert arbitration(None, CFG).alpha == 0
    assert arbitration(belief((np.nan, 0.5, 0.5)), CFG).alpha == 0
    assert arbitration(belief(()), CFG).alpha == 0
    lo = CFG.disc_settled
    assert arbitration(belief((), index=-1, settled=lo), CFG).alpha == 0
    d = arbitration(belief((), index=-1, settled=0.9), CFG)
    assert d.alpha == pytest.approx(CFG.alpha_max * (0.9 - lo) / (1 - lo))
    np.testing.assert_array_equal(d.goal, GOAL)
    outside = arbitration(belief((), index=-1, settled=1.0, goal=(0.0, 0.0, 0.9)), CFG)
    assert outside.alpha == 0 and outside.reason == "goal outside the workspace"
    assert arbitration(belief((1.0, 0, 0)), CFG.replace(alpha_max=0.0)).alpha == 0


finite_or_not = st.one_of(st.floats(-2, 2), st.sampled_from([math.nan, math.inf, -math.inf, 1e300]))


@settings(max_examples=300, deadline=None)
@given(
    weights=st.lists(finite_or_not, max_size=4), goal=st.lists(finite_or_not, min_size=3, max_size=3),
    velocity=st.lists(finite_or_not, min_size=3, max_size=3), settled=finite_or_not,
    index=st.integers(-1, 3), jump=st.lists(st.booleans(), min_size=3, max_size=3), sync=st.booleans(),
    t=finite_or_not, hand=st.one_of(st.none(), st.lists(finite_or_not, min_size=3, max_size=3)),
)  # fmt: skip
def test_alpha_is_always_within_zero_and_alpha_max(
    weights, goal, velocity, settled, index, jump, sync, t, hand
):
    b = belief(weights, goal, index, jump, sync, settled, velocity, t)
    a = arbitration(b, CFG, hand=None if hand is None else np.array(hand), memory=NO_JUMP, t=t)
    assert 0.0 <= a.alpha <= CFG.alpha_max
    if a.alpha > 0:
        assert CFG.in_workspace(a.goal)
    else:
        assert a.goal is None
