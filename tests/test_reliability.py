"""Bad input and faults through the public API: every case raises the exact error class with a
message naming the argument or file, nothing returns NaN, nothing is half-written.

The command line's twin is tests/test_reliability_cli.py; the density, horizon and resource
edges, the model-file fuzz and the finite-or-refused property are in tests/test_reliability_fuzz.py.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import psychic as ps
from psychic import (
    InsufficientDataError,
    ModelFileError,
    RecordingError,
    Trajectory,
    ValidationError,
)

T3 = np.arange(3.0)
X3 = np.zeros((3, 1))


def _traj(n=200, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.05
    x = np.cumsum(rng.normal(0, 0.01, (n, 2)), axis=0) + 0.1
    return Trajectory(t, x, goals=[[0.3, 0.2], [-0.2, -0.1]])


# ------------------------------------------------------------------ Trajectory and Online inputs
# fmt: off
TRAJECTORY_CASES = {
    "complex x": (dict(t=T3, x=X3 + 1j), ValidationError, "x: expected real numbers, got complex"),
    "text x": (dict(t=T3, x=[["1"], ["2"], ["3"]]), ValidationError, "x: expected an array of numbers, got"),
    "dates t": (dict(t=np.array(["2020-01-01"] * 3, "datetime64[ns]"), x=X3), ValidationError, "t: expected"),
    "nan t": (dict(t=[0, np.nan, 2], x=X3), ValidationError, "t: contains 1 non-finite"),
    "duplicated t": (dict(t=[0, 1, 1], x=X3), ValidationError, "t: must be strictly increasing; duplicated"),
    "1-D x": (dict(t=T3, x=[0, 1, 2]), ValidationError, "x: expected a 2-D array"),
    "complex goals": (dict(t=T3, x=X3, goals=[[1j]]), ValidationError, "goals: expected real numbers"),
    "goals wrong D": (dict(t=T3, x=X3, goals=[[0, 0]]), ValidationError, r"goals: expected shape \(K, 1\)"),
    "meta list": (dict(t=T3, x=X3, meta=[1]), ValidationError, "meta: expected a mapping"),
    "name int": (dict(t=T3, x=X3, name=5), ValidationError, "name: expected a str"),
    "axes comma": (dict(t=T3, x=X3, axes=("a,b",)), ValidationError, "axes: 'a,b' is not a usable"),
    "one sample": (dict(t=[0.0], x=[[0.0]]), InsufficientDataError, "t: needs at least 2"),
}
# fmt: on


@pytest.mark.parametrize("kwargs, cls, match", TRAJECTORY_CASES.values(), ids=TRAJECTORY_CASES.keys())
def test_trajectory_refuses(kwargs, cls, match):
    with pytest.raises(cls, match=match) as info:
        Trajectory(**kwargs)
    assert type(info.value) is cls and isinstance(info.value, ValueError)


def _scaled(k):
    tr = _traj()
    return lambda: Trajectory(tr.t, tr.x * k, goals=tr.goals * k)


def _edited(t=None, x=None):
    tr = _traj()
    t = t or (lambda v: v)
    x = x or (lambda v: v)
    return lambda: Trajectory(t(tr.t), x(tr.x.copy()), goals=tr.goals)


def _spike(x):
    x[50, 0] = 1e55
    return x


# fmt: off
DOMAIN_RECORDS = {
    "spike 1e55": (_edited(x=_spike), r"traj.x: \|value\| 1e\+55 at index \(50, 0\) is beyond the domain"),
    "scaled 1e60": (_scaled(1e60), "traj.x: .* beyond the domain of 1e.06 m"),
    "scaled 1e-163": (_scaled(1e-163), "traj.x: .* below the resolution of 1e-30 m"),
    "nanoseconds": (_edited(t=lambda t: t * 1e9 + 1.7e18), "traj.t: time stamps reach .* nanoseconds"),
    "1 ns steps": (_edited(t=lambda t: t * 2e-8), r"traj.t: the step from index \d+ to \d+ is 1e-09 s"),
    "goals 1e9 m": (lambda: _traj().with_goals([[1e9, 0], [0, 0]]), "traj.goals: .* beyond the domain"),
}
# fmt: on
ESTIMATORS = {
    "KramersMoyal": lambda tr: ps.KramersMoyal().fit(tr),
    "JumpDetector": lambda tr: ps.JumpDetector().fit(tr),
    "GoalTracker det": lambda tr: ps.GoalTracker("det").fit(tr),
    "GoalTracker disc": lambda tr: ps.GoalTracker("disc").fit(tr),
    "SindyOperator": lambda tr: ps.SindyOperator().fit(tr, np.broadcast_to(tr.goals[0], tr.x.shape)),
    "NLLOperator": lambda tr: ps.NLLOperator(max_iter=3).fit(tr),
    "OnlineInference.run": lambda tr: ps.OnlineInference(0.05, goals=tr.goals).run(tr),
}


@pytest.mark.parametrize("estimator", ESTIMATORS.values(), ids=ESTIMATORS.keys())
@pytest.mark.parametrize("record, match", DOMAIN_RECORDS.values(), ids=DOMAIN_RECORDS.keys())
def test_estimators_refuse_records_outside_the_domain(estimator, record, match):
    with pytest.raises(ValidationError, match=match):
        estimator(record())


ONLINE_SAMPLES = {
    "complex": ((0.05, [0.1 + 1j, 0.1]), "x: expected real numbers"),
    "nan": ((0.05, [np.nan, 0.1]), "x: contains 1 non-finite"),
    "1e55": ((0.05, [1e55, 0.1]), r"x: \|value\| 1e\+55 at index \(0,\) is beyond the domain"),
    "earlier": ((-1.0, [0.1, 0.1]), "t: expected times to increase, got -1.0 after 0.0"),
    "1 ns later": ((1e-9, [0.1, 0.1]), "t: 1e-09 comes 1e-09 s after 0.0; steps must be at least"),
    "wrong D": ((0.05, [0.1]), r"x: expected shape \(2,\) like the first sample"),
    "text t": (("soon", [0.1, 0.1]), "t: expected a time in seconds, got 'soon'"),
}


@pytest.mark.parametrize("sample, match", ONLINE_SAMPLES.values(), ids=ONLINE_SAMPLES.keys())
def test_online_update_refuses(sample, match):
    oi = ps.OnlineInference(0.05, goals=[[0.3, 0.2]])
    oi.update(0.0, [0.1, 0.1])
    with pytest.raises(ValidationError, match=match):
        oi.update(*sample)
    assert oi.update(0.05, [0.11, 0.1]).n_samples == 2  # the stream goes on after a refused sample


@pytest.mark.parametrize("value", [2, 1, 0, -1e-3, float("nan")])
def test_online_sync_alpha_is_a_fraction(value):
    with pytest.raises(ValidationError, match=r"sync_alpha: expected a number in \(0, 1\)"):
        ps.OnlineInference(0.05, goals=[[0.3]], sync_alpha=value)


# ------------------------------------------------------------------------ randomness and study
# fmt: off
SMALL_GAPS = {
    "simulate rng -1": (lambda: ps.simulate_operator(rng=-1), "rng: expected a non-negative int seed.*-1"),
    "simulate rng 1.5": (lambda: ps.simulate_operator(rng=1.5), "rng: expected None, an int seed"),
    "cohort rng -3": (lambda: ps.make_cohort(4, rng=-3), "rng: expected a non-negative int seed, got -3"),
    "hand rng -2": (lambda: ps.HandProcess(ps.OperatorParams(), [[0.3]], rng=-2), "rng: expected a non-neg"),
    "study 5": (lambda: ps.run_study(5), "trajectories: expected a sequence of Simulated records"),
    "study str": (lambda: ps.run_study("abc"), "trajectories: expected a sequence"),
    "study one": (lambda: ps.run_study(ps.make_cohort(2)[:1]), "trajectories: a study needs at least 2"),
    "study table2": (lambda: ps.run_study(ps.make_cohort(2), table2_records="x"), "table2_records: expected"),
    "study scheduler": (lambda: ps.run_study(ps.make_cohort(2), scheduler=5), "scheduler: expected an addr"),
}
# fmt: on


@pytest.mark.parametrize("call, match", SMALL_GAPS.values(), ids=SMALL_GAPS.keys())
def test_small_gaps_are_validation_errors(call, match):
    with pytest.raises(ValidationError, match=match):
        call()


# ------------------------------------------------------------------------------- file readers
def _npz_bytes(**arrays):
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _npy_bytes(arr):
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _crc_damaged(good: bytes) -> bytes:
    b = bytearray(good)
    i = b.find(b"\x93NUMPY", b.find(b"x.npy"))
    b[i + 120] ^= 0xFF
    return bytes(b)


GOOD_NPZ = _npz_bytes(t=np.arange(40.0), x=np.zeros((40, 1)) + 0.1)
# fmt: off
BAD_FILES = {  # name: (content, the class, what the message says)
    "binary.csv": (os.urandom(64) + b"\xff", ValidationError, "binary.csv is not a text CSV file"),
    "header.csv": (b"t,x,y,z\n", InsufficientDataError, "header.csv has the header 't,x,y,z' but no data"),
    "empty.csv": (b"", ValidationError, "empty.csv needs a header row starting with 't'"),
    "ragged.csv": (b"t,x\n0,1\n1,2,3\n", ValidationError, "ragged.csv has a malformed row"),
    "columns.csv": (b"t,x,y\n0,1\n1,2\n", ValidationError, "columns.csv has 2 columns per row but 3 header"),
    "nan.csv": (b"t,x\n0,1\n1,nan\n", ValidationError, "nan.csv: x: contains 1 non-finite"),
    "steps.csv": (b"t,x\n0,1\n0,2\n", ValidationError, "steps.csv: t: must be strictly increasing"),
    "empty.npz": (b"", ValidationError, "empty.npz is empty"),
    "half.npz": (GOOD_NPZ[: len(GOOD_NPZ) // 2], ValidationError, "half.npz is truncated or not an NPZ"),
    "garbage.npz": (b"\x01\x02garbage" * 20, ValidationError, "garbage.npz is not an NPZ archive"),
    "single.npz": (_npy_bytes(np.arange(3.0)), ValidationError, "single.npz holds a single .npy array"),
    "bytes.npz": (_npz_bytes(t=T3, x=np.array([[b"a"], [b"b"], [b"c"]])), ValidationError,
                  "bytes.npz array 'x' holds bytes"),
    "object.npz": (_npz_bytes(t=T3, x=X3, header=np.array([{"a": 1}], dtype=object)), ValidationError,
                   "object.npz array 'header' is not readable without pickles"),
    "crc.npz": (_crc_damaged(GOOD_NPZ), ValidationError, "crc.npz array 'x' is not readable.*CRC"),
    "lacks.npz": (_npz_bytes(t=T3), ValidationError, r"lacks.npz lacks array\(s\) \['x'\]"),
    "header.npz": (_npz_bytes(t=T3, x=X3, header=np.array(5.0)), ValidationError,
                   "header.npz array 'header' holds"),
    "axes.npz": (_npz_bytes(t=T3, x=X3, header=np.array('{"axes": 5}')), ValidationError,
                 "axes.npz header: field 'axes' must be a list"),
    "nanjson.npz": (_npz_bytes(t=T3, x=X3, header=np.array('{"goals": [[NaN]]}')), ValidationError,
                    "nanjson.npz header: holds the non-standard JSON token 'NaN'"),
    "garbage.parquet": (b"PAR1 not really", ValidationError, "garbage.parquet is not a readable Parquet"),
    "text.parquet": ("text", ValidationError, "text.parquet column 'x' holds string, expected numbers"),
    "nulls.parquet": ("nulls", ValidationError, "nulls.parquet column 'x' has 1 missing values"),
    "fake.rrd": (b"hello", RecordingError, "'.*fake.rrd' is not a Rerun recording"),
    "empty.rrd": (b"", RecordingError, "empty.rrd' is empty"),
    "notes.txt": (b"t,x\n", ValidationError, "unsupported file type '.txt'"),
}
SIDECARS = {  # CSV "t,x / 0,1 / 1,2" with these sidecars
    "nan": ('{"goals": [[NaN]]}', "side-nan.goals.json: holds the non-standard JSON token 'NaN'"),
    "meta": ('{"meta": [1]}', "side-meta.goals.json: field 'meta' must be an object"),
    "schema": ('{"schema": "other/9"}', "side-schema.goals.json: schema 'other/9'"),
    "goals": ('{"goals": [[1, 2]]}', r"side-goals.csv \(with side-goals.goals.json\): goals: expected shape"),
    "binary": (b"\xff\xfe\x00", "side-binary.goals.json is not a text JSON sidecar"),
    "broken": ("{not json", "side-broken.goals.json: not valid JSON"),
}
# fmt: on


def _write_bad(path: Path, content) -> None:
    if content in ("text", "nulls"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        x = pa.array(["a", "b"]) if content == "text" else pa.array([1.0, None])
        pq.write_table(pa.table({"t": [0.0, 1.0], "x": x}), path)
    else:
        path.write_bytes(content)


@pytest.mark.parametrize("name", BAD_FILES)
def test_readers_raise_psychic_errors_naming_the_file(tmp_path, name):
    content, cls, match = BAD_FILES[name]
    _write_bad(tmp_path / name, content)
    with pytest.raises(cls, match=match) as info:
        ps.load_trajectory(tmp_path / name)
    assert type(info.value) is cls


@pytest.mark.parametrize("kind", SIDECARS)
def test_sidecars_are_checked(tmp_path, kind):
    text, match = SIDECARS[kind]
    (tmp_path / f"side-{kind}.csv").write_text("t,x\n0,1\n1,2\n")
    side = tmp_path / f"side-{kind}.goals.json"
    side.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ValidationError, match=match):
        ps.load_trajectory(tmp_path / f"side-{kind}.csv")


@pytest.mark.parametrize("fmt", [".csv", ".parquet", ".npz", ".rrd"])
def test_a_directory_is_not_a_trajectory(tmp_path, fmt):
    (tmp_path / f"d{fmt}").mkdir()
    with pytest.raises(ValidationError, match=f"'.*d{fmt}' is a directory"):
        ps.load_trajectory(tmp_path / f"d{fmt}")


# -------------------------------------------------------------------------------------- writes
@pytest.mark.parametrize("fmt", [".csv", ".parquet", ".npz"])
@pytest.mark.parametrize(
    "meta, match",
    [
        ({"v": np.nan}, "meta.v = nan"),
        ({"o": object()}, "meta.o is a object"),
        ({"l": [1, np.inf]}, r".*l\[1\] = inf"),
    ],
)
def test_save_refuses_non_json_meta_before_writing(tmp_path, fmt, meta, match):
    with pytest.raises(ValidationError, match=f"meta: cannot be written as strict JSON: {match}"):
        ps.save_trajectory(Trajectory(T3, X3, meta=meta), tmp_path / f"r{fmt}")
    assert list(tmp_path.iterdir()) == []


def test_csv_and_sidecar_are_written_both_or_neither(tmp_path, monkeypatch):
    old = Trajectory(T3, X3, goals=[[1.0]], meta={"v": 1})
    path = ps.save_trajectory(old, tmp_path / "r.csv")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savetxt", fail)
    with pytest.raises(OSError, match="No space left"):
        ps.save_trajectory(Trajectory(T3, X3 + 1, goals=[[2.0]], meta={"v": 2}), path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no temporaries either
    monkeypatch.undo()
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: fail() if str(b).endswith(".csv") else real_replace(a, b))
    with pytest.raises(OSError):  # the sidecar was replaced, the CSV could not be: the sidecar goes back
        ps.save_trajectory(Trajectory(T3, X3 + 1, goals=[[2.0]], meta={"v": 2}), path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    monkeypatch.undo()
    assert ps.load_trajectory(path) == old


# ------------------------------------------------------------------------------- model files
def _linear_doc(**model):
    base = {"theta": [[1.0]], "diffusion": [[1e-4]], "jump_rate": [[0.3]], "jump_var": [[1e-3]]}
    base.update(jump_mean=[[0.0]], goals=None)
    return {"schema": "psychic.operator", "schema_version": 1, "kind": "linear", "model": {**base, **model}}


@pytest.fixture(scope="module")
def sindy_doc():
    tr = _traj()
    model = ps.SindyOperator().fit(tr, np.broadcast_to(tr.goals[0], tr.x.shape))
    return json.loads(json.dumps(model._model_dict()))


def _sindy_file(doc, edit):
    model = json.loads(json.dumps(doc))
    edit(model)
    return {"schema": "psychic.operator", "schema_version": 1, "kind": "sindy", "model": model}


def _put(*path):
    """An edit of a SINDy file's model: set the value at ``path[:-1]`` to ``path[-1]``."""

    def edit(m):
        node = m
        for key in path[:-2]:
            node = node[key]
        node[path[-2]] = path[-1]

    return edit


