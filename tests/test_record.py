"""The Rerun adapter: files written, verified by rerun's own CLI and read back exactly."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import psychic
from psychic.exceptions import RecordingError, ValidationError
from psychic.record import (
    MAGIC,
    Recording,
    read_recording,
    read_summary,
    verify_recording,
)


def _trajectory(n=40, seed=0):
    rng = np.random.default_rng(seed)
    # Irregular float times that a nanosecond timeline would round: the embedding must not.
    t = np.cumsum(rng.uniform(0.03, 0.07, n)) + 1 / 3
    return psychic.Trajectory(
        t, rng.normal(size=(n, 3)), goals=psychic.default_goals(3), name="ep", meta={"seed": 3, "tag": "x"}
    )


def _write(path, traj):
    n = traj.n_samples
    steps = np.arange(n)
    with Recording(path, recording_id="ep-0003", application_id="psychic-test") as rec:
        rec.boxes("world/table", [[0, 0, -0.02]], [[0.5, 0.5, 0.02]], labels=["table"])
        rec.points("world/goals", traj.goals, radii=0.02)
        rec.series("series/belief", traj.t, steps, np.full((n, 3), 1 / 3), names=["g0", "g1", "g2"])
        rec.point_track("world/robot", traj.t, steps, traj.x)
        rec.strips("world/plan", traj.t, steps, np.repeat(traj.x[:, None, :], 5, axis=1))
        rec.point_sets("world/reach", traj.t[:2], steps[:2], [np.zeros((4, 3)), np.ones((6, 3))])
        texts, levels = ["jump", "change of mind"], ["INFO", "WARN"]
        rec.events("events", traj.t[[3, 9]], steps[[3, 9]], texts, levels=levels)
        rec.trajectory(traj)
        rec.values("episode/summary", json='{"success": true, "time_to_goal": 2.5}')
    return rec


def test_recording_is_a_verified_rrd_with_the_entities_and_exact_trajectory(tmp_path):
    traj = _trajectory()
    path = tmp_path / "sub" / "run.rrd"
    rec = _write(path, traj)
    assert rec.path == path
    assert path.read_bytes()[:4] == MAGIC
    verify_recording(path)
    contents = read_recording(path)
    assert (contents.application_id, contents.recording_id) == ("psychic-test", "ep-0003")
    assert {"world/robot", "world/plan", "world/reach", "series/belief", "events", "episode/hand"} <= set(
        contents.temporal
    )
    assert {"world/table", "world/goals", "episode/summary"} <= set(contents.static)
    robot = contents.temporal["world/robot"]
    np.testing.assert_array_equal(robot["step"].to_numpy(), np.arange(traj.n_samples))
    # Points3D stores float32: the viewer track is close, the embedded trajectory exact.
    xyz = np.stack([np.asarray(c)[0] for c in robot["Points3D:positions"]])
    np.testing.assert_allclose(xyz, traj.x, rtol=1e-6, atol=1e-6)
    sim_time = robot["sim_time"].to_numpy().astype("timedelta64[ns]").astype(np.int64) * 1e-9
    np.testing.assert_allclose(sim_time, traj.t, atol=1e-9)
    events = contents.temporal["events"]
    assert [str(np.asarray(v)[0]) for v in events["TextLog:text"]] == ["jump", "change of mind"]
    np.testing.assert_array_equal(events["step"].to_numpy(), [3, 9])
    reach = contents.temporal["world/reach"]
    assert [len(c) for c in reach["Points3D:positions"]] == [4, 6]
    back = psychic.load_trajectory(path)
    assert back == traj  # t, x, goals, name, axes and meta bit for bit
    assert read_summary(path) == {"success": True, "time_to_goal": 2.5}


def test_load_trajectory_dispatches_rrd(tmp_path):
    traj = _trajectory(seed=1)
    path = tmp_path / "run.rrd"
    _write(path, traj)
    assert psychic.load_trajectory(path) == traj
    other = np.array([[0.1, 0.1, 0.1]])
    np.testing.assert_array_equal(psychic.load_trajectory(path, goals=other).goals, other)
    with pytest.raises(ValidationError, match="no such file"):
        psychic.load_trajectory(tmp_path / "missing.rrd")


def test_rerun_off_is_an_error_not_a_silent_skip(tmp_path, monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    path = tmp_path / "off.rrd"
    with pytest.raises(RecordingError, match="was not written.*RERUN=off"):
        _write(path, _trajectory())
    assert not path.exists()


def test_non_rrd_files_are_refused(tmp_path):
    fake = tmp_path / "fake.rrd"
    fake.write_text("hello")
    # rerun's verify command alone accepts it ("0 files verified"); the magic check does not.
    out = subprocess.run(["rerun", "rrd", "verify", str(fake)], capture_output=True, text=True)
    assert out.returncode == 0
    with pytest.raises(RecordingError, match="not a Rerun recording"):
        verify_recording(fake)
    with pytest.raises(RecordingError, match="not a Rerun recording"):
        read_recording(fake)
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        psychic.load_trajectory(empty)
    with pytest.raises(RecordingError, match="was not written"):
        read_recording(tmp_path / "nothing.rrd")


def test_recording_without_a_trajectory_says_what_it_holds(tmp_path):
    path = tmp_path / "bare.rrd"
    with Recording(path, recording_id="bare") as rec:
        rec.points("world/goals", psychic.default_goals(3))
    with pytest.raises(RecordingError, match="no trajectory at entity 'episode/hand'.*world/goals"):
        psychic.load_trajectory(path)
    with pytest.raises(RecordingError, match="no summary"):
        read_summary(path)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValidationError, match="recording_id"):
        Recording(tmp_path / "a.rrd", recording_id="")
    with pytest.raises(ValidationError, match=r"\.rrd"):
        Recording(tmp_path / "a.csv", recording_id="a")
    with Recording(tmp_path / "b.rrd", recording_id="b") as rec:
        with pytest.raises(ValidationError, match="t, steps"):
            rec.series("series/x", [0.0, 1.0], [0], [1.0, 2.0])
        with pytest.raises(ValidationError, match="traj"):
            rec.trajectory(np.zeros((3, 3)))


def test_import_psychic_does_not_import_rerun():
    code = "import sys, psychic; print(sorted(m for m in ('rerun', 'mujoco') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_header_and_summary_are_strict_json(tmp_path):
    """A figure that does not apply is null in the file and None read back, numpy numbers are plain;
    NaN in a trajectory's meta is refused, naming the field."""
    from psychic.record import summary_json

    text = summary_json({"yield_time": float("nan"), "times": np.array([1.5, np.inf]), "n": np.int64(3)})
    assert text == '{"yield_time": null, "times": [1.5, null], "n": 3}'
    path = tmp_path / "run.rrd"
    with Recording(path, recording_id="strict") as rec:
        rec.trajectory(_trajectory())
        rec.values("episode/summary", json=text)
    assert read_summary(path) == {"yield_time": None, "times": [1.5, None], "n": 3}
    assert psychic.load_trajectory(path) == _trajectory()
    bad = psychic.Trajectory([0.0, 0.1], [[0.0], [0.1]], meta={"gain": float("nan")})
    with Recording(tmp_path / "bad.rrd", recording_id="bad") as rec:
        refused = r"header: cannot be written as strict JSON: header.meta.gain"
        with pytest.raises(ValidationError, match=refused):
            rec.trajectory(bad)


def test_a_recording_with_nan_in_its_summary_reads_it_as_none(tmp_path):
    """Recordings written before summaries were strict JSON hold NaN tokens: they read as None (the
    null written now); text that is not JSON is refused naming the file and entity."""
    path = tmp_path / "old.rrd"
    with Recording(path, recording_id="old") as rec:
        rec.values("episode/summary", json='{"yield_time": NaN, "times": [1.5, Infinity]}')
        rec.values("episode/broken", json="{not json")
    assert read_summary(path) == {"yield_time": None, "times": [1.5, None]}
    with pytest.raises(ValidationError, match=r"old.rrd: episode/broken summary: not valid JSON"):
        read_summary(path, entity="episode/broken")
