"""Scenes, physics stepping and tasks on real MuJoCo: compile, track, grasp, place, fail loudly."""

from __future__ import annotations

import numpy as np
import pytest
from psychic.sim.physics import Physics
from psychic.sim.scenes import SCENE_NAMES, make_scene
from psychic.sim.task import PickPlaceTask, ReachTask, make_task

import psychic
from psychic.exceptions import SimulationError, ValidationError


@pytest.fixture(autouse=True)
def _tmp_cwd(tmp_path, monkeypatch):
    """MuJoCo writes MUJOCO_LOG.TXT into the working directory on warnings: run in a temp one."""
    monkeypatch.chdir(tmp_path)
    yield
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists(), "MuJoCo wrote a log file into the working directory"


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_scenes_compile_with_goals_in_the_cores_frame(name):
    scene = make_scene(name)
    np.testing.assert_array_equal(scene.known_goals, psychic.default_goals(3))
    assert scene.n_substeps == 25 and scene.timestep == 0.002 and scene.control_dt == 0.05
    physics = Physics(scene)
    p, v = physics.state
    np.testing.assert_array_equal(p, scene.start)
    np.testing.assert_array_equal(v, np.zeros(3))
    # The slide joints' positions are the end-effector's world position.
    np.testing.assert_allclose(physics.data.xpos[physics.model.body("ee").id], p, atol=1e-12)
    # Goal markers sit at the goals.
    for k, g in enumerate(scene.operator_goals):
        np.testing.assert_allclose(physics.model.geom(f"goal{k}").pos, g, atol=1e-12)
    if name == "unlisted-goal":
        unlisted = scene.operator_goals[scene.goal_sequence[0]]
        assert np.min(np.linalg.norm(scene.known_goals - unlisted, axis=1)) > 0.1
        assert scene.known_index(scene.goal_sequence[0]) == -1


def test_pick_place_scene_has_a_box_resting_on_its_pedestal():
    scene = make_scene("two-goal")
    physics = Physics(scene)
    pick = scene.operator_goals[scene.targets[0]]
    physics.advance(np.zeros(3))
    for _ in range(20):
        physics.advance(np.zeros(3))
    obj, quat = physics.object_pose()
    np.testing.assert_allclose(obj, pick, atol=5e-4)  # it rests (contact penetration < 0.5 mm)
    np.testing.assert_allclose(np.abs(quat), [1, 0, 0, 0], atol=1e-6)
    names, centres, halves = scene.static_boxes()
    assert names == ["table", "pedestal_pick", "pedestal_place"]
    np.testing.assert_allclose(centres[1, 2] + halves[1, 2], pick[2] - scene.object_half, atol=1e-12)


def _track(physics, rng, n, centre, stiffness=10.0):
    """Random acceleration commands; per period the error against the exact double integrator."""
    t_c = physics.scene.control_dt
    p_err, v_err = [], []
    for _ in range(n):
        p, v = physics.state
        u = np.clip(rng.uniform(-2, 2, 3) - stiffness * (p - centre) - 2 * np.sqrt(stiffness) * v, -4, 4)
        p1, v1 = physics.advance(u)
        p_err.append(np.max(np.abs(p1 - (p + v * t_c + 0.5 * u * t_c**2))))
        v_err.append(np.max(np.abs(v1 - (v + u * t_c))))
    return np.array(p_err), np.array(v_err)


def test_end_effector_realises_the_commanded_acceleration_in_free_space():
    scene = make_scene("single-goal")
    physics = Physics(scene)
    p_err, v_err = _track(physics, np.random.default_rng(0), 400, scene.start)
    # Semi-implicit Euler with the force held over the period: p is off by a h T / 2 per period
    # (|a| <= 4 m/s², h = 2 ms, T = 50 ms: 0.2 mm); the velocity integrates exactly.
    assert p_err.max() <= 4 * scene.timestep * scene.control_dt / 2 + 1e-12
    assert v_err.max() < 1e-12


def test_end_effector_tracks_while_carrying_the_object():
    scene = make_scene("two-goal")
    physics = Physics(scene)
    pick = scene.operator_goals[scene.targets[0]]
    physics.reset(start=pick + np.array([0.01, 0.0, 0.0]))
    physics.advance(np.zeros(3))
    before, _ = physics.object_pose()
    physics.grasp()
    after, _ = physics.object_pose()
    np.testing.assert_allclose(after, before, atol=1e-12)  # the weld keeps the current pose: no snap
    above = pick + np.array([0.0, 0.0, 0.2])
    p_err, v_err = _track(physics, np.random.default_rng(1), 200, above, stiffness=40.0)
    # The first period lifts the box off its pedestal (contact and weld transient); then, clear
    # of everything, the load-compensated force tracks as in free space within the soft weld's
    # wobble.
    assert physics.data.ncon == 0
    assert p_err[0] < 3e-3 and v_err[0] < 0.1
    assert p_err[1:].max() < 3e-4 and v_err[1:].max() < 2e-3
    obj, _ = physics.object_pose()
    # The grasp offset (1 cm) decayed: the object's centre is on the grasp point.
    assert np.linalg.norm(obj - physics.state.p) < 1e-3


