"""The operator's side one period ahead in a second process: the same episodes bit for bit,
errors and a dead child reported, beliefs sent with their deferred fields pending."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import pickle

import numpy as np
import pytest
from psychic.control import Command, DirectTeleop, MPCConfig
from psychic.sim import make_scene
from psychic.sim.episode import run_episode
from psychic.sim.operator import SimulatedOperator
from psychic.sim.stream import OperatorStream, can_run_ahead

from psychic import Belief, OnlineInference
from psychic.exceptions import SimulationError, ValidationError

needs_fork = pytest.mark.skipif(not can_run_ahead(), reason="overlap is not possible here")

_TIMING = {"solve_time", "step_time", "stage_time"}


@pytest.fixture(autouse=True)
def _tmp_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = set(mp.active_children())  # (other tests' worker pools may be alive)
    yield
    assert not set(mp.active_children()) - before  # every child of this test was ended


def _assert_same_episode(a, b):
    for f in dataclasses.fields(a.record):
        if f.name in _TIMING:
            continue
        va, vb = getattr(a.record, f.name), getattr(b.record, f.name)
        if f.name == "models":
            assert list(va) == list(vb)
            for k in va:
                np.testing.assert_array_equal(va[k].parameter_vector(), vb[k].parameter_vector())
        elif isinstance(va, dict):
            assert list(va) == list(vb)
            for key in va:
                np.testing.assert_array_equal(va[key], vb[key], err_msg=f"{f.name}.{key}")
        elif isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        else:
            assert va == vb, f.name
    untimed = {"solve_time_median": 0, "solve_time_max": 0}
    assert repr(a.metrics.to_dict() | untimed) == repr(b.metrics.to_dict() | untimed)  # (NaN: repr)
    assert a.hand_track == b.hand_track


class _Still:
    """Commands no acceleration: the robot never gets there, the episode ends by giving up."""

    def __init__(self):
        self.config = MPCConfig()

    def reset(self):
        pass

    def step(self, state, hand, belief=None, t=None, *, hand_t=None):
        plan = np.zeros((self.config.horizon + 1, 3))
        return Command(np.zeros(3), plan, plan, 0.0, None, "policy", 0.0, 0.0, None)


def _replayed_reference(rec, dt):
    """``u_operator`` from a fresh DirectTeleop on the record's states and samples."""
    ref, out = DirectTeleop(MPCConfig(n_axes=3, dt=dt)), np.full_like(rec.u, np.nan)
    for k in range(rec.n_steps):
        hand = None if np.isnan(rec.sample[k]).all() else rec.sample[k]
        cmd = ref.step(np.concatenate([rec.p[k], rec.v[k]]), hand, None, rec.t[k], hand_t=rec.sample_t[k])
        if cmd.hand_valid:
            out[k] = cmd.u
    return out


@needs_fork
@pytest.mark.parametrize(
    ("scene_name", "controller", "operator", "ends"),
    [
        ("two-goal", "mpc", SimulatedOperator(), "max_duration"),
        # stale input: latency and dropouts, so some periods bring no fresh sample
        ("change-of-mind", "mpc", SimulatedOperator("noisy", latency_s=0.05, dropout=0.2), "max_duration"),
        ("unlisted-goal", "mpc", SimulatedOperator(), "max_duration"),  # disc inference
        ("single-goal", "hindsight", SimulatedOperator("laggy"), "max_duration"),
        ("single-goal", "mpc", SimulatedOperator(), "success"),
        ("change-of-mind", "blend", SimulatedOperator(), "success"),
        ("single-goal", _Still(), SimulatedOperator(), "give_up"),
    ],
)
def test_an_overlapped_episode_is_the_same_episode_bit_for_bit(scene_name, controller, operator, ends):
    scene, cfg = make_scene(scene_name), MPCConfig(deadline_s=1.0)  # no solve cut short by load
    long = (
        {"linger_s": 5.0, "give_up_s": 5.0} if ends == "max_duration" else {"linger_s": 0.3, "give_up_s": 0.4}
    )
    kw = {"seed": 3, "config": cfg, "max_duration": 10.0 if ends == "give_up" else 5.0, **long}
    one = run_episode(scene, operator, controller, **kw)
    two = run_episode(scene, operator, controller, overlap=True, **kw)
    rec, dt, t_last = one.record, scene.control_dt, one.record.t[-1]
    assert rec.fresh.sum() > 20 and one.record.models  # models rebuilt in the parent from their parts
    if ends == "max_duration":
        assert abs(t_last - 5.0) < 1e-9
    elif ends == "success":  # linger_s (a whole number of periods) after success
        assert one.metrics.success
        assert abs(t_last - (one.metrics.time_to_goal + 0.3)) < 1e-9
    else:  # give_up_s after the period whose operator step was done
        assert not one.metrics.success
        t_done = rec.t[np.argmax(rec.done)]
        assert rec.done.any() and abs(t_last - (t_done + 0.4)) < 1e-9 and t_last < 10.0
    # the operator's own command: direct teleoperation replayed on the record
    np.testing.assert_array_equal(rec.u_operator, _replayed_reference(rec, dt))
    _assert_same_episode(one, two)


