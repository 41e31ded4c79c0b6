import json

import numpy as np
import pytest

from psychic import load_trajectory
from psychic.cli import main


def test_simulate_then_km(tmp_path, capsys):
    out = tmp_path / "traj.csv"
    truth = tmp_path / "truth.npz"
    assert (
        main(["simulate", "--scenario", "two-goal", "--seed", "3", "--out", str(out), "--truth", str(truth)])
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    traj = load_trajectory(out)
    assert traj.n_axes == 3 and traj.goals.shape == (3, 3)
    assert np.load(truth)["jumps"].shape == (traj.n_samples - 1, 3)
    assert main(["km", str(out)]) == 0
    text = capsys.readouterr().out
    for needle in ("sigma^2 [m^2/s]", "lambda [1/s]", "Jump events:", "Verdict (Q-ratio"):
        assert needle in text
    assert main(["km", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) >= {"diffusion", "jump_rate", "jump_var", "verdict", "jump_steps"}
    assert len(report["diffusion"]) == 3 and all(v > 0 for v in report["diffusion"])


def test_same_seed_same_file(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    main(["simulate", "--seed", "9", "--out", str(a)])
    main(["simulate", "--seed", "9", "--out", str(b)])
    assert a.read_text() == b.read_text()


def test_km_on_parquet_and_npz(tmp_path, capsys):
    for ext in ("parquet", "npz"):
        out = tmp_path / f"t.{ext}"
        assert main(["simulate", "--seed", "1", "--duration", "20", "--out", str(out)]) == 0
        assert main(["km", str(out), "--jump-method", "moments", "--window-kind", "causal"]) == 0
    capsys.readouterr()


def test_errors_are_reported_not_raised(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,0\n0,1\n2,2\n")
    assert main(["km", str(bad)]) == 2
    assert "t: must be strictly increasing; duplicated" in capsys.readouterr().err
    assert main(["km", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    short = tmp_path / "short.csv"
    short.write_text("t,x\n0,0\n1,1\n2,2\n")
    assert main(["km", str(short)]) == 2
    assert "needs at least" in capsys.readouterr().err


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for cmd in ("simulate", "km", "demo"):
        assert cmd in text


def test_demo_runs(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the demo writes its recordings to runs/
    assert main(["demo"]) == 0
    text = capsys.readouterr().out
    assert "Recording: runs/" in text and "rerun runs/" in text
