"""SINDy operator: fit time, and evaluation time of the exported CasADi function.

Fit: ``SindyOperator().fit`` on simulated records of several lengths, beside a bare pysindy
SSR fit of the drift alone (the part of our fit that is pysindy's), same data, same run.
Evaluation: one call of the operator terms at a single (x, g), as the MPC makes it every
step — the CasADi ``Function`` from ``to_casadi()`` beside our numpy evaluation and
pysindy's ``predict``; and a batch of 10 000 rows (CasADi ``map``) beside numpy.

    python benchmarks/sindy.py [--smoke]
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from psychic import simulate_operator
from psychic.sindy import SindyOperator


def best_of(fn: Callable[[], object], repeats: int, number: int = 1) -> float:
    """Best wall time per call over ``repeats`` rounds of ``number`` calls (seconds)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args(argv)
    import pysindy as ps

    durations = (15.0, 60.0) if args.smoke else (15.0, 120.0, 600.0)
    repeats = 2 if args.smoke else 5
    print(f"Fit time (best of {repeats}), 3 axes, 20 Hz")
    print(f"{'record':>10} {'samples':>8} {'ours ms':>9} {'pysindy drift-only ms':>22} {'ratio':>7}")
    for dur in durations:
        s = simulate_operator("tour", rng=0, duration=dur, onset_s=0.0, hesitation_rate=0.0)
        traj, goal = s.trajectory, s.truth.goal
        ours = best_of(lambda traj=traj, goal=goal: SindyOperator().fit(traj, goal), repeats)

        def bare(traj=traj, goal=goal) -> None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for k in range(3):
                    m = ps.SINDy(
                        optimizer=ps.SSR(alpha=1e-6, normalize_columns=True),
                        feature_library=ps.PolynomialLibrary(degree=1),
                    )
                    m.fit(
                        traj.x[:-1, k : k + 1],
                        t=traj.t[:-1],
                        x_dot=traj.increments[:, k : k + 1] / traj.dt[:, None],
                        u=goal[:-1, k : k + 1],
                    )

        peer = best_of(bare, repeats)
        print(
            f"{dur:>8.0f} s {traj.n_samples:>8d} {ours * 1e3:>9.1f} {peer * 1e3:>22.1f} {ours / peer:>7.2f}"
        )

    s = simulate_operator("tour", rng=0, duration=120.0, onset_s=0.0, hesitation_rate=0.0)
    model = SindyOperator().fit(s.trajectory, s.truth.goal)
    f = model.to_casadi()
    x1, g1 = np.array([0.1, -0.05, 0.2]), np.array([0.3, 0.25, 0.05])
    xr, gr = x1[None], g1[None]
    ref = ps.SINDy(
        optimizer=ps.SSR(alpha=1e-6, normalize_columns=True), feature_library=ps.PolynomialLibrary(degree=1)
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref.fit(
            s.trajectory.x[:-1, :1],
            t=s.trajectory.t[:-1],
            x_dot=s.trajectory.increments[:, :1] / 0.05,
            u=s.truth.goal[:-1, :1],
        )
    n_call = 200 if args.smoke else 2000
    t_ca = best_of(lambda: f(x1, g1), repeats, n_call)
    t_np = best_of(lambda: model._terms(xr, gr), repeats, n_call)
    t_ps = best_of(lambda: ref.predict(xr[:, :1], u=gr[:, :1]), repeats, max(n_call // 10, 20))
    print("\nOne evaluation of all four terms at one (x, g) (drift only for pysindy, one axis)")
    print(f"  casadi Function   {t_ca * 1e6:9.1f} us")
    print(f"  numpy (ours)      {t_np * 1e6:9.1f} us   ratio numpy / casadi  {t_np / t_ca:6.1f}")
    print(f"  pysindy predict   {t_ps * 1e6:9.1f} us   ratio pysindy / casadi {t_ps / t_ca:6.1f}")
    n = 10_000
    rng = np.random.default_rng(0)
    xb, gb = rng.uniform(-0.4, 0.4, (n, 3)), rng.uniform(-0.4, 0.4, (n, 3))
    fm = f.map(n)
    t_cam = best_of(lambda: fm(xb.T, gb.T), repeats)
    t_npb = best_of(lambda: model._terms(xb, gb), repeats)
    print(
        f"\nBatch of {n} rows: casadi map {t_cam * 1e3:.2f} ms, numpy {t_npb * 1e3:.2f} ms, "
        f"ratio numpy / casadi {t_npb / t_cam:.2f}"
    )
    diff = max(
        np.abs(np.array(a).T - b).max() for a, b in zip(fm(xb.T, gb.T), model._terms(xb, gb)[:4], strict=True)
    )
    print(f"max |casadi - numpy| over the batch: {diff:.2e}")


if __name__ == "__main__":
    main()
