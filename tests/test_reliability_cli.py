"""The command line under bad files, paths and values: every command answers with one line on
stderr naming the option or file, exit status 2, no traceback, and writes nothing it did not report.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import psychic as ps
from psychic.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A working directory with good and bad inputs; the tests run in it."""
    d = tmp_path_factory.mktemp("cli")
    sim = ps.simulate_operator("two-goal", rng=1, duration=6)
    ps.save_trajectory(sim.trajectory, d / "good.csv")
    ps.save_trajectory(sim.trajectory.with_goals(None), d / "nogoals.csv")
    x = sim.trajectory.x.copy()
    x[40, 0] = 1e55
    ps.save_trajectory(ps.Trajectory(sim.trajectory.t, x, goals=sim.trajectory.goals), d / "spike.csv")
    np.savez(d / "truth.npz", goal=sim.truth.goal)
    np.savez(d / "nogoal.npz", other=np.zeros(3))
    np.savez(d / "short.npz", goal=sim.truth.goal[:5])
    text = ps.SindyOperator().fit(sim.trajectory, sim.truth.goal).save(d / "sindy.json").read_text()
    (d / "nan.json").write_text(text.replace('"coef": [', '"coef": [NaN, ', 1))
    (d / "half.json").write_text(text[: len(text) // 2])
    (d / "bin.csv").write_bytes(os.urandom(200) + b"\xff")
    (d / "empty.npz").write_bytes(b"")
    (d / "garbage.parquet").write_bytes(b"PAR1 garbage")
    (d / "header.csv").write_text("t,x,y,z\n")
    (d / "adir").mkdir()
    (d / "afile").write_text("x")
    (d / "goals.json").write_text('{"goals": [[0.3, 0.2, NaN]]}')
    from psychic.record import Recording

    with Recording(d / "bare.rrd", recording_id="bare") as rec:
        rec.trajectory(sim.trajectory)
    (d / "fake.rrd").write_text("hello")
    return d


@pytest.fixture(autouse=True)
def _in_files(files, monkeypatch):
    monkeypatch.chdir(files)  # the cases name their files relative to it


SIM = ["simulate", "--out", "o.csv"]
KM = ["km", "good.csv"]
FIT = ["fit", "good.csv", "--out", "m.json"]
REACH = ["reach", "sindy.json", "good.csv"]
# fmt: off
CASES = {  # argv: what the one line on stderr must name
    "simulate dir": (["simulate", "--out", "adir"], "--out: expected a file name ending in .csv"),
    "simulate under a file": (["simulate", "--out", "afile/x.csv"], "--out: cannot write 'afile/x.csv'"),
    "simulate unwritable": (["simulate", "--out", "/proc/psychic/x.csv"], "'/proc/psychic'"),
    "simulate rate 0": ([*SIM, "--rate", "0"], "argument --rate: expected a finite positive number, got '0'"),
    "simulate rate nan": ([*SIM, "--rate", "nan"], "argument --rate"),
    "simulate seed -1": ([*SIM, "--seed", "-1"], "argument --seed: expected at least 0"),
    "simulate truth dir": ([*SIM, "--truth", "adir"], "--truth: 'adir' is a directory"),
    "simulate truth under a file": ([*SIM, "--truth", "afile/t.npz"], "--truth: cannot write"),
    "simulate suffix": (["simulate", "--out", "o.txt"], "--out: expected a file name ending in"),
    "simulate huge": ([*SIM, "--duration", "1e12"], "--duration/--rate: the record: needs about"),
    "simulate axes 7": ([*SIM, "--axes", "7"], "n_axes: default goals exist for 1 to 3 axes, got 7"),
    "simulate theta nan": ([*SIM, "--theta", "nan"], "argument --theta: expected a finite number"),
    "simulate jump var -1": ([*SIM, "--jump-var", "-1"], "argument --jump-var"),
    "simulate scenario": ([*SIM, "--scenario", "x"], "argument --scenario: invalid choice: 'x'"),
    "km dir": (["km", "adir"], "path: unsupported file type ''"),
    "km binary": (["km", "bin.csv"], "path: bin.csv is not a text CSV file"),
    "km empty npz": (["km", "empty.npz"], "path: empty.npz is empty"),
    "km garbage parquet": (["km", "garbage.parquet"], "path: garbage.parquet is not a readable Parquet"),
    "km header only": (["km", "header.csv"], "path: header.csv has the header 't,x,y,z' but no data rows"),
    "km missing": (["km", "missing.csv"], "path: no such file 'missing.csv'"),
    "km spike": (["km", "spike.csv"], r"traj.x: |value| 1e+55 at index (40, 0) is beyond the domain"),
    "km ragged goals": ([*KM, "--goals", "[[1,2],[3]]"], "--goals: expected an array of numbers"),
    "km goals object": ([*KM, "--goals", '{"a":1}'], "--goals: expected a list of goals"),
    "km goals dir": ([*KM, "--goals", "adir"], "--goals: neither JSON"),
    "km goals NaN": ([*KM, "--goals", "[[NaN,0,0]]"], "--goals: holds the non-standard JSON"),
    "km goals file NaN": ([*KM, "--goals", "goals.json"], "--goals goals.json: holds the non-standard"),
    "km window 0": ([*KM, "--window-s", "0"], "argument --window-s"),
    "km no path": (["km"], "the following arguments are required: path"),
    "fit out dir": (["fit", "good.csv", "--out", "adir"], "--out: 'adir' is a directory"),
    "fit out under a file": (["fit", "good.csv", "--out", "afile/m.json"], "--out: cannot write"),
    "fit truth no goal": ([*FIT, "--truth", "nogoal.npz"], "--truth: nogoal.npz lacks array(s) ['goal']"),
    "fit truth csv": ([*FIT, "--truth", "bin.csv"], "--truth: bin.csv is not an NPZ"),
    "fit truth empty": ([*FIT, "--truth", "empty.npz"], "--truth: empty.npz is empty"),
    "fit truth short": ([*FIT, "--truth", "short.npz"], "--truth: the goal track has shape (5, 3)"),
    "fit nll no goals": (["fit", "nogoals.csv", "--out", "m.json", "--model", "nll"], "goals: the NLL base"),
    "fit degree 0": ([*FIT, "--degree", "0"], "argument --degree"),
    "fit spike": (["fit", "spike.csv", "--out", "m.json"], "traj.x: |value| 1e+55"),
    "reach points 100000": ([*REACH, "--points", "100000"], "--points: a 100000^3 grid: needs about"),
    "reach points 800": ([*REACH, "--points", "800"], "--points: a 800^3 grid: needs about"),
    "reach points 1": ([*REACH, "--points", "1"], "argument --points: expected at least 2"),
    "reach NaN model": (["reach", "nan.json", "good.csv"], "path: nan.json holds the non-standard JSON"),
    "reach half model": (["reach", "half.json", "good.csv"], "path: half.json is not valid JSON"),
    "reach model dir": (["reach", "adir", "good.csv"], "path: 'adir' is a directory, not a model file"),
    "reach binary model": (["reach", "bin.csv", "good.csv"], "path: bin.csv is not a text JSON model file"),
    "reach plot under a file": ([*REACH, "--plot", "afile/p.png"], "--plot: cannot write 'afile/p.png'"),
    "reach plot suffix": ([*REACH, "--plot", "p.xyz"], "--plot: expected a file name ending in .png"),
    "reach horizons text": ([*REACH, "--horizons", "a,b"], "--horizons: expected comma-separated seconds"),
    "reach horizons huge": ([*REACH, "--horizons", "1e308"], "--horizons: expected comma-separated seconds"),
    "reach at": ([*REACH, "--at", "1e9"], "--at: 1000000000.0 s is outside the record"),
    "reach level": ([*REACH, "--level", "1"], "argument --level: expected a number in (0, 1)"),
    "reach margin": ([*REACH, "--margin", "-1"], "argument --margin"),
    "reach no goals": (["reach", "sindy.json", "nogoals.csv"], "goals: reachability needs known goals"),
    "goals plot dir": (["goals", "good.csv", "--plot", "adir"], "--plot: expected a file name ending in"),
    "goals no goals": (["goals", "nogoals.csv"], "goals: mode 'det' needs known goals"),
    "goals mode": (["goals", "good.csv", "--mode", "x"], "argument --mode: invalid choice: 'x'"),
    "goals binary": (["goals", "bin.csv"], "path: bin.csv is not a text CSV file"),
    "study n 1": (["study", "--n", "1"], "argument --n: expected at least 2"),
    "study out file": (["study", "--out", "afile"], "--out: 'afile' exists and is not a directory"),
    "study seed": (["study", "--seed", "-1"], "argument --seed: expected at least 0"),
    "study jobs": (["study", "--jobs", "0"], "argument --jobs: expected at least 1"),
    "study refit": (["study", "--nll-refit-every", "0"], "argument --nll-refit-every"),
    "demo seed": (["demo", "--seed", "-1"], "argument --seed: expected at least 0"),
    "demo out file": (["demo", "--out", "afile"], "--out: 'afile' exists and is not a directory"),
    "demo scene": (["demo", "--scene", "nope"], "argument --scene: invalid choice: 'nope'"),
    "experiment episodes": (["experiment", "--episodes", "1"], "argument --episodes: expected at least 2"),
    "experiment controllers": (["experiment", "--controllers", "nope"], "controllers: 'nope' is not one of"),
    "experiment scenarios": (["experiment", "--scenarios", "nope"], "scenarios: 'nope' is not one of"),
    "experiment out file": (["experiment", "--out", "afile"], "--out: 'afile' exists and is not a directory"),
    "experiment jobs": (["experiment", "--jobs", "0"], "argument --jobs: expected at least 1"),
    "experiment operator": (["experiment", "--operator", "x"], "argument --operator: invalid choice"),
    "review missing": (["review", "missing.rrd"], "path: no such file 'missing.rrd'"),
    "review dir": (["review", "adir"], "path: 'adir' is not a file"),
    "review binary": (["review", "bin.csv"], "path: 'bin.csv' is not a Rerun recording"),
    "review fake": (["review", "fake.rrd"], "path: 'fake.rrd' is not a Rerun recording"),
    "review no summary": (["review", "bare.rrd"], "holds no summary at entity"),
    "unknown command": (["bogus"], "argument COMMAND: invalid choice: 'bogus'"),
    "unknown option": (["km", "good.csv", "--bogus"], "unrecognized arguments: --bogus"),
}
# fmt: on


@pytest.mark.parametrize("argv, needle", CASES.values(), ids=CASES.keys())
def test_bad_input_is_one_line_on_stderr_and_exit_2(files, capsys, argv, needle):
    before = sorted(p.name for p in files.iterdir())
    assert main(argv) == 2  # a traceback would be an exception raised here
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    top = argv[0] == "bogus" or "--bogus" in argv  # argparse reports these from the top parser
    prefix = "psychic: error: " if top else f"psychic {argv[0]}: error: "
    assert lines[0].startswith(prefix) and needle in lines[0], lines[0]
    assert sorted(p.name for p in files.iterdir()) == before  # nothing half-written


def test_no_traceback_in_a_fresh_interpreter(files):
    """Every case again through ``psychic.cli.main`` in a fresh interpreter (an escaping exception
    would print a traceback there), and one through ``python -m psychic`` itself."""
    driver = "import sys, json\nfrom psychic.cli import main\n"
    driver += "print(json.dumps([main(a) for a in json.load(sys.stdin)]))"
    cases = [argv for argv, _ in CASES.values()]
    run = subprocess.run([sys.executable, "-c", driver], input=json.dumps(cases), capture_output=True,
                         text=True, timeout=300, cwd=files)  # fmt: skip
    assert "Traceback" not in run.stderr and run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout) == [2] * len(cases)
    assert len(run.stderr.strip().splitlines()) == len(cases)  # one line each
    argv, needle = CASES["km empty npz"]
    out = subprocess.run([sys.executable, "-m", "psychic", *argv], capture_output=True, text=True, cwd=files)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"psychic km: error: {needle} (0 bytes)"]


