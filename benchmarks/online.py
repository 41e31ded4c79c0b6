"""Streaming inference: per-sample cost of ``OnlineInference.update`` against refitting pysindy.

Ours: one ``OnlineInference(mode="det", model="sindy")`` stream per length T on a simulated
'tour' record at 20 Hz, each ``update`` timed with ``time.perf_counter``; the median and 90th
percentile are over the LAST ``window`` samples of each stream (500 by default), so they are
the cost at that length. A constant-cost method has ratio median(T_max) / median(T_min) near 1
(target <= 1.5).

The paper's method, in the same run: at every new sample, refit pysindy's SSR
(``psychic.polynomial.fit_polynomial``, the seam the offline ``SindyOperator`` uses) on the whole prefix
for each Kramers-Moyal coefficient M1, M2, M4, M6 of each axis (the paper fits every KM
coefficient by SINDy; our update yields the same terms: drift, diffusion, jump rate and
variance), with the online stream's goal track as the control input. Also printed: the drift
refit alone against our whole update and against our drift part alone, and a refit of the
whole offline pipeline at every sample. Timed at
``refit_samples`` consecutive samples ending at T = ``refit_at`` (1000 by default), so it is the
cost at T ~ 1000; ours is the median of the same samples of our T = ``refit_at`` stream, and the
ratio refit / ours is printed (target >= 50). Last, the update's Python-float fast paths (the
degree-1 SSR, the goal likelihood, the eq-13 step) beside the references they are tested
against, timed on the same stream state.

    python benchmarks/online.py [--smoke]
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import time
from collections.abc import Sequence

import numpy as np

from psychic import simulate_operator
from psychic.online import OnlineInference
from psychic.polynomial import fit_polynomial

DT = 0.05
SSR = {"alpha": 1e-6, "criteria": "coefficient_value", "normalize_columns": True}


def stream_times(traj, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample ``update`` times (s) of a fresh det/SINDy stream over the first ``n`` samples,
    and the goal track (n, D) it produced."""
    oi = OnlineInference(DT, traj.goals, "det")
    times = np.empty(n)
    goals = np.empty((n, traj.n_axes))
    gc.collect()
    for i in range(n):
        t, x = traj.t[i], traj.x[i]
        t0 = time.perf_counter()
        belief = oi.update(t, x)
        times[i] = time.perf_counter() - t0
        goals[i] = belief.goal
    return times, goals


KM_ORDERS = (1, 2, 4, 6)  # the paper fits each Kramers-Moyal coefficient by SINDy


def refit_times(traj, goal: np.ndarray, samples: range, orders: tuple[int, ...] = KM_ORDERS) -> np.ndarray:
    """Time (s) to refit pysindy on every axis on the prefix ending at each sample: one SSR fit
    per KM coefficient in ``orders`` (the pointwise samples ``d**n / dt`` on the library of
    ``(x, g)``, eq 4-7), as the paper's method does; ``orders=(1,)`` is the drift alone."""
    out = np.empty(len(samples))
    for j, n in enumerate(samples):
        t0 = time.perf_counter()
        dt = np.diff(traj.t[: n + 1])
        for a in range(traj.n_axes):
            x = traj.x[:n, a]
            d = traj.x[1 : n + 1, a] - x
            for order in orders:
                fit_polynomial(x, traj.t[:n], d**order / dt, goal[:n, a], 1, SSR, ("x", "g"))
        out[j] = time.perf_counter() - t0
    return out


def sindy_step_times(traj, goal: np.ndarray, samples: range) -> np.ndarray:
    """Like for like with the refit: our SINDy part alone at each sample, i.e. adding the step to
    the normal equations of every axis and running SSR on them (what ``update`` does for the drift)."""
    from psychic._ssr import polynomial_features, polynomial_powers
    from psychic._ssr_batch import ssr_normal_many

    powers = polynomial_powers(1)
    d, p = traj.n_axes, powers.shape[0]
    gram, rhs, yy = np.zeros((d, p, p)), np.zeros((d, p)), np.zeros(d)
    first = samples.start
    x, t = traj.x, traj.t
    theta = np.stack([polynomial_features(x[:first, a], goal[:first, a], powers) for a in range(d)])
    y = (x[1 : first + 1] - x[:first]) / np.diff(t[: first + 1])[:, None]
    gram += np.einsum("anp,anq->apq", theta, theta)
    rhs += np.einsum("anp,na->ap", theta, y)
    yy += np.einsum("na,na->a", y, y)
    out = np.empty(len(samples))
    for j, n in enumerate(samples):
        t0 = time.perf_counter()
        row = polynomial_features(x[n], goal[n], powers)
        yn = (x[n + 1] - x[n]) / (t[n + 1] - t[n])
        gram += row[:, :, None] * row[:, None, :]
        rhs += row * yn[:, None]
        yy += yn * yn
        ssr_normal_many(gram, rhs, yy, n + 1, **SSR)
        out[j] = time.perf_counter() - t0
    return out


