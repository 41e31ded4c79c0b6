"""Recordings of episodes and the CLI around them, read back from the files (not trusting the writer)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from psychic.sim import SimulatedOperator, make_scene, run_episode, write_recording
from psychic.sim.experiment import ExperimentResult, run_experiment

import psychic
from psychic.cli import main
from psychic.exceptions import RecordingError
from psychic.record import MAGIC, read_recording, read_summary, verify_recording

ENTITIES = {
    "world/robot", "world/hand", "world/hand_sample", "world/plan", "world/rollout", "world/belief/goal",
    "world/belief/dynamic_goal", "world/reach/0.5s", "world/reach/1s", "world/reach/2s",
    "series/belief/weights", "series/belief/settled", "series/alpha", "series/solve_time_ms",
    "series/km/m1", "series/km/diffusion", "series/km/jump_rate", "series/km/jump_var", "events",
    "episode/hand",
}  # fmt: skip
STATIC = {"world/table", "world/goals/known", "episode/summary"}


@pytest.fixture(autouse=True)
def _tmp_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    yield
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["demo", "--out", str(out)]) == 0
    return out, buf.getvalue()


def test_demo_recording_is_a_verified_rrd_with_the_entities(demo):
    out, text = demo
    mpc = out / "demo-change-of-mind-mpc-seed7.rrd"
    direct = out / "demo-change-of-mind-direct-seed7.rrd"
    assert f"Recording: {mpc}" in text and f"rerun {mpc}" in text and "direct teleop" in text
    for path in (mpc, direct):
        assert path.read_bytes()[:4] == MAGIC
        verify_recording(path)  # the magic and `rerun rrd verify`
    contents = read_recording(mpc)
    assert contents.recording_id == "change-of-mind-mpc-seed7"
    assert ENTITIES <= set(contents.temporal), ENTITIES - set(contents.temporal)
    assert STATIC <= set(contents.static)
    # The recorded series are the episode's: alpha within [0, alpha_max], a step per control period.
    alpha = contents.temporal["series/alpha"]
    steps = alpha["step"].to_numpy()
    np.testing.assert_array_equal(steps, np.arange(len(steps)))
    values = np.array([np.asarray(v)[0] for v in alpha["Scalars:scalars"]])
    assert np.all((values >= 0) & (values <= 0.7 + 1e-12)) and values.max() > 0.05
    weights = np.stack([np.asarray(v) for v in contents.temporal["series/belief/weights"]["Scalars:scalars"]])
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-9)
    events = [str(np.asarray(v)[0]) for v in contents.temporal["events"]["TextLog:text"]]
    assert any("change of intent" in e for e in events) and "success" in events
    plan = contents.temporal["world/plan"]["LineStrips3D:strips"]
    assert all(np.asarray(list(cell[0])).shape == (21, 3) for cell in plan)
    reach = contents.temporal["world/reach/1s"]["Points3D:positions"]
    assert all(len(cell) > 0 for cell in reach)


def test_demo_recordings_give_back_the_episodes(demo):
    out, _ = demo
    scene = make_scene("change-of-mind")
    direct = run_episode(scene, SimulatedOperator(), "direct", seed=7)
    path = out / "demo-change-of-mind-direct-seed7.rrd"
    assert psychic.load_trajectory(path) == direct.hand_track  # bit for bit
    summary = read_summary(path)
    assert summary["time_to_goal"] == direct.metrics.time_to_goal
    assert summary["path_length"] == direct.metrics.path_length
    mpc = run_episode(scene, SimulatedOperator(), "mpc", seed=7)
    recorded = read_summary(out / "demo-change-of-mind-mpc-seed7.rrd")
    if not recorded["fallbacks"] and not mpc.metrics.fallbacks:  # no deadline cut a solve short
        assert psychic.load_trajectory(out / "demo-change-of-mind-mpc-seed7.rrd") == mpc.hand_track


def test_review_prints_the_summaries_side_by_side(demo, capsys):
    out, _ = demo
    a, b = out / "demo-change-of-mind-mpc-seed7.rrd", out / "demo-change-of-mind-direct-seed7.rrd"
    assert main(["review", str(a)]) == 0
    text = capsys.readouterr().out
    summary = read_summary(a)
    assert "time to goal (s)" in text and f"{summary['time_to_goal']:.3g}" in text
    assert "recording 'change-of-mind-mpc-seed7'" in text
    assert main(["review", str(a), str(b), "--spawn"]) == 0
    text = capsys.readouterr().out
    assert a.stem in text and b.stem in text and "no display" in text
    assert main(["review", "missing.rrd"]) == 2
    (out / "fake.rrd").write_text("not a recording")
    assert main(["review", str(out / "fake.rrd")]) == 2


def test_episode_recording_round_trip_and_rerun_off(tmp_path, monkeypatch):
    scene = make_scene("two-goal")
    ep = run_episode(scene, SimulatedOperator("jdd", latency_s=0.1, dropout=0.2), "blend", seed=3)
    path = write_recording(ep, tmp_path / "ep.rrd")
    back = psychic.load_trajectory(path)
    assert back == ep.hand_track
    contents = read_recording(path)
    obj = np.stack([np.asarray(c)[0] for c in contents.temporal["world/object"]["Boxes3D:centers"]])
    np.testing.assert_allclose(obj, ep.record.object_p, atol=1e-6)  # float32 in the viewer entity
    assert json.loads(str(np.asarray(contents.static["episode/summary"]["json"])[0]))["controller"] == "blend"
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(RecordingError, match="not written"):
        write_recording(ep, tmp_path / "off.rrd")


def test_experiment_tables_against_direct_computation(tmp_path):
    res = run_experiment(["direct", "hindsight"], ["single-goal"], n_episodes=3, seed=1)
    df = res.episodes
    assert len(df) == 6 and set(df.controller) == {"direct", "hindsight"}
    # paired: the same seeds for both controllers
    seeds = df.pivot(index="episode", columns="controller", values="seed")
    np.testing.assert_array_equal(seeds["direct"], seeds["hindsight"])
    from scipy import stats

    summary = res.summary()
    data = df.assign(time_to_goal=df.time_to_goal.where(df.success, df.duration))  # failures censored
    for c in ("direct", "hindsight"):
        v = np.log(data[data.controller == c].time_to_goal.to_numpy())
        lo, hi = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=v.std(ddof=1) / np.sqrt(len(v)))
        row = summary[summary.controller == c].iloc[0]
        np.testing.assert_allclose([row.time_to_goal, row.time_to_goal_lo, row.time_to_goal_hi],
                                   np.exp([v.mean(), lo, hi]), rtol=1e-12)  # fmt: skip
        d = data[data.controller == c].disagreement.to_numpy()
        np.testing.assert_allclose(row.disagreement, d.mean(), rtol=1e-12)
        if d.std() > 0:  # the arithmetic mean's t interval
            lo, hi = stats.t.interval(0.95, len(d) - 1, loc=d.mean(), scale=d.std(ddof=1) / np.sqrt(len(d)))
            np.testing.assert_allclose([row.disagreement_lo, row.disagreement_hi], [lo, hi], rtol=1e-12)
    paired = res.paired()
    r = paired[(paired.metric == "path_length")].iloc[0]
    a = data[data.controller == "hindsight"].sort_values("episode").path_length.to_numpy()
    b = data[data.controller == "direct"].sort_values("episode").path_length.to_numpy()
    assert r.ratio == pytest.approx(np.exp(np.mean(np.log(a) - np.log(b))), rel=1e-12)
    assert r.p_t == pytest.approx(stats.ttest_rel(np.log(a), np.log(b)).pvalue, rel=1e-9)
    out = res.save(tmp_path / "exp")
    assert (out / "experiment.md").read_text().startswith("## Assistance experiment")
    assert (out / "time_to_goal.png").stat().st_size > 1000
    assert isinstance(res, ExperimentResult)
