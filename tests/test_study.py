"""The retrospective study: cohort, per-record scores against direct recomputation, tables, Dask."""

import functools

import numpy as np
import pytest

from psychic import GoalTracker, JumpDetector, OnlineInference, PsychicError, SindyOperator, goal_metrics
from psychic.cli import main
from psychic.study import STRATEGIES, make_cohort, run_study


@functools.cache
def _small_study():
    cohort = make_cohort(8, n_operators=4, rng=11)
    return cohort, run_study(cohort, n_jobs=1)


def test_cohort_shape_and_individual_operators():
    cohort = make_cohort(50, n_operators=25, rng=5)
    tasks = [c.trajectory.meta["task"] for c in cohort]
    assert tasks.count("single-goal") == 30 and tasks.count("two-goal") == 20  # 60 % / 40 %, as 360 / 240
    ops = [c.trajectory.meta["operator"] for c in cohort]
    assert sorted(set(ops)) == list(range(25)) and max(ops.count(k) for k in range(25)) == 2
    theta = {c.trajectory.meta["operator"]: c.truth.params.theta[0] for c in cohort}
    assert len(set(np.round(list(theta.values()), 9))) == 25  # individual parameters
    assert 1.0 < np.median(list(theta.values())) < 4.0
    for c in cohort:
        assert np.allclose(np.diff(c.trajectory.t), 0.05) and c.trajectory.n_axes == 3
    again = make_cohort(50, n_operators=25, rng=5)
    assert all(np.array_equal(a.trajectory.x, b.trajectory.x) for a, b in zip(cohort, again, strict=True))
    with pytest.raises(PsychicError, match="single_fraction"):
        make_cohort(10, single_fraction=1.5)


@pytest.mark.slow
def test_scores_match_a_direct_recomputation():
    """Each score is what the public estimators give when run by hand on the same record."""
    cohort, res = _small_study()
    s = res.scores
    assert len(s) == len(cohort) * len(STRATEGIES) * 2 and (s["error"] == "").all()
    rec = next(c for c in cohort if c.trajectory.meta["task"] == "two-goal")
    traj = rec.trajectory
    mine = s[s["trajectory"] == traj.name].set_index(["strategy", "mode"])["rss"]
    det = JumpDetector().fit(traj)
    size = np.sqrt(det.km_.global_.jump_var)
    track = GoalTracker("det", jumps=det.jumps_, jump_std=size).fit(traj).goal_
    model = SindyOperator().fit(traj, track)
    pred = model.predict(traj.x[:-1], track[:-1], traj.dt)
    assert mine[("SINDy/det", "offline")] == pytest.approx(np.sum((pred - traj.x[1:]) ** 2), rel=1e-12)
    beliefs = OnlineInference(0.05, traj.goals, "nn").run(traj)
    pred = np.array([b.prediction for b in beliefs[:-1]])
    assert mine[("SINDy/NN", "online")] == pytest.approx(np.sum((pred - traj.x[1:]) ** 2), rel=1e-12)
    g = res.goal_scores
    row = g[(g["trajectory"] == traj.name) & (g["strategy"] == "NN") & (g["mode"] == "offline")].iloc[0]
    nn = GoalTracker("nn", jumps=det.jumps_, jump_std=size).fit(traj).goal_index_
    expected = goal_metrics(traj.t, nn, rec.truth.goal_index).accuracy
    assert row["accuracy"] == pytest.approx(expected, abs=1e-15)


@pytest.mark.slow
def test_tables_agree_with_the_scores():
    _, res = _small_study()
    ok = res.scores
    t1 = res.table1.set_index("strategy")
    assert list(t1.index) == list(STRATEGIES)
    for mode in ("offline", "online"):
        for task in ("single-goal", "two-goal"):
            sel = ok[(ok["mode"] == mode) & (ok["task"] == task) & (ok["strategy"] == "SINDy/det")]["rss"]
            geo = float(np.exp(np.mean(np.log(sel))))
            cell = t1.loc["SINDy/det", f"{mode} {task}"]
            assert cell.startswith(f"{geo:.4g} [")
            lo, hi = (float(v) for v in cell.split("[")[1].rstrip("]").split(","))
            assert lo < geo < hi
    for mode in ("offline", "online"):
        a = res.anova[mode]
        assert list(a.index) == ["model", "goal", "model:goal", "residual"]
        assert int(a["df"].sum()) == len(ok[ok["mode"] == mode]) - 1
        assert len(res.tukey[mode]) == 15  # 6 strategies, all pairs
    assert set(res.table2["xi"]) == {"equal", "SINDy"}
    assert np.all(np.isfinite(res.table2[["xi1", "xi2", "xi3", "xi4", "goal_rss"]].to_numpy()))
    gt = res.goal_table.set_index(["mode", "strategy"])
    assert set(gt.index) >= {("offline", "NN"), ("offline", "det"), ("offline", "Bayes"), ("online", "det")}
    assert ((gt["accuracy"] >= 0) & (gt["accuracy"] <= 1)).all()
    text = res.to_markdown()
    for needle in ("Table I", "Table II", "Table III (offline)", "Tukey HSD", "Goal inference"):
        assert needle in text


