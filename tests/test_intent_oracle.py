"""The intent oracle (benchmarks/intent_oracle.py) and the limits' bound (benchmarks/limits_bound.py).

The oracle must tell the controllers exactly the simulated operator's intent at every step and
change nothing else (not the operator's course, not the other belief fields); the bound must
be what the limits allow (its witness passes the gate's clip unchanged, one step less is
infeasible) and never above any controller's time to goal on the same seeds.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "intent_oracle.py"
_spec = importlib.util.spec_from_file_location("benchmark_intent_oracle", _PATH)
io = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(io)
lb = io.limits_bound

from psychic.control import MPCConfig  # noqa: E402
from psychic.control.limits import clip_command  # noqa: E402
from psychic.sim import SimulatedOperator, make_scene, run_episode, run_experiment  # noqa: E402


def _told_episode(scenario: str, name: str, seed: int):
    scene = make_scene(scenario)
    operator = SimulatedOperator("jdd")
    ctrl = io.told_controller(name, scene, operator)
    return scene, ctrl, run_episode(scene, operator, ctrl, seed=seed)


@pytest.mark.parametrize("scenario", ["change-of-mind", "unlisted-goal"])
def test_the_told_belief_is_the_operators_intent_at_every_step(scenario):
    scene, ctrl, ep = _told_episode(scenario, "mpc", 11)
    rec = ep.record
    told = ctrl.told
    assert len(told) == rec.n_steps and all(b is not None for b in told)
    # the intent the wrapper tells at step k governs the operator's step k -> k+1, which the
    # record stores (as the operator's goal_index) at step k+1
    index = np.array([b.goal_index for b in told])
    np.testing.assert_array_equal(index[:-1], rec.goal_index[1:])
    if scenario == "change-of-mind":
        assert np.unique(index).tolist() == [0, 2]  # the switch happened and was told at once
    else:
        assert np.unique(index).tolist() == [3]  # the unlisted goal, as one more goal
    for b in told:
        np.testing.assert_array_equal(b.goal, scene.operator_goals[b.goal_index])
        assert b.goal_probs.shape == (scene.operator_goals.shape[0],)
        assert b.goal_probs[b.goal_index] == 1.0 and b.goal_probs.sum() == 1.0
        assert np.count_nonzero(b.goal_probs) == 1
        # everything else is the inferred belief's own
        for name in ("model", "jump", "settled", "velocity", "t", "synchronous", "goal_weights"):
            assert getattr(b, name) is getattr(b.inferred, name)
    # the loop recorded the inferred beliefs, not the told ones
    np.testing.assert_array_equal(rec.belief_index, [b.inferred.goal_index for b in told])
    assert ep.metrics.success


def test_the_point_robots_told_belief_is_its_hands_intent():
    ex = io.load("examples/assist_point_robot.py", "test_intent_oracle_example")
    seen = []

    def wrap(ctrl, hand):
        told = io.told(ctrl, hand)
        seen.append((told, hand))
        return told

    ex.run("hindsight", 3, 1, 15.0, wrap=wrap)  # run 1: a change of mind
    told, hand = seen[0]
    index = np.array([b.goal_index for b in told.told])
    assert np.unique(index).tolist() == sorted(set(hand.goal_sequence))  # both goals told, in turn
    first = int(np.argmax(index != index[0]))
    assert first > 0 and np.all(index[:first] == hand.goal_sequence[0]) and np.all(index[first:] == index[-1])
    for b in told.told:
        np.testing.assert_array_equal(b.goal, hand.goals[b.goal_index])
        np.testing.assert_array_equal(b.goal_probs, np.eye(3)[b.goal_index])


def test_telling_the_intent_leaves_the_operators_course_unchanged():
    """Direct teleoperation ignores the belief: wrapped, the episode must be bitwise the same."""
    scene = make_scene("change-of-mind")
    plain = run_episode(scene, SimulatedOperator("jdd"), "direct", seed=5).record
    _, _, ep = _told_episode("change-of-mind", "direct", 5)
    told = ep.record
    for field in ("t", "p", "v", "u", "hand", "sample", "goal_index", "belief_goal", "settled"):
        np.testing.assert_array_equal(getattr(told, field), getattr(plain, field), err_msg=field)


def test_the_online_runs_are_the_experiments_episodes(lifted_deadline):
    exp = run_experiment(["hindsight", "mpc"], ["single-goal"], n_episodes=2, seed=0)
    for row in exp.episodes.itertuples():
        m = io.scene_episode(row.scenario, row.controller, int(row.seed)).metrics
        assert m.time_to_goal == row.time_to_goal and m.success == row.success


def test_the_bound_is_below_every_controllers_time_to_goal():
    import pandas as pd

    df = pd.DataFrame(io.point_robot_rows(5, 2, 8.0) + io.scene_rows(7, 1))
    for (_, _), g in df.groupby(["setting", "run"]):
        t = dict(zip(g["variant"], g["time_to_goal"], strict=True))
        fastest = min(t[v] for v in io.VARIANTS)
        assert t["bound (no jerk)"] <= t["bound"] + 1e-12  # the jerk limit can only add time
        assert t["bound (no jerk)"] <= fastest + 1e-9  # the invariant: a bound for any command sequence
        assert t["bound"] <= fastest + 1e-9  # and the jerk-limited profile too, on these seeds
        assert t["bound"] >= 0.3  # not vacuous: the goals are 0.3-0.45 m away


@pytest.mark.parametrize("jerk", [True, False])
def test_the_bound_is_attained_within_the_limits_and_tight(jerk):
    cfg = MPCConfig()
    start, goal, r = np.array([0.0, 0.0, 0.25]), np.array([0.25, -0.2, 0.05]), 0.03
    b = lb.reach_bound(start, goal, cfg, radius=r, jerk=jerk)
    assert b.time == pytest.approx(b.steps * cfg.dt) and b.accels.shape == (b.steps, 3)
    # the witness: what the gate's clip lets through unchanged, landing in the goal's polytope
    p, v, u_prev = start.copy(), np.zeros(3), np.zeros(3)
    for k, u in enumerate(b.accels):
        clipped = clip_command(u, p, v, u_prev, cfg)
        if jerk:
            np.testing.assert_allclose(clipped, u, atol=1e-7, err_msg=f"step {k}")
        assert np.all(np.abs(u) <= cfg.max_accel + 1e-9)
        p, v, u_prev = p + v * cfg.dt + 0.5 * cfg.dt**2 * u, v + u * cfg.dt, u
        np.testing.assert_allclose(p, b.positions[k + 1], atol=1e-12)
        assert np.all(np.abs(v) <= cfg.max_speed + 1e-7)
    for q in b.positions[-3:]:
        assert np.max(lb.DIRECTIONS @ (q - goal)) <= r + 1e-7
        assert np.linalg.norm(q - goal) <= 1.2 * r
    # one step less cannot be done
    n = b.steps - 2
    assert lb.feasible_profile(start, [(goal, [n - 1, n, n + 1])], n + 1, cfg, radius=r, jerk=jerk) is None


def test_the_bound_of_a_straight_move_against_the_continuous_floor():
    """Along one axis the arrival instant is no earlier than the continuous-time speed and
    acceleration floor for the distance to the radius, and within two steps of stopping there."""
    cfg = MPCConfig()
    for distance in (0.1, 0.3, 0.6):
        start, goal = np.array([-0.3, 0.0, 0.2]), np.array([-0.3 + distance, 0.0, 0.2])
        b = lb.reach_bound(start, goal, cfg, radius=0.03, jerk=False)
        arrive = (b.steps - 2) * cfg.dt
        floor = lb.continuous_reach_floor(distance - 0.03, cfg)
        stop = floor + cfg.max_speed / (2 * cfg.max_accel) if distance - 0.03 > 0.25 else 2 * floor
        assert floor - 1e-9 <= arrive <= stop + 2 * cfg.dt, (distance, arrive, floor)


def test_pick_and_place_bound_holds_the_order_of_the_task():
    scene = make_scene("two-goal")
    cfg = io.scene_config(scene)
    pick, place = scene.operator_goals[0], scene.operator_goals[1]
    b = lb.pick_place_bound(scene.start, pick, place, cfg, radius=0.032, release_speed=0.102)
    reach = lb.reach_bound(scene.start, pick, cfg, radius=0.032)
    legs = reach.time + lb.reach_bound(pick, place, cfg, radius=0.032).time
    assert reach.time < b.time <= legs + 3 * cfg.dt  # after the grasp, not slower than two stops
    q = b.positions
    near_pick = np.flatnonzero(np.max((q - pick) @ lb.DIRECTIONS.T, axis=1) <= 0.032 + 1e-7)
    near_place = np.flatnonzero(np.max((q - place) @ lb.DIRECTIONS.T, axis=1) <= 0.032 + 1e-7)
    assert near_pick.size >= 3 and near_place.size >= 3 and near_pick.max() < near_place.min()
    assert b.steps - 1 == near_place.max()  # released at the last instant near the place goal
    assert math.isfinite(b.time)


def test_main_smoke_on_the_point_robot(capsys):
    out = io.main(["--smoke", "--only", "robot"])
    text = capsys.readouterr().out
    assert "Decomposition" in text and out["reproduced"] is None
    r = out["results"]["point robot"]
    t, d = r["times"], r["decomposition"]
    for c in ("hindsight", "mpc"):
        assert d[c]["above bound"] == pytest.approx(1 - t["bound"][0] / t[c][0], rel=1e-12)
        gap = t[c][0] - t["bound"][0]
        assert d[c]["removed by true intent"] == pytest.approx((t[c][0] - t[c + "*"][0]) / gap, rel=1e-12)
    assert r["target"] == pytest.approx(0.85 * t["hindsight"][0])


def test_mpc_settings_from_the_command_line():
    assert io.parse_value("inf") == math.inf and io.parse_value("0.3") == 0.3 and io.parse_value("20") == 20
    assert io.parse_value("True") is True and io.parse_value("margin") == "margin"
    assert io.parse_value("0.1:0.4") == (0.1, 0.4)
    ex = io.load("examples/assist_point_robot.py", "test_intent_oracle_example_config")
    built = []

    def note(ctrl, hand):
        built.append(ctrl)
        return ctrl

    ex.run("mpc", 3, 0, 2.0, wrap=io.reconfigured({"assist_radius": math.inf}, note))
    assert built[0].config.assist_radius == math.inf
    assert built[0].config.replace(assist_radius=MPCConfig().assist_radius) == MPCConfig()
