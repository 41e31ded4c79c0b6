"""Goal-det on the study's cohort against NN: false switches, accuracy, latency and calibration,
offline (GoalTracker) and online (OnlineInference), on fixed seeds."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from psychic import GoalTracker, JumpDetector, OnlineInference, goal_metrics, make_cohort
from psychic.goal_calibration import reliability


@functools.cache
def _scored(n: int):
    """Per record: task, truth, times, labels of det and nn offline and online, det's probabilities."""
    out = []
    for sim in make_cohort(n, rng=0):
        traj = sim.trajectory
        det = JumpDetector().fit(traj)
        rec = {"task": traj.meta["task"], "truth": sim.truth.goal_index, "t": traj.t}
        for mode in ("det", "nn"):
            gt = GoalTracker(mode, jumps=det.jumps_, jump_std=det.jump_std_).fit(traj)
            beliefs = OnlineInference(0.05, traj.goals, mode).run(traj)
            rec[f"offline {mode}"] = gt.goal_index_
            rec[f"online {mode}"] = np.array([b.goal_index for b in beliefs])
            if mode == "det":
                rec["probs offline"] = gt.goal_probs_
                rec["probs online"] = np.array([b.goal_probs for b in beliefs])
        out.append(rec)
    return out


def _figures(records, key):
    m = [goal_metrics(r["t"], r[key], r["truth"], hold=0.25) for r in records]
    return (
        float(np.mean([x.accuracy for x in m])),
        float(np.mean([x.mean_latency for x in m])),
        float(np.mean([x.false_switches for x in m])),
    )


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["offline", "online"])
def test_goal_det_against_nn_on_the_cohort(mode):
    """make_cohort(100, rng=0), 40 of them two-goal. Measured over all records: NN accuracy 0.894,
    latency 0.344 s, 0.12 false switches per record; goal-det offline 0.937, 0.200 s (0.58 x),
    0.02 (0.17 x); online 0.937, 0.204 s (0.59 x), 0.03 (0.25 x). On the two-goal records NN
    0.848, 0.504 s, 0.25; goal-det offline 0.922, 0.256 s, 0.05; online 0.920, 0.264 s, 0.05.
    About 40 s for both modes."""
    records = _scored(100)
    acc_nn, lat_nn, fs_nn = _figures(records, f"{mode} nn")
    acc, lat, fs = _figures(records, f"{mode} det")
    assert fs <= 1.5 * fs_nn, (fs, fs_nn)
    assert acc >= 0.93 and acc >= acc_nn + 0.03, (acc, acc_nn)
    assert lat <= 0.6 * lat_nn, (lat, lat_nn)
    two = [r for r in records if r["task"] == "two-goal"]
    acc2_nn, lat2_nn, fs2_nn = _figures(two, f"{mode} nn")
    acc2, lat2, fs2 = _figures(two, f"{mode} det")
    assert fs2 <= 1.5 * fs2_nn and lat2 <= 0.6 * lat2_nn and acc2 >= acc2_nn + 0.05, (acc2, lat2, fs2)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["offline", "online"])
def test_goal_probabilities_are_calibrated_on_the_cohort(mode):
    """The two-goal records of make_cohort(100, rng=0): expected calibration error over 10 bins
    of every goal's probability (measured 0.0099 offline, 0.0106 online) and of the top goal's
    (0.0178, 0.0188), both <= 0.05."""
    two = [r for r in _scored(100) if r["task"] == "two-goal"]
    probs = np.concatenate([r[f"probs {mode}"] for r in two])
    truth = np.concatenate([r["truth"] for r in two])
    assert reliability(probs, truth).ece <= 0.05
    assert reliability(probs, truth, kind="top").ece <= 0.05


def test_goal_det_on_a_small_cohort():
    """make_cohort(24, rng=0), offline: goal-det beats NN on accuracy and latency with no more
    false switches; its probabilities' ECE stays under 0.08 on so few samples (measured: accuracy
    0.942 vs 0.889, latency 0.191 vs 0.386 s, false switches 0.04 vs 0.17 per record, ECE
    0.009)."""
    records = []
    for s in make_cohort(24, rng=0):
        traj = s.trajectory
        det = JumpDetector().fit(traj)
        rec = {"t": traj.t, "truth": s.truth.goal_index}
        for mode in ("det", "nn"):
            gt = GoalTracker(mode, jumps=det.jumps_, jump_std=det.jump_std_).fit(traj)
            rec[mode] = gt.goal_index_
            if mode == "det":
                rec["probs"] = gt.goal_probs_
        records.append(rec)
    acc, lat, fs = _figures(records, "det")
    acc_nn, lat_nn, fs_nn = _figures(records, "nn")
    assert acc >= acc_nn + 0.02 and lat <= 0.75 * lat_nn and fs <= fs_nn + 0.05, (
        acc,
        lat,
        fs,
        acc_nn,
        lat_nn,
        fs_nn,
    )
    ece = reliability(
        np.concatenate([r["probs"] for r in records]), np.concatenate([r["truth"] for r in records])
    )
    assert ece.ece <= 0.08, ece.ece
