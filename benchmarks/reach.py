"""Benchmark: the separable fast path of ``psychic.reachability`` against the per-voxel reference.

Setup
-----
A 3-D ``LinearOperator`` with the simulator's default parameters (theta = 2.5/s, sigma² = 4e-4 m²/s,
lambda = 0.4/s, sigma_b² = 9e-4 m², jump mean 0), hand at (0, 0, 0.25) m, two goals
((0.30, 0.25, 0.05) and (-0.25, -0.20, 0.12) m, the first two default goals), eight horizons
0.25, 0.5, ..., 2.0 s, and a 64³ grid over [-0.45, 0.45] × [-0.4, 0.4] × [-0.15, 0.55] m.

Both implementations get the same inputs in the same run, for each form ("paper", eq 3, and
"propagated"):

- fast: ``reachability(...)`` (per-axis tables H × N_n, broadcast-added; per-horizon arrays kept),
  and again with ``keep_per_horizon=False`` (only the running maximum: two N³ buffers);
- naive: ``reachability_naive(...)``, every voxel evaluated from ``log_mixture`` with no table
  reuse. At full size it evaluates 8 × 2 × 3 × 64³ mixtures; with ``--naive-fraction f < 1`` it
  runs on the first ``f`` of the voxels (a slab of whole x-planes, same chunking) and its time is
  scaled by 1/f, which the output says.

Fast-path times are the median of ``--repeats`` runs, the naive reference is timed once
(``time.perf_counter``; it takes seconds, so the noise is small); peak memory is the
``tracemalloc`` peak of one separate run of each (numpy reports its buffers to tracemalloc).
The max abs difference is over ``logp`` and ``logp_per_horizon`` on the voxels both computed.

Run from the repository root: ``python benchmarks/reach.py`` (``--smoke`` for a few-second check).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

import psychic
from psychic import ReachSet, reachability, reachability_naive
from psychic.linear import LinearOperator

X_S = np.array([0.0, 0.0, 0.25])
GOALS = np.array([[0.30, 0.25, 0.05], [-0.25, -0.20, 0.12]])
HORIZONS = np.arange(1, 9) * 0.25
BOUNDS = ((-0.45, 0.45), (-0.4, 0.4), (-0.15, 0.55))


def make_model() -> LinearOperator:
    """The simulator's defaults on three axes."""
    return LinearOperator(
        {
            "theta": np.full(3, 2.5),
            "diffusion": np.full(3, 4e-4),
            "jump_rate": np.full(3, 0.4),
            "jump_var": np.full(3, 9e-4),
        }
    )


def timed(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def peak_mib(fn: Callable[[], Any]) -> float:
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def run(n: int, naive_fraction: float, repeats: int, form: str) -> None:
    model = make_model()
    grid = [np.linspace(lo, hi, n) for lo, hi in BOUNDS]
    n0 = max(1, round(naive_fraction * n))
    sub = [grid[0][:n0], grid[1], grid[2]]  # the first n0 x-planes: the same voxels as fast[:n0]
    share = n0 / n

    def fast() -> ReachSet:
        return reachability(model, X_S, GOALS, HORIZONS, grid, form)

    def lean() -> ReachSet:
        return reachability(model, X_S, GOALS, HORIZONS, grid, form, keep_per_horizon=False)

    def naive() -> ReachSet:
        return reachability_naive(model, X_S, GOALS, HORIZONS, sub, form)

    t_fast, r_fast = timed(fast, repeats)
    t_lean, r_lean = timed(lean, repeats)
    t_naive, r_naive = timed(naive, 1)
    t_naive_full = t_naive / share
    m_fast, m_lean, m_naive = peak_mib(fast), peak_mib(lean), peak_mib(naive)
    assert np.array_equal(r_lean.logp, r_fast.logp)
    diff = max(
        np.abs(r_fast.logp_per_horizon[:, :n0] - r_naive.logp_per_horizon).max(),
        np.abs(r_fast.logp[:n0] - r_naive.logp).max(),
    )
    scaled = (
        ""
        if share == 1
        else f" (measured on {n0}/{n} x-planes = {share:.1%} of the voxels, scaled ×{1 / share:.3g})"
    )
    print(f"\nform = {form!r}: grid {n}³ = {n**3:,} voxels, {len(GOALS)} goals, {len(HORIZONS)} horizons")
    print(f"  fast  reachability        {t_fast * 1e3:10.1f} ms   peak {m_fast:8.1f} MiB")
    print(f"  fast  keep_per_horizon=False {t_lean * 1e3:7.1f} ms   peak {m_lean:8.1f} MiB")
    print(f"  naive reachability_naive  {t_naive_full * 1e3:10.1f} ms   peak {m_naive:8.1f} MiB{scaled}")
    print(f"  ratio naive / fast        {t_naive_full / t_fast:10.0f} x   (target >= 100 x)")
    print(f"  max |fast - naive|        {diff:10.2e}   (logp and logp_per_horizon, target <= 1e-10)")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="16³ grid, one repeat (a few seconds)")
    parser.add_argument("--n", type=int, default=None, help="grid points per axis (default 64)")
    parser.add_argument(
        "--naive-fraction", type=float, default=1.0, help="share of x-planes the naive runs on (default 1)"
    )
    parser.add_argument("--repeats", type=int, default=None, help="timed runs of the fast path (default 5)")
    args = parser.parse_args(argv)
    n = args.n if args.n is not None else (16 if args.smoke else 64)
    repeats = args.repeats if args.repeats is not None else (1 if args.smoke else 5)
    if n < 2 or repeats < 1 or not 0 < args.naive_fraction <= 1:
        parser.error("--n must be >= 2, --repeats >= 1 and --naive-fraction in (0, 1]")
    print(f"Reachability benchmark (psychic {psychic.__version__}, numpy {np.__version__})")
    print(f"fast time = median of {repeats} run(s), naive = 1 run; peak = tracemalloc peak of one run")
    for form in ("paper", "propagated"):
        run(n, args.naive_fraction, repeats, form)


if __name__ == "__main__":
    main()
