"""Benchmark: the calibrated goal belief on the study cohort, beside NN, eq 13's weights and the
Bayesian goal posterior.

Records: ``psychic.make_cohort(n, rng=0)`` (the study's cohort: 25 operators, 60 % single-goal
reaches, 40 % two-goal pick-and-place, 20 Hz, three axes, three known goals). Each record is
scored offline (``GoalTracker`` with one ``JumpDetector`` fit shared by the modes) and online
(``OnlineInference`` streamed sample by sample).

1. Goal labels against the simulated intent (``psychic.goal_metrics``, hold 0.25 s): accuracy,
   mean latency and false switches per record of goal-det (the belief's majority goal) beside
   NN (the known goal nearest the hand), over all records and over the two-goal records. Targets:
   det's false switches <= 1.5 x NN's, accuracy >= 0.93, latency <= 0.6 x NN's.
2. Calibration on the two-goal records: the reliability table (10 bins) of goal-det's goal
   probabilities (``GoalTracker.goal_probs_``, ``Belief.goal_probs``), every goal's probability
   on every sample, with the expected calibration error (ECE, target <= 0.05) and the top goal's
   ECE; beside them, in the same run, the ECE of eq 13's proximity weights (``goal_weights``, what
   goal-det reported before) and of the Bayesian posterior (``BayesianGoalPosterior``, beta 20/m).

Run from the repository root: ``python benchmarks/goal_belief.py [--n 200]`` (``--smoke``: 20
records).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

import psychic
from psychic.goal_calibration import reliability


def score_record(sim: psychic.Simulated) -> dict:
    """Labels and probabilities of one record, offline and online."""
    traj, truth = sim.trajectory, sim.truth
    det = psychic.JumpDetector().fit(traj)
    out: dict = {"task": traj.meta.get("task", ""), "truth": truth.goal_index, "t": traj.t}
    for mode in ("det", "nn"):
        gt = psychic.GoalTracker(mode, jumps=det.jumps_, jump_std=det.jump_std_).fit(traj)
        beliefs = psychic.OnlineInference(float(np.median(traj.dt)), traj.goals, mode).run(traj)
        out[f"offline {mode}"] = gt.goal_index_
        out[f"online {mode}"] = np.array([b.goal_index for b in beliefs])
        if mode == "det":
            out["probs offline"] = gt.goal_probs_
            out["probs online"] = np.array([b.goal_probs for b in beliefs])
            out["weights online"] = np.array([b.goal_weights for b in beliefs])
    out["probs Bayes"] = psychic.BayesianGoalPosterior().fit(traj).posterior_
    return out


def label_figures(records: Sequence[dict], key: str) -> tuple[float, float, float]:
    """Mean accuracy, latency (s) and false switches per record of the labels ``key``."""
    m = [psychic.goal_metrics(r["t"], r[key], r["truth"], hold=0.25) for r in records]
    return (
        float(np.mean([x.accuracy for x in m])),
        float(np.mean([x.mean_latency for x in m])),
        float(np.mean([x.false_switches for x in m])),
    )


def print_labels(records: Sequence[dict]) -> dict[str, float]:
    two = [r for r in records if r["task"] == "two-goal"]
    out = {}
    print("| labels | records | accuracy | latency (s) | false switches / record |")
    print("|---|---|---|---|---|")
    for mode in ("offline", "online"):
        for which, part in (("all", records), ("two-goal", two)):
            nn = label_figures(part, f"{mode} nn")
            det = label_figures(part, f"{mode} det")
            print(f"| NN {mode} | {which} ({len(part)}) | {nn[0]:.3f} | {nn[1]:.3f} | {nn[2]:.3f} |")
            print(
                f"| goal-det {mode} | {which} ({len(part)}) | {det[0]:.3f} | {det[1]:.3f} "
                f"({det[1] / nn[1]:.2f} x NN) | {det[2]:.3f} ({det[2] / max(nn[2], 1e-12):.2f} x NN) |"
            )
            out.update(
                {
                    f"{mode} {which} {k}": v
                    for k, v in zip(("accuracy", "latency", "switches"), det, strict=True)
                }
            )
            out.update(
                {
                    f"{mode} {which} nn {k}": v
                    for k, v in zip(("accuracy", "latency", "switches"), nn, strict=True)
                }
            )
    print()
    return out


def print_calibration(records: Sequence[dict]) -> dict[str, float]:
    two = [r for r in records if r["task"] == "two-goal"]
    truth = np.concatenate([r["truth"] for r in two])
    names = {
        "probs offline": "goal-det goal_probs_ (offline)",
        "probs online": "goal-det Belief.goal_probs (online)",
        "weights online": "eq-13 goal_weights (online det)",
        "probs Bayes": "Bayesian posterior (offline)",
    }
    tables = {k: reliability(np.concatenate([r[k] for r in two]), truth) for k in names}
    top = {k: reliability(np.concatenate([r[k] for r in two]), truth, kind="top").ece for k in names}
    print(f"Calibration on the {len(two)} two-goal records ({truth.size} samples x 3 goals), 10 bins:")
    print()
    print(
        "| bin | "
        + " | ".join(f"{names[k]}: mean p / freq right (n)" for k in ("probs offline", "probs online"))
        + " |"
    )
    print("|---|---|---|")
    a, b = tables["probs offline"], tables["probs online"]
    for i in range(a.count.size):
        cells = [
            f"{t.mean[i]:.3f} / {t.frequency[i]:.3f} ({t.count[i]})" if t.count[i] else "-" for t in (a, b)
        ]
        print(f"| [{a.lower[i]:.1f}, {a.upper[i]:.1f}] | " + " | ".join(cells) + " |")
    print()
    print("| probabilities | ECE (every goal) | ECE (top goal) | vs goal-det online |")
    print("|---|---|---|---|")
    ref = tables["probs online"].ece
    for k, label in names.items():
        print(f"| {label} | {tables[k].ece:.4f} | {top[k]:.4f} | {tables[k].ece / ref:.1f} x |")
    print()
    return {f"ece {k}": tables[k].ece for k in names} | {f"ece top {k}": top[k] for k in names}


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="cohort records (default 200; the study has 600)")
    parser.add_argument("--smoke", action="store_true", help="20 records")
    args = parser.parse_args(argv)
    n = 20 if args.smoke else args.n
    start = time.perf_counter()
    records = [score_record(sim) for sim in psychic.make_cohort(n, rng=0)]
    print(f"make_cohort({n}, rng=0): {sum(r['task'] == 'two-goal' for r in records)} two-goal records")
    print()
    out = print_labels(records)
    out |= print_calibration(records)
    print(f"Total benchmark time: {time.perf_counter() - start:.1f} s")
    return out


if __name__ == "__main__":
    main()
