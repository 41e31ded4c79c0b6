import json

import numpy as np
import pytest

from psychic import PsychicError, Trajectory, load_trajectory, save_trajectory
from psychic.trajectory import sidecar_path


def make(T=50, D=3, seed=0, irregular=False):
    rng = np.random.default_rng(seed)
    dt = 0.05 * (1 + 0.4 * rng.uniform(-1, 1, T - 1)) if irregular else np.full(T - 1, 0.05)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    x = np.cumsum(rng.normal(0, 0.01, (T, D)), axis=0)
    goals = rng.uniform(-0.3, 0.3, (2, D))
    return Trajectory(t, x, goals=goals, name="demo", meta={"operator": 7, "hand": "right"})


@pytest.mark.parametrize("fmt", [".csv", ".parquet", ".npz"])
@pytest.mark.parametrize("irregular", [False, True])
def test_round_trip_is_exact(tmp_path, fmt, irregular):
    traj = make(irregular=irregular)
    path = save_trajectory(traj, tmp_path / f"rec{fmt}")
    back = load_trajectory(path)
    assert back == traj
    np.testing.assert_array_equal(back.t, traj.t)  # %.17g in CSV: bit-exact floats
    np.testing.assert_array_equal(back.x, traj.x)
    assert back.meta == {"operator": 7, "hand": "right"}


def test_csv_header_and_sidecar(tmp_path):
    traj = make(D=2)
    path = save_trajectory(traj, tmp_path / "two.csv")
    assert path.read_text().splitlines()[0] == "t,x,y"
    side = json.loads(sidecar_path(path).read_text())
    assert side["goals"] == traj.goals.tolist()


def test_csv_without_sidecar_and_goals_from_argument(tmp_path):
    p = tmp_path / "hand.csv"
    p.write_text("t,x,y,z\n0,0,0,0\n0.05,0.01,0,0\n0.1,0.02,0.01,0\n")
    traj = load_trajectory(p)
    assert traj.goals is None and traj.n_axes == 3 and traj.name == "hand"
    traj = load_trajectory(p, goals=[[0.3, 0.2, 0.1]])
    np.testing.assert_array_equal(traj.goals, [[0.3, 0.2, 0.1]])


def test_any_number_of_axes_in_csv(tmp_path):
    p = tmp_path / "four.csv"
    p.write_text("t,a,b,c,d\n0,0,0,0,0\n1,1,2,3,4\n")
    traj = load_trajectory(p)
    assert traj.axes == ("a", "b", "c", "d") and traj.x.shape == (2, 4)


def test_frozen_and_read_only():
    traj = make()
    with pytest.raises(AttributeError):
        traj.t = traj.t  # type: ignore[misc]
    with pytest.raises(ValueError):
        traj.x[0, 0] = 1.0


def test_irregular_sampling_is_valid_and_dt_is_per_step():
    traj = make(irregular=True)
    np.testing.assert_allclose(traj.dt, np.diff(traj.t))
    assert np.ptp(traj.dt) > 0.01


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": [0, 1, 2], "x": [[0], [1], [np.nan]]}, "x: contains 1 non-finite"),
        ({"t": [0, 1, 2], "x": [[0], [np.inf], [1]]}, "x: contains 1 non-finite"),
        ({"t": [0, np.nan, 2], "x": [[0], [1], [2]]}, "t: contains"),
        ({"t": [0, 1, 1], "x": [[0], [1], [2]]}, "t: must be strictly increasing; duplicated"),
        ({"t": [0, 2, 1], "x": [[0], [1], [2]]}, "t: must be strictly increasing; decreasing"),
        ({"t": [0, 1, 2], "x": [0, 1, 2]}, r"x: expected a 2-D array.*reshape\(-1, 1\)"),
        ({"t": [0, 1, 2], "x": [[0], [1]]}, "x: expected 3 rows"),
        ({"t": [0], "x": [[0]]}, "t: needs at least 2 samples"),
        ({"t": [0, 1], "x": [[0, 0], [1, 1]], "goals": [[0, 0, 0]]}, r"goals: expected shape \(K, 2\)"),
        ({"t": [0, 1], "x": [[0, 0], [1, 1]], "goals": [[0, np.nan]]}, "goals: contains"),
        ({"t": [0, 1], "x": [["a"], ["b"]]}, "x: expected an array of numbers"),
    ],
)
def test_bad_input_names_the_argument(kwargs, match):
    with pytest.raises(PsychicError, match=match) as info:
        Trajectory(**kwargs)
    assert isinstance(info.value, ValueError)


def test_load_errors(tmp_path):
    bad_header = tmp_path / "a.csv"
    bad_header.write_text("time,x\n0,1\n")
    with pytest.raises(PsychicError, match="header row starting with 't'"):
        load_trajectory(bad_header)
    ragged = tmp_path / "b.csv"
    ragged.write_text("t,x\n0,1\n1,2,3\n")
    with pytest.raises(PsychicError, match="malformed row"):
        load_trajectory(ragged)
    with pytest.raises(PsychicError, match="unsupported file type '.txt'"):
        load_trajectory(tmp_path / "c.txt")
    with pytest.raises(PsychicError, match="no such file"):
        load_trajectory(tmp_path / "missing.csv")
    nan_csv = tmp_path / "d.csv"
    nan_csv.write_text("t,x\n0,1\n1,nan\n")
    with pytest.raises(PsychicError, match="x: contains 1 non-finite"):
        load_trajectory(nan_csv)
    side = tmp_path / "e.csv"
    side.write_text("t,x\n0,1\n1,2\n")
    sidecar_path(side).write_text("{not json")
    with pytest.raises(PsychicError, match="e.goals.json: not valid JSON"):
        load_trajectory(side)


def test_npz_with_pickled_objects_is_refused(tmp_path):
    p = tmp_path / "evil.npz"
    np.savez(p, t=np.array([0.0, 1.0]), x=np.array([[0.0], [1.0]]), header=np.array([{"a": 1}], dtype=object))
    with pytest.raises(PsychicError, match="without pickles"):
        load_trajectory(p)
    q = tmp_path / "partial.npz"
    np.savez(q, t=np.array([0.0, 1.0]))
    with pytest.raises(PsychicError, match=r"lacks array\(s\) \['x'\]"):
        load_trajectory(q)