# fmt: off
MODEL_CASES = {
    "powers 1.7": (_put("drift", 0, "powers", 1, [1.7, 0]), r"drift\[0\]: field 'powers\[1\]'"),
    "degree abc": (_put("params", "degree", "abc"), "field 'params.degree' must be an integer"),
    "degree 2.0": (_put("params", "degree", 2.0), "field 'params.degree' must be an integer"),
    "axes 5": (_put("axes", 5), "field 'axes' must list distinct axis names, got 5"),
    "short diffusion": (lambda m: m["diffusion"].pop(), r"field 'diffusion' must hold one polynomial per"),
    "negative rate": (_put("jump_rate", 1, "coef", 0, -1.0), r"field 'jump_rate\[1\]'"),
    "coef bool": (_put("drift", 0, "coef", 0, True), "field 'coef' must hold numbers"),
    "coef count": (lambda m: m["drift"][0]["coef"].pop(), "field 'coef' has 2 values for 3 terms"),
    "power too high": (_put("drift", 1, "powers", 0, [3, 0]), "degree <= 1"),
    "library": (_put("library", "degree", 4), "field 'library' .* disagrees with degree 1"),
    "k2 present": (_put("k2", []), r"field 'k2' must be null \('mixture' jumps\)"),
}
# fmt: on


