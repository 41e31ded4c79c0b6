"""The episode loop on real MuJoCo (mocks only for the loop's logic): success, determinism, faults."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from psychic.control import Command, DirectTeleop, MPCConfig
from psychic.sim import make_scene
from psychic.sim.episode import run_episode
from psychic.sim.metrics import yield_time
from psychic.sim.operator import SimulatedOperator

from psychic.exceptions import SimulationError, ValidationError

_TIMING = {"solve_time", "step_time", "stage_time"}


@pytest.fixture(autouse=True)
def _tmp_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    yield
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_pick_and_place_under_direct_teleop_with_a_noiseless_operator():
    scene = make_scene("two-goal")
    ep = run_episode(scene, SimulatedOperator("jdd", noiseless=True), "direct", seed=0)
    m, rec = ep.metrics, ep.record
    assert m.success
    assert [e for _, e in rec.events] == ["grasp", "release", "success"]
    pick, place = scene.operator_goals[list(scene.targets)]
    start_obj, end_obj = rec.object_p[0], rec.object_p[-1]
    np.testing.assert_allclose(start_obj, pick, atol=1e-3)
    assert np.linalg.norm(end_obj[:2] - place[:2]) < 0.03  # on the place pedestal
    assert abs(end_obj[2] - scene.place_point[2]) < 2e-3
    # it was carried: between grasp and release the object moved with the gripper
    carried = rec.grasped
    assert carried.sum() > 20
    np.testing.assert_allclose(rec.object_p[carried][5:], rec.p[carried][5:], atol=5e-3)
    assert m.target_times[0] < m.target_times[1] <= m.time_to_goal
    assert m.disagreement == 0.0 and m.assistance == 0.0  # direct teleoperation by construction
    assert m.fallbacks == {}


def _arrays(ep):
    rec = ep.record
    out = {}
    for f in dataclasses.fields(rec):
        if f.name in _TIMING or f.name in ("models", "events"):
            continue
        v = getattr(rec, f.name)
        out[f.name] = v
    return out


def test_seeded_episodes_are_bitwise_deterministic():
    scene = make_scene("change-of-mind")
    # A generous deadline: a solve cut short by wall time would make the run depend on load.
    cfg = MPCConfig(deadline_s=1.0)
    a = run_episode(scene, SimulatedOperator(), "mpc", seed=5, config=cfg, max_duration=6.0)
    b = run_episode(scene, SimulatedOperator(), "mpc", seed=5, config=cfg, max_duration=6.0)
    c = run_episode(scene, SimulatedOperator(), "mpc", seed=6, config=cfg, max_duration=6.0)
    ra, rb = _arrays(a), _arrays(b)
    for key, va in ra.items():
        vb = rb[key]
        if isinstance(va, dict):
            for f in va:
                np.testing.assert_array_equal(va[f], vb[f], err_msg=key)
        elif va is not None:
            np.testing.assert_array_equal(va, vb, err_msg=key)
    assert a.record.events == b.record.events
    assert a.metrics.to_dict() | {"solve_time_median": 0, "solve_time_max": 0} == b.metrics.to_dict() | {
        "solve_time_median": 0,
        "solve_time_max": 0,
    }
    assert a.hand_track == b.hand_track
    assert not np.array_equal(a.record.hand, c.record.hand[: len(a.record.hand)])


class _NaNController:
    """A controller that (wrongly) emits a NaN acceleration at its third step."""

    def __init__(self):
        self.config = MPCConfig()
        self.n = 0

    def reset(self):
        self.n = 0

    def step(self, state, hand, belief=None, t=None, *, hand_t=None):
        self.n += 1
        u = np.array([0.0, np.nan, 0.0]) if self.n == 3 else np.zeros(3)
        plan = np.zeros((self.config.horizon + 1, 3))
        return Command(u, plan, plan, 0.0, None, "policy", 0.0, 0.0, None)


def test_nan_command_is_caught_and_reported():
    scene = make_scene("single-goal")
    with pytest.raises(SimulationError, match=r"non-finite acceleration .*control period 2"):
        run_episode(scene, SimulatedOperator(), _NaNController(), seed=0)


def test_metrics_from_the_record():
    scene = make_scene("single-goal")
    ep = run_episode(scene, SimulatedOperator("jdd", noiseless=True), DirectTeleop(MPCConfig()), seed=1)
    rec, m = ep.record, ep.metrics
    assert ep.controller == "direct"
    assert m.path_length == pytest.approx(np.sum(np.linalg.norm(np.diff(rec.p, axis=0), axis=1)))
    jerk = np.diff(rec.u, axis=0) / scene.control_dt
    assert m.jerk == pytest.approx(np.sqrt(np.mean(np.sum(jerk**2, axis=1))))
    # the noiseless operator heads for one known goal: det inference locks on within 0.3 s and
    # stays, and the accuracy is the share of steps from the lock on
    goal = scene.goal_sequence[0]
    lock = int(np.argmax(rec.belief_index == goal))
    assert rec.t[lock] <= 0.3 and np.all(rec.belief_index[lock:] == goal)
    assert m.goal_accuracy == pytest.approx((rec.n_steps - lock) / rec.n_steps)
    # the hand track is what the inference received, in order
    np.testing.assert_array_equal(ep.hand_track.x, rec.sample[rec.fresh])
    assert ep.hand_track.meta["scene"] == "single-goal"
    np.testing.assert_array_equal(ep.hand_track.goals, scene.known_goals)


def test_yield_time_against_a_constructed_record():
    t = np.arange(10) * 0.1
    goals = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    idx = np.array([0] * 4 + [1] * 6)
    p = np.zeros((10, 3))
    v = np.tile([0.2, 0.0, 0.0], (10, 1))  # heading for goal 0 ...
    v[7:] = [0.0, 0.2, 0.0]  # ... until 0.3 s after the switch at t = 0.4
    switch, yld = yield_time(t, p, v, idx, goals)
    assert switch == pytest.approx(0.4) and yld == pytest.approx(0.3)
    assert np.isnan(yield_time(t, p, v, np.zeros(10, int), goals)[1])


def test_unlisted_goal_runs_disc_inference():
    scene = make_scene("unlisted-goal")
    unlisted = scene.operator_goals[-1]
    for seed in (0, 1):
        # lingering 3 s after success: the hand settles at the goal, and with it the dynamic goal
        ep = run_episode(scene, SimulatedOperator("jdd"), "direct", seed=seed, linger_s=3.0)
        assert ep.inference == "disc" and ep.metrics.success
        rec = ep.record
        settled = rec.settled > 0.9
        assert settled.sum() > 20
        # while settled, the discovered goal is labelled -1 and sits at the unlisted goal, far
        # from every known one
        assert np.all(rec.belief_index[settled] == -1)
        assert np.median(np.linalg.norm(rec.belief_goal[settled] - unlisted, axis=1)) < 0.07
        near_known = np.linalg.norm(rec.belief_goal[settled][:, None] - scene.known_goals[None], axis=2)
        assert np.median(near_known.min(axis=1)) > 0.3


def test_stale_input_reaches_the_controllers_stale_path():
    scene = make_scene("single-goal")
    op = SimulatedOperator("jdd", noiseless=True, latency_s=0.4)  # older than stale_after_s
    ctrl = DirectTeleop(MPCConfig())
    ep = run_episode(scene, op, ctrl, seed=0, max_duration=2.0)
    assert sum(ctrl.stats["no_hand"].values()) == ep.record.n_steps  # every sample is stale
    np.testing.assert_array_equal(ep.record.p[-1], scene.start)  # the robot held still


def test_bad_episode_arguments():
    scene = make_scene("single-goal")
    op = SimulatedOperator()
    with pytest.raises(ValidationError, match="controller"):
        run_episode(scene, op, "autopilot")
    with pytest.raises(ValidationError, match="inference"):
        run_episode(scene, op, "direct", inference="psychic")
    with pytest.raises(ValidationError, match="MPC needs"):
        run_episode(scene, op, "mpc", inference=None)
    with pytest.raises(ValidationError, match="scene"):
        run_episode("single-goal", op, "direct")
    with pytest.raises(ValidationError, match="operator"):
        run_episode(scene, "jdd", "direct")


def test_recorded_beliefs_are_the_inference_on_the_hand_track():
    """The record's belief columns, KM terms included (computed in one go from the beliefs' raw
    moments when the episode ends), are bit for bit what OnlineInference gives on the hand
    track, step by step; NaN before the first belief."""
    from psychic.sim.episode import INFERENCE_DEFAULTS

    from psychic import OnlineInference

    scene = make_scene("two-goal")
    ep = run_episode(scene, SimulatedOperator(dropout=0.2), "direct", seed=8, max_duration=6.0)
    rec = ep.record
    inference = OnlineInference(scene.control_dt, scene.known_goals, "det", **INFERENCE_DEFAULTS)
    beliefs = inference.run(ep.hand_track)
    which = np.cumsum(rec.fresh) - 1  # the belief in force at each step
    assert rec.fresh.sum() == len(beliefs) and not rec.fresh.all()  # dropouts: steps without one
    for k in range(rec.n_steps):
        if which[k] < 0:
            assert np.all(np.isnan(rec.settled[k])) and all(np.all(np.isnan(v[k])) for v in rec.km.values())
            continue
        b = beliefs[which[k]]
        assert rec.settled[k] == b.settled and rec.belief_index[k] == b.goal_index
        np.testing.assert_array_equal(rec.dynamic_goal[k], b.dynamic_goal)
        np.testing.assert_array_equal(rec.goal_weights[k], b.goal_weights)
        for f, values in rec.km.items():
            np.testing.assert_array_equal(values[k], getattr(b.km, f), err_msg=f)


def test_a_belief_without_raw_moments_is_recorded_with_its_own_km(monkeypatch):
    """Beliefs that carry ``km`` but not ``km_moments`` (built by hand, or another inference)
    are recorded with their own KM terms, not zeros."""
    import psychic.sim.episode as episode_module

    real = episode_module.OnlineInference.update
    seen = []

    def without_moments(self, t, x):
        b = real(self, t, x)
        b = dataclasses.replace(b, km_moments=None)
        seen.append(b)
        return b

    monkeypatch.setattr(episode_module.OnlineInference, "update", without_moments)
    ep = run_episode(make_scene("single-goal"), SimulatedOperator(), "direct", seed=3, max_duration=3.0)
    rec, which = ep.record, np.cumsum(ep.record.fresh) - 1
    checked = 0
    for k in range(rec.n_steps):
        if which[k] >= 0:
            for f, values in rec.km.items():
                np.testing.assert_array_equal(values[k], getattr(seen[which[k]].km, f), err_msg=f)
            checked += bool(np.any(seen[which[k]].km.m2 != 0))
    assert checked > 20  # non-zero KM terms were recorded as they are