def per_call_us(fn, repeat: int) -> float:
    """Median time (us) of ``fn()`` over ``repeat`` calls."""
    times = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times)) * 1e6


def fast_paths(traj, n: int, repeat: int) -> list[tuple[str, float, float]]:
    """The update's Python-float fast paths against their references, each on the state of a
    det/SINDy stream after ``n`` samples: (what, ours us, reference us). The general scalar SSR,
    log_evidence and goal_step_reference give the same bits (tested); numpy's ssr_normal agrees
    to rounding."""
    from psychic._ssr import ssr_normal
    from psychic._ssr_scalar import ssr_small, ssr_small_fit
    from psychic.goal_belief import log_evidence, log_evidence_floats
    from psychic.goal_motion import goal_step, goal_step_reference

    oi = OnlineInference(DT, traj.goals, "det")
    for t, x in zip(traj.t[:n], traj.x[:n], strict=True):
        belief = oi.update(t, x)
    sd = oi._sindy  # the stream's normal equations
    gram, rhs, yy = sd._gram, sd._rhs, sd._yy
    lists = [(gram[a].tolist(), rhs[a].tolist(), float(yy[a])) for a in range(traj.n_axes)]
    opts = {"alpha": SSR["alpha"], "max_iter": 20, "alias": True, "unbias": True}

    def ours_ssr():
        for g, r, y in lists:
            ssr_small_fit(g, r, y, **opts)

    def scalar_ssr():
        for a in range(traj.n_axes):
            ssr_small(gram[a], rhs[a], float(yy[a]), SSR["alpha"], 20, True, True, True)

    def numpy_ssr():
        for a in range(traj.n_axes):
            ssr_normal(gram[a], rhs[a], float(yy[a]), n, **SSR)

    x, v = traj.x[n - 1], belief.velocity
    vv, s = float(v @ v), 0.06
    speed = float(np.sqrt(v @ v))
    v_dir = v / speed if speed > 0 else np.zeros_like(v)
    step = (oi._g, x, v_dir, 0.4, 0.0, traj.goals, oi.xi, oi.proximity, DT, 0.2, None)
    ssr_us = per_call_us(ours_ssr, repeat)
    return [
        ("SSR of every axis (written out / the general scalar path, same bits)", ssr_us,
         per_call_us(scalar_ssr, repeat)),
        ("SSR of every axis (written out / numpy's ssr_normal, to rounding)", ssr_us,
         per_call_us(numpy_ssr, repeat)),
        ("goal likelihood (log_evidence_floats / log_evidence, same bits)",
         per_call_us(lambda: log_evidence_floats(x, v, vv, s, traj.goals, 4.0), repeat),
         per_call_us(lambda: log_evidence(x, v, s, traj.goals, 4.0), repeat)),
        ("eq 13 step (goal_step / goal_step_reference, same bits)",
         per_call_us(lambda: goal_step(*step), repeat),
         per_call_us(lambda: goal_step_reference(*step), repeat)),
    ]  # fmt: skip


def pipeline_times(traj, samples: range) -> np.ndarray:
    """The paper's protocol in full: at each sample, refit the offline pipeline on the prefix
    (jump detector, goal-det tracker, SINDy operator conditioned on its goal track)."""
    from psychic import GoalTracker, JumpDetector, SindyOperator, Trajectory

    out = np.empty(len(samples))
    for j, n in enumerate(samples):
        t0 = time.perf_counter()
        prefix = Trajectory(traj.t[: n + 1], traj.x[: n + 1], goals=traj.goals)
        det = JumpDetector().fit(prefix)
        size = det.jump_std_
        track = GoalTracker("det", jumps=det.jumps_, jump_std=size).fit(prefix).goal_
        SindyOperator().fit(prefix, track)
        out[j] = time.perf_counter() - t0
    return out