@needs_fork
def test_the_overlapped_episode_ran_in_the_child():
    scene, op = make_scene("single-goal"), SimulatedOperator()
    ep = run_episode(scene, op, "direct", seed=2, max_duration=1.0, overlap=True)
    assert ep.record.n_steps == 21 and op._t == 0.0  # the caller's operator was never stepped
    run_episode(scene, op, "direct", seed=2, max_duration=1.0)
    assert abs(op._t - 1.0) < 1e-9


class _FailingOperator(SimulatedOperator):
    """Raises (or dies) at its tenth step."""

    def __init__(self, die: bool = False):
        super().__init__()
        self.die, self.n = die, 0

    def step(self, dt, seen):
        self.n += 1
        if self.n == 10:
            if self.die:
                os._exit(3)
            raise ValidationError("seen: a test failure at step 10")
        return super().step(dt, seen)


@needs_fork
def test_an_error_of_the_operator_process_is_raised_in_the_loop():
    with pytest.raises(ValidationError, match="a test failure at step 10"):
        run_episode(make_scene("single-goal"), _FailingOperator(), "mpc", seed=0, overlap=True)


@needs_fork
def test_a_dead_operator_process_is_reported():
    with pytest.raises(SimulationError, match="died .*exit code 3"):
        run_episode(make_scene("single-goal"), _FailingOperator(die=True), "mpc", seed=0, overlap=True)


@needs_fork
def test_a_stream_computes_what_the_operator_the_inference_and_the_reference_would():
    scene = make_scene("two-goal")
    cfg = MPCConfig(n_axes=3, dt=scene.control_dt)
    ops, infs, refs, results = [], [], [], []
    for ahead in (False, True):
        op = SimulatedOperator()
        first = op.reset(scene, 4)
        inf = OnlineInference(scene.control_dt, scene.known_goals, "det")
        ref = DirectTeleop(cfg)
        ops.append(op)
        infs.append(inf)
        refs.append(ref)
        with OperatorStream(op, first, inf, scene.control_dt, ahead, ref) as stream:
            got = [stream.receive()]
            for k in range(40):
                p = np.array([0.01 * k, -0.02 * k, 0.3])
                stream.request(np.concatenate([p, np.full(3, 0.1)]), k * scene.control_dt, more=k < 39)
                got.append(stream.receive())
        results.append(got)
    assert results[0][0].u_ref is None and np.isfinite(results[0][-1].u_ref).all()
    assert (
        results[0][-1].belief is None and results[0][-1].op is results[0][-2].op
    )  # the last: a reference only
    for a, b in zip(*results, strict=True):
        for f, va in a.op._asdict().items():
            np.testing.assert_array_equal(va, getattr(b.op, f), err_msg=f)
        assert (a.belief is None) == (b.belief is None) and (a.u_ref is None) == (b.u_ref is None)
        if a.u_ref is not None:
            np.testing.assert_array_equal(a.u_ref, b.u_ref)
        if a.belief is not None:
            np.testing.assert_array_equal(a.belief.goal_probs, b.belief.goal_probs)
            np.testing.assert_array_equal(a.belief.prediction, b.belief.prediction)
            np.testing.assert_array_equal(
                a.belief.model.parameter_vector(), b.belief.model.parameter_vector()
            )
    # the caller's objects stay at their reset: the child stepped its copies
    assert ops[1]._t == 0.0 < ops[0]._t
    assert infs[1].n_samples_ == 0 < infs[0].n_samples_
    assert refs[1].stats["steps"] == 0 < refs[0].stats["steps"]


def test_a_beliefs_parts_rebuild_it_without_computing_its_deferred_fields():
    scene = make_scene("two-goal")
    op = SimulatedOperator()
    step = op.reset(scene, 2)
    inf = OnlineInference(scene.control_dt, scene.known_goals, "det")
    beliefs = []
    for _ in range(30):
        beliefs.append(inf.update(step.sample_t, step.sample) if step.fresh else None)
        step = op.step(scene.control_dt, np.zeros(3))
    belief = beliefs[-1]
    lazy, values = belief.parts()
    assert set(lazy) == {"km", "model", "prediction"}
    copy = Belief.deferred(*pickle.loads(pickle.dumps((lazy, values))))
    assert "model" not in belief.__dict__  # nothing was computed by sending it
    np.testing.assert_array_equal(copy.model.parameter_vector(), belief.model.parameter_vector())
    np.testing.assert_array_equal(copy.prediction, belief.prediction)
    for f in ("m1", "m2", "diffusion", "jump_rate"):
        np.testing.assert_array_equal(getattr(copy.km, f), getattr(belief.km, f))
    for f in values:
        np.testing.assert_array_equal(getattr(copy, f), getattr(belief, f), err_msg=f)
    assert belief.parts()[0] == {}  # all computed now