def test_simulate_reports_the_files_it_wrote(files, capsys):
    assert main(["simulate", "--out", "run.npz", "--truth", "truthless", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "wrote run.npz" in out and "wrote ground truth to truthless.npz" in out
    assert (files / "truthless.npz").is_file() and not (files / "truthless").exists()
    with np.load(files / "truthless.npz") as z:
        np.testing.assert_array_equal(z["goal"].shape, ps.load_trajectory(files / "run.npz").x.shape)
    assert not [p for p in files.iterdir() if p.name.endswith(".tmp")]


def test_json_output_is_strict_json(files, capsys):
    assert main(["km", "good.csv", "--json"]) == 0
    text = capsys.readouterr().out
    report = json.loads(text, parse_constant=lambda token: pytest.fail(f"non-standard token {token}"))
    assert report["axes"] == ["x", "y", "z"] and all(np.isfinite(report["diffusion"]))


def test_a_bug_still_shows_its_traceback(files, monkeypatch):
    """Only bad input becomes a one-line message: an error of the code itself keeps its traceback."""
    import psychic.kramers_moyal as km

    monkeypatch.setattr(km.KramersMoyal, "fit", lambda self, traj: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        main(["km", "good.csv"])


def test_fit_after_a_refused_run_writes_the_model_it_reports(files, capsys):
    assert main(["fit", "good.csv", "--out", "ok.json", "--truth", "truth.npz"]) == 0
    assert "wrote ok.json" in capsys.readouterr().out
    model = ps.load_model(Path(files / "ok.json"))
    assert np.all(np.isfinite(model.parameter_vector()))