def environment() -> str:
    import scipy

    try:
        import pysindy

        ps_version = pysindy.__version__
    except (ImportError, AttributeError):  # pragma: no cover - optional in principle
        ps_version = "?"
    return (
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"pysindy {ps_version}, {os.cpu_count()} CPUs, {platform.machine()} {platform.system()}"
    )


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (T = 60, 120), a few seconds")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.smoke:
        lengths, window, refit_at, refit_samples = (60, 120), 30, 120, 10
    else:
        lengths, window, refit_at, refit_samples = (500, 1000, 5000), 500, 1000, 50
    n_max = max(lengths)
    sim = simulate_operator("tour", rng=args.seed, duration=(n_max + 1) * DT)
    traj = sim.trajectory

    print(f"environment: {environment()}")
    print(f"OnlineInference.update, mode det, model sindy, degree 1, 'tour' record at {1 / DT:.0f} Hz")
    print(f"per-sample time over the last {window} samples of each stream (microseconds)")
    print(f"{'T':>6} {'median us':>10} {'p90 us':>9}")
    medians: dict[int, float] = {}
    streams: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for n in lengths:
        times, goals = stream_times(traj, n)
        streams[n] = (times, goals)
        last = times[-window:]
        medians[n] = float(np.median(last))
        print(f"{n:>6d} {medians[n] * 1e6:>10.1f} {np.percentile(last, 90) * 1e6:>9.1f}")
    growth = medians[lengths[-1]] / medians[lengths[0]]
    print(f"ratio median T={lengths[-1]} / T={lengths[0]}: {growth:.3f} (target <= 1.5)")

    print()
    print(
        f"paper's method: pysindy SSR refits of the KM coefficients M1, M2, M4, M6 (eq 4-9) on the whole "
        f"prefix, {traj.n_axes} axes, at every sample; median over {refit_samples} samples ending at T, "
        "beside our whole update (drift, diffusion, jump terms, jumps, goals) on the same samples"
    )
    print(f"{'T':>6} {'refit ms/sample':>16} {'ours us/sample':>15} {'ratio refit/ours':>17}")
    ratios: dict[int, float] = {}
    for n in sorted({*lengths, refit_at}):
        ours_times, goal = streams[n] if n in streams else stream_times(traj, n)
        # the update that takes sample k refits on the prefix of k + 1 samples (k steps)
        refit = refit_times(traj, goal, range(n - refit_samples, n))
        ours = float(np.median(ours_times[n - refit_samples : n]))
        ratios[n] = float(np.median(refit)) / ours
        print(f"{n:>6d} {np.median(refit) * 1e3:>16.2f} {ours * 1e6:>15.1f} {ratios[n]:>17.1f}")
    speedup = ratios[refit_at]
    print(f"ratio refit / ours at T={refit_at}: {speedup:.1f} (target >= 50)")

    ours_times, goal = streams[refit_at] if refit_at in streams else stream_times(traj, refit_at)
    window_at = range(refit_at - refit_samples, refit_at)
    part = float(np.median(sindy_step_times(traj, goal, window_at)))
    drift_refit = float(np.median(refit_times(traj, goal, window_at, orders=(1,))))
    drift_only = drift_refit / float(np.median(ours_times[window_at.start : window_at.stop]))
    like = drift_refit / part
    print(
        f"the drift alone at T={refit_at}: pysindy's drift refit {drift_refit * 1e3:.2f} ms per sample is "
        f"{drift_only:.1f}x our whole update and {like:.1f}x our drift part (normal equations + SSR, "
        f"{part * 1e6:.1f} us)"
    )
    print(f"the update's fast paths beside their references, on the stream's state at T={refit_at}:")
    for what, ours_us, ref_us in fast_paths(traj, refit_at, 200 if args.smoke else 2000):
        print(f"  {what}: {ours_us:.1f} us vs {ref_us:.1f} us, {ref_us / ours_us:.1f}x")
    full_samples = range(refit_at - (2 if args.smoke else 5), refit_at)
    full = float(np.median(pipeline_times(traj, full_samples)))
    ours = float(np.median(ours_times[full_samples.start : full_samples.stop]))
    whole = full / ours
    print(
        f"the paper's protocol in full at T={refit_at} (jump detector + goal-det + SINDy operator refitted "
        f"on the prefix every sample): {full * 1e3:.1f} ms vs our whole update {ours * 1e6:.1f} us: "
        f"ratio {whole:.0f}"
    )
    return {
        "growth": growth,
        "speedup": speedup,
        "like_for_like": like,
        "drift_only": drift_only,
        "full_pipeline": whole,
        **{f"ratio_{n}": r for n, r in ratios.items()},
    }


if __name__ == "__main__":
    main()