@pytest.mark.parametrize("ahead", [False, pytest.param(True, marks=needs_fork)])
def test_a_stream_refuses_a_request_out_of_turn_and_after_close(ahead):
    scene = make_scene("single-goal")
    op = SimulatedOperator()
    first = op.reset(scene, 0)
    stream = OperatorStream(op, first, None, scene.control_dt, ahead)
    state = np.zeros(6)
    with pytest.raises(SimulationError, match="before the last answer"):
        stream.request(state, 0.0)  # the first answer was not received yet
    a = stream.receive()
    assert stream.receive() is a  # read again: the same answer, nothing stepped twice
    stream.request(state, 0.0)
    with pytest.raises(SimulationError, match="before the last answer"):
        stream.request(state, 0.05)
    b = stream.receive()
    twin = SimulatedOperator()
    twin.reset(scene, 0)
    np.testing.assert_array_equal(b.op.hand, twin.step(scene.control_dt, state[:3]).hand)  # one step
    stream.close()
    stream.close()  # idempotent
    with pytest.raises(SimulationError, match="after close"):
        stream.request(state, 0.05)


def test_overlap_needs_two_usable_cores(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # e.g. taskset -c 0
    assert not can_run_ahead()
    with pytest.raises(SimulationError, match=r"overlap: not possible here \(.*1 usable core"):
        run_episode(make_scene("single-goal"), SimulatedOperator(), "direct", seed=0, overlap=True)


@needs_fork
def test_an_error_that_cannot_be_pickled_arrives_as_its_message():
    class LocalError(Exception):  # a local class: pickle cannot find it by name
        pass

    class Failing(SimulatedOperator):
        def step(self, dt, seen):
            raise LocalError("the operator broke")

    with pytest.raises(SimulationError, match="overlap: LocalError: the operator broke"):
        run_episode(make_scene("single-goal"), Failing(), "direct", seed=0, overlap=True)


@needs_fork
def test_an_error_whose_class_cannot_be_rebuilt_arrives_with_its_message_and_where():
    class StepError(Exception):  # two arguments: pickle can write it but not rebuild it
        def __init__(self, step, reason):
            super().__init__(f"step {step}: {reason}")

    class Failing(SimulatedOperator):
        def step(self, dt, seen):
            raise StepError(5, "sensor glitch")

    with pytest.raises(SimulationError, match="overlap: StepError: step 5: sensor glitch") as info:
        run_episode(make_scene("single-goal"), Failing(), "direct", seed=0, overlap=True)
    assert "raise StepError(5" in str(info.value.__cause__)  # the child's traceback


@needs_fork
def test_a_stream_dropped_without_close_ends_its_child():
    import gc

    scene, op = make_scene("single-goal"), SimulatedOperator()
    stream = OperatorStream(op, op.reset(scene, 0), None, scene.control_dt, True)
    stream.receive()
    proc = stream._proc
    del stream
    gc.collect()
    proc.join(timeout=5.0)
    assert proc.exitcode == 0


class _Scribbler(DirectTeleop):
    """A controller that writes into its state input (the shipped ones copy theirs)."""

    def step(self, state, hand, belief=None, t=None, *, hand_t=None):
        cmd = super().step(state, hand, belief, t, hand_t=hand_t)
        state[:3] += 0.05
        return cmd


@needs_fork
def test_a_controller_writing_into_its_input_changes_neither_way():
    scene = make_scene("single-goal")
    kw = {"seed": 1, "max_duration": 2.0}
    runs = [
        run_episode(scene, SimulatedOperator(), _Scribbler(MPCConfig()), overlap=ov, **kw)
        for ov in (False, True)
    ]
    np.testing.assert_array_equal(runs[0].record.hand, runs[1].record.hand)
    np.testing.assert_array_equal(runs[0].record.u_operator, runs[1].record.u_operator)


@needs_fork
def test_a_sent_belief_keeps_its_read_only_arrays():
    scene = make_scene("two-goal")
    op = SimulatedOperator()
    first = op.reset(scene, 1)
    inf = OnlineInference(scene.control_dt, scene.known_goals, "det")
    with OperatorStream(op, first, inf, scene.control_dt, True) as stream:
        got = stream.receive()
        for k in range(5):
            stream.request(np.zeros(6), k * scene.control_dt)
            got = stream.receive()
    b = got.belief
    assert b is not None and not b.km_moments.flags.writeable  # as OnlineInference makes it
    with pytest.raises(ValueError, match="read-only"):
        b.km_moments[0, 0] = 1.0
