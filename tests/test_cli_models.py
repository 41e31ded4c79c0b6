"""``psychic fit`` and ``psychic reach`` end to end: simulate, fit both models, reachability, errors."""

import contextlib
import io
import re
from types import SimpleNamespace

import numpy as np
import pytest

from psychic import load_model, load_trajectory, simulate_operator
from psychic.cli import main
from psychic.nll import NLLOperator
from psychic.sindy import SindyOperator

SEED, DURATION = 2, 240.0
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(argv):
    """``main(argv)`` with stdout captured (for module-scoped fixtures, where capsys is not available)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main([str(a) for a in argv])
    return code, buf.getvalue()


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A 240 s tour, its ground truth, and both models fitted by the CLI (about 6 s in all)."""
    d = tmp_path_factory.mktemp("cli_models")
    ns = SimpleNamespace(
        dir=d, traj=d / "t.csv", truth=d / "truth.npz", sindy=d / "m.json", nll=d / "n.json", out={}
    )
    argv = ["simulate", "--scenario", "tour", "--duration", DURATION, "--seed", SEED]
    code, ns.out["simulate"] = _run([*argv, "--out", ns.traj, "--truth", ns.truth])
    assert code == 0
    code, ns.out["sindy"] = _run(["fit", ns.traj, "--truth", ns.truth, "--out", ns.sindy])
    assert code == 0
    code, ns.out["nll"] = _run(["fit", ns.traj, "--model", "nll", "--out", ns.nll])
    assert code == 0
    return ns


def test_fit_sindy_prints_equations_and_recovers_the_effective_drift(fitted):
    text = fitted.out["sindy"]
    assert "goal input: intended goal from the ground truth" in text
    drift_lines = [line for line in text.splitlines() if "drift" in line]
    assert len(drift_lines) == 3
    for ax, line in zip("xyz", drift_lines, strict=True):
        assert f"d{ax}/dt" in line and f"g_{ax}" in line and "[m/s]" in line
    assert f"wrote {fitted.sindy}" in text and fitted.sindy.exists()

    model = load_model(fitted.sindy)
    assert isinstance(model, SindyOperator) and model.n_features_in_ == 3

    # The CLI's file is the library's simulation (same seed and defaults, full-precision CSV), so
    # the simulator's own per-step drift is the reference. It is gain(t) * 2.5 (g - x), the gain
    # rising through the onset filter after each new goal, so its least-squares fit on (x, g)
    # is not (-2.5, 2.5) but about (-0.95, 1.1) for x and y, (-1.1, 1.1) for z.
    sim = simulate_operator("tour", rng=SEED, duration=DURATION)
    np.testing.assert_allclose(load_trajectory(fitted.traj).x, sim.trajectory.x, rtol=0, atol=1e-15)
    x, g = sim.trajectory.x[:-1], sim.truth.goal[:-1]
    for k, ax in enumerate("xyz"):
        terms = model.drift_[k]
        coef = dict(zip(terms.term_names(), terms.coef, strict=True))
        c_x, c_g = coef[ax], coef[f"g_{ax}"]
        assert c_x < -0.5 and c_g > 0.5  # goal-attracting
        ref_x, ref_g = np.linalg.lstsq(
            np.column_stack([x[:, k], g[:, k]]), sim.truth.drift[:, k], rcond=None
        )[0]
        # measured: SINDy is within 0.07 of the reference on every axis
        assert c_x == pytest.approx(ref_x, abs=0.12)
        assert c_g == pytest.approx(ref_g, abs=0.12)
        # SSR keeps only x and g: no bias, no quadratic terms
        assert sorted(terms.active()) == sorted([ax, f"g_{ax}"])
        # the fixed point c_g / -c_x g lies within 25 % of the goal
        assert 0.8 < c_g / -c_x < 1.25


def test_fit_nll_gives_positive_drift_rates_per_goal(fitted):
    text = fitted.out["nll"]
    assert "3 known goals, EM" in text
    assert len([line for line in text.splitlines() if line.startswith("  goal ")]) == 9
    model = load_model(fitted.nll)
    assert isinstance(model, NLLOperator)
    traj = load_trajectory(fitted.traj)
    np.testing.assert_array_equal(model.goals_, traj.goals)
    theta = model.params_["theta"]
    assert theta.shape == (3, 3)
    # positive for every goal and axis, and below the simulator's 2.5 /s (its drift gain is <= 1)
    assert np.all(theta > 0.5) and np.all(theta < 2.5)
    assert model.weights_.sum() == pytest.approx(1.0, abs=1e-9)
    assert np.all(model.params_["diffusion"] > 0)