@pytest.mark.slow
def test_calibration_table_agrees_with_a_direct_recomputation():
    """The study's reliability rows are psychic.reliability on goal-det's probabilities: offline
    GoalTracker.goal_probs_, online Belief.goal_probs, beside the Bayesian posterior's."""
    from psychic import BayesianGoalPosterior, reliability

    cohort, res = _small_study()
    cal = res.calibration
    assert set(cal["mode"]) == {"offline", "online", "Bayes offline"} and set(cal["records"]) == {
        "two-goal",
        "all",
    }
    two = [c for c in cohort if c.trajectory.meta["task"] == "two-goal"]
    probs = {"offline": [], "online": [], "Bayes offline": []}
    for c in two:
        traj = c.trajectory
        det = JumpDetector().fit(traj)
        probs["offline"].append(
            GoalTracker("det", jumps=det.jumps_, jump_std=det.jump_std_).fit(traj).goal_probs_
        )
        probs["online"].append(
            np.array([b.goal_probs for b in OnlineInference(0.05, traj.goals, "det").run(traj)])
        )
        probs["Bayes offline"].append(BayesianGoalPosterior().fit(traj).posterior_)
    truth = np.concatenate([c.truth.goal_index for c in two])
    for mode, parts in probs.items():
        rel = reliability(np.concatenate(parts), truth)
        rows = cal[(cal["mode"] == mode) & (cal["records"] == "two-goal")]
        assert len(rows) == 10 and rows["ece"].iloc[0] == pytest.approx(rel.ece, abs=1e-15)
        np.testing.assert_array_equal(rows["count"].to_numpy(), rel.count)
        top = reliability(np.concatenate(parts), truth, kind="top").ece
        assert rows["ece_top"].iloc[0] == pytest.approx(top, abs=1e-15)
    assert "Calibration of the goal probabilities" in res.to_markdown()


@pytest.mark.slow
def test_parallel_run_gives_the_same_tables():
    cohort, res = _small_study()
    par = run_study(cohort, n_jobs=2)
    np.testing.assert_array_equal(par.scores["rss"].to_numpy(), res.scores["rss"].to_numpy())
    assert par.table1.equals(res.table1)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_tables():
    """A dozen trajectories on a loopback LocalCluster: the tables of the local run, exactly."""
    distributed = pytest.importorskip("dask.distributed")
    cohort = make_cohort(12, n_operators=6, rng=3)
    local = run_study(cohort, n_jobs=1)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        remote = run_study(cohort, scheduler=cluster.scheduler_address)
    np.testing.assert_array_equal(remote.scores["rss"].to_numpy(), local.scores["rss"].to_numpy())
    for name in ("table1", "table2", "goal_table"):
        assert getattr(remote, name).equals(getattr(local, name)), name
    for mode in local.anova:
        assert remote.anova[mode].equals(local.anova[mode])
        assert remote.tukey[mode].equals(local.tukey[mode])


def test_bad_input():
    cohort = make_cohort(4, rng=0)
    with pytest.raises(PsychicError, match="at least 2 records"):
        run_study(cohort[:1])
    with pytest.raises(PsychicError, match="Simulated records"):
        run_study([c.trajectory for c in cohort])
    with pytest.raises(PsychicError, match="n_jobs"):
        run_study(cohort, n_jobs=0)


def test_cli_study_and_goals(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["study", "--n", "4", "--operators", "2", "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "Table I" in text and "Tables written to" in text
    for name in ("study.md", "scores.csv", "table1.csv", "table2.csv", "goal_metrics.csv"):
        assert (out / name).stat().st_size > 0
    assert main(["study", "--n", "1", "--out", str(out)]) == 2
    assert "--n" in capsys.readouterr().err

    traj = tmp_path / "t.csv"
    main(["simulate", "--scenario", "change-of-mind", "--seed", "3", "--out", str(traj)])
    capsys.readouterr()
    png = tmp_path / "goals.png"
    assert main(["goals", str(traj), "--mode", "det", "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "goal switches" in text and png.stat().st_size > 10_000
    assert main(["goals", str(traj), "--mode", "disc"]) == 0
    assert "Discovered goals" in capsys.readouterr().out
