"""The assistance-settings sweep (benchmarks/assist_sweep.py).

Its rows must be the experiment's and the example's rows for the same seeds (so its ratios are
the tables' ratios on other seeds), a changed setting must reach the MPC it runs (the same rows
as the intent oracle's independent ``--mpc-config`` path), its intervals must be the t intervals
scipy gives, and the README's seeds must be refused.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

_ROOT = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", _ROOT / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


sw = _load("assist_sweep")

from psychic.control import MPCConfig  # noqa: E402
from psychic.sim import run_experiment  # noqa: E402
from scipy import stats  # noqa: E402

from psychic.exceptions import ValidationError  # noqa: E402

SCENARIOS = ("single-goal", "change-of-mind")


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.parametrize("controller", ["mpc", "hindsight"])
def test_scene_rows_are_the_experiments_rows(controller, lifted_deadline):
    ours = sw.scene_rows(controller, 3000, 2, scenarios=SCENARIOS)
    theirs = run_experiment([controller], SCENARIOS, n_episodes=2, seed=3000)._data()
    assert len(ours) == len(theirs) == 4
    for r in ours:
        row = theirs[(theirs.scenario == r["setting"]) & (theirs.episode == r["run"])].iloc[0]
        for key in ("time_to_goal", "disagreement", "yield_time"):
            assert _same(r[key], float(row[key])), (r["setting"], r["run"], key)
        assert r["success"] == bool(row["success"])


def test_robot_rows_are_the_examples_runs(lifted_deadline):
    rows = sw.robot_rows("mpc", 7, 2, 6.0)
    for r in rows:
        ref = sw.EXAMPLE.run("mpc", 7, r["run"], 6.0)
        for key in ("time_to_goal", "disagreement", "yield_time"):
            assert _same(r[key], ref[key])


def test_a_changed_setting_reaches_the_mpc(lifted_deadline):
    io = _load("intent_oracle")
    changes = {"assist_radius": math.inf}
    ours = sw.robot_rows("mpc", 7, 2, 6.0, changes) + sw.scene_rows("mpc", 3000, 1, changes, ["single-goal"])
    theirs = [r for r in io.point_robot_rows(7, 2, 6.0, changes) if r["variant"] == "mpc"]
    theirs += [r for r in io.scene_rows(3000, 1, ["single-goal"], changes) if r["variant"] == "mpc"]
    for a, b in zip(ours, theirs, strict=True):
        assert a["time_to_goal"] == b["time_to_goal"] and a["disagreement"] == b["disagreement"]
    # and it is not the default MPC: the infinite radius reaches the goal sooner on these runs
    default = sw.robot_rows("mpc", 7, 2, 6.0) + sw.scene_rows("mpc", 3000, 1, None, ["single-goal"])
    assert sum(r["time_to_goal"] for r in ours) < sum(r["time_to_goal"] for r in default) - 0.1


def test_intervals_are_scipys_t_intervals():
    rng = np.random.default_rng(5)
    a, b = rng.lognormal(0.5, 0.3, 30), rng.lognormal(0.4, 0.3, 30)
    d = np.log(a) - np.log(b)
    ci = stats.ttest_1samp(d, 0.0).confidence_interval(0.95)
    m, lo, hi = sw.paired_ratio(a, b)
    np.testing.assert_allclose([m, lo, hi], np.exp([d.mean(), ci.low, ci.high]), rtol=1e-12)
    # the paired ratio is the ratio of the geometric means
    np.testing.assert_allclose(m, np.exp(np.log(a).mean()) / np.exp(np.log(b).mean()), rtol=1e-12)


def test_settings_parse_and_drop_the_defaults_twice():
    s = sw.settings_from(
        ["assist_radius=0.04,inf", "assist_speed=0,0.5"], ["confidence_ramp=0.05:0.3 alpha_max=0.7"]
    )
    # the defaults first; radius 0.04 with speed 0 is the defaults again; alpha_max=0.7 is a default
    assert s[0] == {} and len(s) == 5
    assert {"assist_radius": math.inf, "assist_speed": 0.5} in s
    assert s[-1] == {"confidence_ramp": (0.05, 0.3)}
    with pytest.raises(ValidationError, match="confidence_ramp"):
        sw.settings_from([], ["confidence_ramp=0.5:0.1"])
    assert MPCConfig().replace(**s[-1]).confidence_ramp == (0.05, 0.3)


@pytest.mark.parametrize("argv", [["--seed", "2024"], ["--scene-seed", "0"]])
def test_the_reported_seeds_are_refused(argv):
    with pytest.raises(ValidationError, match="validation seeds only"):
        sw.main([*argv, "--smoke"])