@pytest.mark.parametrize("edit, match", MODEL_CASES.values(), ids=MODEL_CASES.keys())
def test_sindy_files_are_checked_field_by_field(sindy_doc, tmp_path, edit, match):
    path = tmp_path / "m.json"
    path.write_text(json.dumps(_sindy_file(sindy_doc, edit)))
    with pytest.raises(ModelFileError, match=match):
        ps.load_model(path)


# fmt: off
LINEAR_CASES = {
    "nan token": ('{"theta": [[NaN]]}', "holds the non-standard JSON token 'NaN'"),
    "infinity": ('{"theta": [[Infinity]]}', "holds the non-standard JSON token 'Infinity'"),
    "1e999": ('{"theta": [[1e999]]}', "field theta: contains 1 non-finite"),
    "negative var": ('{"jump_var": [[-1]]}', "field jump_var: expected non-negative values"),
    "string": ('{"theta": "abc"}', "field 'theta' must hold numbers"),
    "wrong shape": ('{"jump_var": [[1.0, 2.0]]}', r"field 'jump_var' has shape \(1, 2\); expected \(1, 1\)"),
    "goals rows": ('{"goals": [[0.1], [0.2]]}', r"expected \(2, 1\) \(one row per known goal"),
    "goals twice": ('{"goals": [[0.1], [0.1]], "theta": [[1],[1]], "diffusion": [[1],[1]], '
                    '"jump_rate": [[0],[0]], "jump_var": [[0],[0]], "jump_mean": [[0],[0]]}',
                    r"goals: rows \[0, 1\] coincide"),
}
# fmt: on


