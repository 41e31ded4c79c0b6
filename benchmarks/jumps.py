"""Benchmark: precision / recall / F1 of ``JumpDetector`` across jump sizes, against z-score baselines.

Setup
-----
Each record is ``psychic.simulate_operator("two-goal", duration=30 s, dt=0.05 s, theta,
diffusion=0.02**2, sync_rate=0.1, jump_dist="fixed", jump_var=(k * sigma * sqrt(dt))**2)`` with the
default per-axis jump rate (0.3/s), hesitations and dwells: a pick-then-place reach on 3 axes (600
steps). With ``jump_dist="fixed"`` every jump is exactly ``±sqrt(jump_var)``, so ``k`` is the jump
size in multiples of the per-step diffusion standard deviation ``sigma * sqrt(dt)``. (Two jumps
landing on the same axis in the same step add as random signs and can cancel to zero; such a step
still counts as a true jump. With seeds 0..19 that is 7 of the 740 true jump cells and 2 of the 72
synchronous steps, so recall tops out near 0.99 per axis and 0.97 synchronous.)

Detectors, all flagging steps ``(T-1, 3)`` per axis:

- ours: ``psychic.JumpDetector()`` with its defaults (detrended, windowed-MAD z at 3.25, ECOD
  budget), ``.jumps_``; its ``.synchronous_`` is also scored against ``truth.synchronous``.
- baseline (a): a global z-score of the raw increments per axis, ``(d - mean(d)) / std(d)`` over
  the whole record, flagged at ``|z| > 3.0``.
- baseline (b): the same with a robust scale, ``(d - median(d)) / (1.4826 MAD(d))``, at
  ``|z| > 3.25`` (our default threshold).

Neither baseline removes the drift, so the fast increments of a reach are mistaken for jumps;
that is the point of the comparison.

The seeds are common random numbers: a given seed draws the same jump times and signs for every
``k``, so rows differ (almost) only in the jump size.

Scoring: true positives, false positives and false negatives are counted per (step, axis) cell
with exact step alignment (no tolerance), summed over all records of a configuration (seeds
0..N-1) and all three axes, and precision, recall and F1 are computed once from the pooled sums
(micro-averaging; not a mean of per-record F1). The synchronous scores pool over steps and records.

Abrupt goal switches: the same records with ``onset_s=0`` (the drift switches on at full strength
at the record start and at the pick-to-place switch, as the paper's SDE with a piecewise-constant
goal), jumps of 5 step stds, theta 2, 3 and 4 /s. Flags in the first two steps after a switch (the
record start included) are not scored either way: those steps agree with neither side's drift.
Ours beside ``JumpDetector(side_z=0)``, the same detector without the one-sided test (a centred
detrend only), in the same run.

Run from the repository root: ``python benchmarks/jumps.py`` (``--smoke`` for a few-second check).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

import psychic

DT = 0.05
SIGMA = 0.02
DURATION = 30.0
SYNC_RATE = 0.1
THETA = 2.5
HARD_THETA = 4.0
FULL_KS = (2, 3, 4, 5, 6, 8, 10)
HARD_KS = (5, 8)
SMOKE_KS = (5, 8)
MAD_TO_SD = 1.482602218505602

Detector = Callable[[np.ndarray], np.ndarray]


def zscore_std(d: np.ndarray, threshold: float = 3.0) -> np.ndarray:
    """Baseline (a): global z-score of raw increments per axis (mean / std), ``|z| > threshold``."""
    sd = np.std(d, axis=0)
    z = (d - np.mean(d, axis=0)) / np.where(sd > 0, sd, np.inf)
    return np.abs(z) > threshold


def zscore_mad(d: np.ndarray, threshold: float = 3.25) -> np.ndarray:
    """Baseline (b): robust global z-score per axis (median / 1.4826 MAD), ``|z| > threshold``."""
    med = np.median(d, axis=0)
    mad = MAD_TO_SD * np.median(np.abs(d - med), axis=0)
    z = (d - med) / np.where(mad > 0, mad, np.inf)
    return np.abs(z) > threshold


@dataclass
class Counts:
    """The flags and true jumps of a configuration, scored pooled (psychic.jump_metrics)."""

    pred: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)

    def add(self, pred: np.ndarray, truth: np.ndarray) -> None:
        self.pred.append(pred)
        self.truth.append(truth)

    def prf(self) -> tuple[float, float, float]:
        return psychic.jump_metrics(np.concatenate(self.pred), np.concatenate(self.truth))[:3]


@dataclass
class Row:
    """Results of one configuration (theta, k) pooled over seeds."""

    theta: float
    k: float
    n_records: int = 0
    n_jumps: int = 0
    n_sync: int = 0
    ours: Counts = field(default_factory=Counts)
    base_a: Counts = field(default_factory=Counts)
    base_b: Counts = field(default_factory=Counts)
    sync: Counts = field(default_factory=Counts)
    t_ours: float = 0.0
    t_base_a: float = 0.0


def simulate(seed: int, k: float, theta: float, onset_s: float = 0.2) -> psychic.Simulated:
    return psychic.simulate_operator(
        "two-goal",
        rng=seed,
        duration=DURATION,
        dt=DT,
        jump_dist="fixed",
        jump_var=(k * SIGMA * np.sqrt(DT)) ** 2,
        theta=theta,
        diffusion=SIGMA**2,
        sync_rate=SYNC_RATE,
        onset_s=onset_s,
    )


def scored_steps(truth: psychic.GroundTruth, n_steps: int = 2) -> np.ndarray:
    """(T-1,) bool: steps outside the first ``n_steps`` after the record start and each switch."""
    keep = np.ones(truth.goal_index.shape[0] - 1, dtype=bool)
    for i in np.concatenate([[0], np.flatnonzero(np.diff(truth.goal_index)) + 1]):
        keep[i : i + n_steps] = False
    return keep


def abrupt_table(thetas: Sequence[float], seeds: Sequence[int], k: float = 5.0) -> list[tuple]:
    """Rows (theta, ours P/R/F1, centred-only P/R/F1, flags after a switch) with onset_s = 0."""
    rows = []
    for theta in thetas:
        ours, centred = Counts(), Counts()
        late = [0, 0]  # flags 2-6 steps after a switch that are not jumps: ours, centred-only
        for seed in seeds:
            sim = simulate(seed, k, theta, onset_s=0.0)
            keep = scored_steps(sim.truth)
            starts = np.concatenate([[0], np.flatnonzero(np.diff(sim.truth.goal_index)) + 1])
            near = np.zeros_like(keep)
            for i in starts:
                near[i + 2 : i + 7] = True
            for j, det in enumerate((psychic.JumpDetector(), psychic.JumpDetector(side_z=0.0))):
                flags = det.fit(sim.trajectory).jumps_
                (ours if j == 0 else centred).add(flags[keep], sim.truth.jumps[keep])
                late[j] += int(np.sum(flags[near] & ~sim.truth.jumps[near]))
        rows.append((theta, ours.prf(), centred.prf(), late))
    return rows


def print_abrupt(rows: Sequence[tuple], n_seeds: int) -> None:
    print(
        f"Abrupt goal switches (onset_s=0), k=5, seeds 0..{n_seeds - 1}; the first two steps after each "
        "switch and the record start not scored"
    )
    head = f"{'theta':>5} | {'ours P     R     F1':^19} | {'side_z=0 P  R     F1':^20}"
    print(head + " | false flags 2-6 steps after")
    for theta, ours, centred, late in rows:
        cells = " ".join(f"{v:5.3f}" for v in ours), " ".join(f"{v:5.3f}" for v in centred)
        print(f"{theta:>5g} | {cells[0]:^19} | {cells[1]:^20} | ours {late[0]:>3d}, side_z=0 {late[1]:>3d}")
    print()


def run_config(k: float, theta: float, seeds: Sequence[int], base_reps: int = 20) -> Row:
    row = Row(theta=theta, k=k)
    for seed in seeds:
        sim = simulate(seed, k, theta)
        traj, truth = sim.trajectory, sim.truth
        d = traj.increments

        t0 = time.perf_counter()
        det = psychic.JumpDetector().fit(traj)
        row.t_ours += time.perf_counter() - t0

        t0 = time.perf_counter()
        for _ in range(base_reps):  # microseconds per call: repeat for a stable timing
            pred_a = zscore_std(d)
        row.t_base_a += (time.perf_counter() - t0) / base_reps

        row.ours.add(det.jumps_, truth.jumps)
        row.base_a.add(pred_a, truth.jumps)
        row.base_b.add(zscore_mad(d), truth.jumps)
        row.sync.add(det.synchronous_, truth.synchronous)
        row.n_records += 1
        row.n_jumps += int(truth.jumps.sum())
        row.n_sync += int(truth.synchronous.sum())
    return row


def _fmt(c: Counts) -> str:
    return " ".join(f"{v:5.3f}" for v in c.prf())


def print_table(title: str, rows: Sequence[Row]) -> None:
    groups = ("ours (JumpDetector)", "(a) z-std @3.0", "(b) z-MAD @3.25", "ours synchronous")
    width = 19
    print(title)
    print(f"{'':>4} {'jumps':>6} {'sync':>6} | " + " | ".join(f"{g:^{width}}" for g in groups))
    sub = f"{'P     R     F1':^{width}}"
    print(f"{'k':>4} {'(true)':>6} {'(true)':>6} | " + " | ".join(sub for _ in groups))
    print("-" * (20 + len(groups) * (width + 3) - 1))
    for r in rows:
        cells = (r.ours, r.base_a, r.base_b, r.sync)
        lead = f"{r.k:>4g} {r.n_jumps:>6d} {r.n_sync:>6d} | "
        print(lead + " | ".join(f"{_fmt(c):^{width}}" for c in cells))
    print()


def print_timing(rows: Sequence[Row]) -> None:
    n = sum(r.n_records for r in rows)
    ours = sum(r.t_ours for r in rows) / n
    base = sum(r.t_base_a for r in rows) / n
    print(f"Wall time per record ({n} records, {int(DURATION / DT)} steps x 3 axes):")
    print(f"  ours (JumpDetector.fit): {ours * 1e3:9.3f} ms")
    print(f"  baseline (a) z-std:      {base * 1e3:9.3f} ms")
    print(f"  ratio ours / (a):        {ours / base:9.0f} x")
    print()


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="k in (5, 8), 3 seeds: a few seconds")
    parser.add_argument("--seeds", type=int, default=None, help="records per k (default 20; smoke 3)")
    args = parser.parse_args(argv)

    n_seeds = args.seeds if args.seeds is not None else (3 if args.smoke else 20)
    seeds = range(n_seeds)
    ks = SMOKE_KS if args.smoke else FULL_KS

    # Warm up (imports, first-call overheads) so they do not land in the timing.
    psychic.JumpDetector().fit(simulate(10_000, 5, THETA).trajectory)

    t_start = time.perf_counter()
    print(
        f"Jump detection, two-goal, {DURATION:g} s at dt={DT:g} s, sigma={SIGMA:g}, sync_rate={SYNC_RATE:g}, "
        f"fixed jumps of k * sigma * sqrt(dt); seeds 0..{n_seeds - 1} per row."
    )
    print("P/R/F1 from TP/FP/FN pooled over all records and axes (sync: over records and steps).")
    print()
    rows = [run_config(k, THETA, seeds) for k in ks]
    print_table(f"theta={THETA:g}/s", rows)
    hard = [run_config(k, HARD_THETA, seeds) for k in HARD_KS]
    print_table(f"Harder: theta={HARD_THETA:g}/s (faster reaches)", hard)
    print_abrupt(abrupt_table((4.0,) if args.smoke else (2.0, 3.0, 4.0), seeds), n_seeds)
    print_timing([*rows, *hard])
    print(f"Total benchmark time: {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