_REGION = re.compile(r"t \+ ([\d.]+) s: .*?(\d+)% region ([\d.]+) cm\^3; goals inside: (.*)$")


def _regions(text):
    """Per horizon line: (horizon s, level %, volume cm^3, goals-inside text)."""
    rows = [_REGION.search(line) for line in text.splitlines() if line.startswith("  t + ")]
    assert all(rows)
    return [(float(m[1]), int(m[2]), float(m[3]), m[4]) for m in rows]


def test_reach_reports_growing_regions_and_writes_a_png(fitted, tmp_path, capsys):
    fig = tmp_path / "fig.png"
    argv = ["reach", fitted.sindy, fitted.traj, "--at", "5", "--horizons", "0.5,1,2", "--points", "24"]
    assert main([str(a) for a in [*argv, "--plot", fig]]) == 0
    text = capsys.readouterr().out
    traj = load_trajectory(fitted.traj)
    i = int(np.argmin(np.abs(traj.t - 5.0)))
    assert f"Reachability from t = {traj.t[i]:.3f} s, x_s = {np.round(traj.x[i], 4).tolist()} m" in text
    rows = _regions(text)
    assert [r[0] for r in rows] == [0.5, 1.0, 2.0]
    assert all(r[1] == 90 for r in rows)
    volumes = [r[2] for r in rows]
    # the 90 % region grows with the horizon and stays inside the grid (goals +- 15 cm, 24^3)
    assert 0 < volumes[0] < volumes[1] < volumes[2]
    lo = np.minimum(traj.goals.min(axis=0), traj.x[i]) - 0.15
    hi = np.maximum(traj.goals.max(axis=0), traj.x[i]) + 0.15
    assert volumes[2] < float(np.prod(hi - lo)) * 1e6
    # at 5 s the hand dwells on goal 0: that goal is inside the region at every horizon
    assert all(r[3].startswith("0:yes") for r in rows)
    assert f"wrote {fig}" in text
    data = fig.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert 10_000 < len(data) < 2_000_000

    # a lower level gives a smaller region at every horizon
    assert main([str(a) for a in [*argv, "--level", "0.5"]]) == 0
    half = _regions(capsys.readouterr().out)
    assert all(r[1] == 50 for r in half)
    assert all(h[2] < v for h, v in zip(half, volumes, strict=True))


def test_fit_nll_without_goals_is_an_error(fitted, tmp_path, capsys):
    bare = tmp_path / "bare.csv"  # the CSV without its .goals.json sidecar
    bare.write_text(fitted.traj.read_text())
    assert main(["fit", str(bare), "--model", "nll", "--out", str(tmp_path / "n.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("psychic fit: error: goals:")
    assert "needs known goals" in err and "--goals" in err
    assert not (tmp_path / "n.json").exists()


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--horizons", "a,b"], "--horizons: expected comma-separated seconds like 0.5,1,2; got 'a,b'"),
        (["--at", "1000"], "--at: 1000.0 s is outside the record (0.000 to 240.000 s)"),
        (["--at", "-1"], "--at: -1.0 s is outside the record"),
    ],
)
def test_reach_argument_errors(fitted, capsys, extra, needle):
    assert main(["reach", str(fitted.sindy), str(fitted.traj), *extra]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("psychic reach: error: ")
    assert needle in captured.err
    assert "Reachability from" not in captured.out


def test_reach_on_a_truncated_model_file(fitted, tmp_path, capsys):
    text = fitted.sindy.read_text()
    bad = tmp_path / "bad.json"
    bad.write_text(text[: len(text) // 2])
    assert main(["reach", str(bad), str(fitted.traj)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("psychic reach: error: path: bad.json is not valid JSON")
    assert "truncated" in err


def test_reach_rejects_bad_grid_options(fitted, capsys):
    assert main(["reach", str(fitted.sindy), str(fitted.traj), "--points", "1", "--horizons", "1"]) == 2
    assert "--points: expected at least 2" in capsys.readouterr().err
    assert main(["reach", str(fitted.sindy), str(fitted.traj), "--margin", "-1"]) == 2
    assert "--margin" in capsys.readouterr().err
    assert main(["reach", str(fitted.sindy), str(fitted.traj), "--level", "1.5"]) == 2
    assert "--level" in capsys.readouterr().err