@pytest.mark.parametrize("patch, match", LINEAR_CASES.values(), ids=LINEAR_CASES.keys())
def test_linear_files_are_checked(tmp_path, patch, match):
    text = json.dumps(_linear_doc())[:-2] + ", " + patch[1:-1] + "}}"  # the last of a repeated key wins
    doc_path = tmp_path / "lin.json"
    doc_path.write_text(text)
    with pytest.raises(ModelFileError, match=match):
        ps.load_model(doc_path)


def test_nll_loglik_nan_and_save_of_nan_are_refused(tmp_path):
    nll = ps.NLLOperator(max_iter=2).fit(_traj())
    path = nll.save(tmp_path / "nll.json")
    text = path.read_text()
    for token in ("NaN", "1e999", '"nan"', "true"):
        path.write_text(text.replace(f'"loglik": {nll.loglik_!r}', f'"loglik": {token}'))
        with pytest.raises(ModelFileError, match="loglik|NaN"):
            ps.load_model(path)
    powers, coef, zero = np.array([[0, 0], [1, 0]]), np.array([[0.0, np.nan]]), np.zeros(1)
    bad = ps.SindyOperator.from_coefficients(powers, coef, zero + 1, zero, zero, axes=("x",), degree=1)
    with pytest.raises(
        ValidationError, match=r"cannot be written as strict JSON: model.drift\[0\].coef\[1\]"
    ):
        bad.save(tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(ModelFileError, match="is a directory, not a model file"):
        ps.load_model(tmp_path / "dir.json")