def _scripted_pick_place(scene, physics, task, n=300):
    events = []
    goals = scene.intended_goals
    for _ in range(n):
        p, v = physics.state
        target = goals[0] if task.phase == "pick" else goals[1]
        physics.advance(np.clip(16 * (target - p) - 8 * v, -5, 5))
        events += task.update(physics)
        if task.success:
            break
    return events


def test_pick_and_place_moves_the_object_to_the_place_goal():
    scene = make_scene("two-goal")
    physics, task = Physics(scene), make_task(scene)
    assert isinstance(task, PickPlaceTask)
    events = _scripted_pick_place(scene, physics, task)
    assert events == ["grasp", "release", "success"]
    obj, _ = physics.object_pose()
    place = scene.operator_goals[scene.targets[1]]
    assert np.linalg.norm(obj[:2] - place[:2]) < 0.03
    assert abs(obj[2] - scene.place_point[2]) < 2e-3  # resting on the place pedestal
    assert np.linalg.norm(obj - scene.operator_goals[scene.targets[0]]) > 0.5  # it really moved
    assert task.target_times[0] < task.target_times[1] <= task.success_time


def test_reach_task_records_target_times_in_order():
    scene = make_scene("change-of-mind")
    physics, task = Physics(scene), make_task(scene)
    assert isinstance(task, ReachTask) and scene.targets == (2,)
    goal = scene.operator_goals[2]
    for _ in range(200):
        p, v = physics.state
        physics.advance(np.clip(16 * (goal - p) - 8 * v, -5, 5))
        task.update(physics)
        if task.success:
            break
    assert task.success and task.success_time == task.target_times[0]
    assert np.linalg.norm(physics.state.p - goal) < scene.reach_tol


def test_physics_is_bitwise_deterministic():
    scene = make_scene("two-goal")
    runs = []
    for _ in range(2):
        physics, task = Physics(scene), make_task(scene)
        _scripted_pick_place(scene, physics, task, n=80)
        runs.append((physics.data.qpos.copy(), physics.data.qvel.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_nan_or_huge_command_is_refused_and_reported():
    physics = Physics(make_scene("single-goal"))
    before = physics.data.qpos.copy()
    with pytest.raises(SimulationError, match="non-finite acceleration"):
        physics.advance([0.0, np.nan, 0.0])
    with pytest.raises(SimulationError, match="exceeds"):
        physics.advance([1e6, 0.0, 0.0])
    np.testing.assert_array_equal(physics.data.qpos, before)  # nothing was applied
    with pytest.raises(ValidationError, match="shape"):
        physics.advance([0.0, 0.0])


def test_mujoco_warning_is_raised_not_reset(capfd):
    physics = Physics(make_scene("single-goal"))
    physics.data.ctrl[0] = np.nan  # bypassing advance's check: MuJoCo would zero it silently
    with pytest.raises(SimulationError, match="mjWARN_BADCTRL") as info:
        physics.step_raw(5)
    assert "Nan, Inf or huge value in CTRL" in str(info.value)  # MuJoCo's own text, captured
    assert physics.time > 0  # not reset to the initial state
    with pytest.raises(SimulationError, match="reset"):  # and it does not step on silently
        physics.advance(np.zeros(3))
    physics.reset()
    physics.advance(np.zeros(3))
    assert "WARNING" not in capfd.readouterr().out


def test_unstable_state_is_caught():
    scene = make_scene("two-goal")
    physics = Physics(scene)
    physics.data.qvel[physics.model.jnt_dofadr[physics.model.joint("object_free").id]] = 1e3
    with pytest.raises(SimulationError, match="unstable state"):
        physics.advance(np.zeros(3))
    physics = Physics(scene)
    physics.data.qvel[0] = np.nan
    with pytest.raises(SimulationError, match="mjWARN_BADQVEL|non-finite"):
        physics.advance(np.zeros(3))


def test_bad_scene_arguments_name_what_is_wrong():
    with pytest.raises(ValidationError, match="name: expected one of"):
        make_scene("kitchen")
    with pytest.raises(ValidationError, match="control_dt: expected a whole multiple"):
        make_scene("single-goal", control_dt=0.051)
    with pytest.raises(ValidationError, match="outside the workspace"):
        make_scene("single-goal", goals=[[0.9, 0.0, 0.1]])
    with pytest.raises(ValidationError, match="goal_sequence"):
        make_scene("two-goal", goal_sequence=[1, 1])
    with pytest.raises(ValidationError, match="unlisted_goal: .* within"):
        make_scene("unlisted-goal", unlisted_goal=psychic.default_goals(3)[0] + 0.01)
    with pytest.raises(ValidationError, match="only the 'unlisted-goal' scene"):
        make_scene("single-goal", unlisted_goal=[0.0, 0.3, 0.1])
    with pytest.raises(ValidationError, match="scene"):
        Physics("two-goal")


def test_configurable_rates():
    scene = make_scene("single-goal", timestep=0.001, control_dt=0.04)
    physics = Physics(scene)
    assert scene.n_substeps == 40
    physics.advance([1.0, 0.0, 0.0])
    assert physics.time == pytest.approx(0.04, abs=1e-12)
    np.testing.assert_allclose(physics.state.v, [0.04, 0.0, 0.0], atol=1e-12)
