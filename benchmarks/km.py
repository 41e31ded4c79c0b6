"""Side-by-side benchmark: psychic.KramersMoyal against ``kramersmoyal.km`` and ``jumpdiff.moments``.

Every estimator sees the same simulated 1-D record (``simulate_operator("tour", rng=0, n_axes=1,
duration=5000 s)`` at 20 Hz, 100 000 samples: a mean-reverting jump-diffusion with known sigma²,
lambda and sigma_b²), once with a slow drift (theta = 1/s) and once with the default fast reaching
motion (theta = 2.5/s). For each estimator the script prints the wall time (median of the repeats,
``time.perf_counter``, simulation excluded), the signed relative errors of sigma², lambda and
sigma_b² against the generating parameters, and the ratios time / time(ours) and
|error| / |error(ours)|, "ours" being the default ``KramersMoyal()`` (drift-corrected, mixture fit).

How the peers' conventions were handled (read from their source, kramersmoyal 0.4.1, jumpdiff 0.4.2)
-----------------------------------------------------------------------------------------------------
* Per-sample vs per-second: both peers take only the series (``np.diff(timeseries)``, no time axis)
  and return moments *per sample*. They are divided by dt here (the record is uniformly sampled;
  the script checks that). The ratio M6 / (5 M4) is dt-free.
* n! normalisation: ``kramersmoyal.km(x, bins, powers)`` returns ``(kmc, edges)`` (in that order,
  ``edges`` a list of bin centres) with ``kmc[i] = M^(p_i) / p_i!``; row 0 is the kernel-smoothed
  sample count. Rows are multiplied back by ``p_i!``. ``jumpdiff.moments(x, bins, power=6)``
  returns ``(edges, moments)`` with ``moments`` of shape (power+1, bins, n_lags); with the default
  ``norm=False`` it is *not* divided by n!. Its default ``correction=True`` replaces the raw
  conditional moments by their second-order corrections (``F2 = M2 - M1²``,
  ``F4 = M4 - 4 M1 M3 + 18 M1² M2 - 3 M2² - 15 M1⁴``, ... per bin), i.e. roughly the per-bin
  cumulants, which removes the state-conditional drift and the Gaussian part of M4 and M6.
* From bins to one whole-record estimate: both peers estimate moments conditional on the state x
  (Nadaraya–Watson, Epanechnikov kernel, Silverman bandwidth, 5000 bins by default; all defaults
  kept). The parameters here are constant in x, so the bins are combined by the density-weighted
  average with the smoothed counts (``kmc[0]`` / ``moments[0]``) as weights, bins whose count is
  below the peers' own ``tol`` (1e-10) excluded:

  - ``kramersmoyal.km``: weighted average of each M^(n)(x), then eq 8–9 on the averages. (The
    weighted sum of a Nadaraya–Watson ratio is the sum of the smoothed numerator, so this is the
    pooled raw moment; it should agree with our ``correction=False`` row up to binning.)
  - ``jumpdiff`` (its helpers): ``jumpdiff.jump_amplitude(moments)`` (which, despite the name,
    returns the jump *variance* sigma_b² = weighted average over bins of M6(x) / (5 M4(x))) and
    ``jumpdiff.jump_rate(moments)`` (weighted average of M4(x) / (3 sigma_b⁴), per sample: divided
    by dt). jumpdiff has no diffusion helper: sigma² = weighted average of M2(x) / dt minus
    lambda sigma_b².
  - ``jumpdiff`` (pooled): the same ``moments`` call, but eq 8–9 on the weighted averages of
    M2, M4, M6, like the kramersmoyal row, which avoids averaging ratios of noisy bins.

  Each peer row times the peer's own call plus this combination step (a few ms at most).
* Peers' warnings (divisions in empty bins, ...) are suppressed and counted in the ``note`` column;
  a peer that raises is reported in its row instead of stopping the benchmark.

Reference rows: ``KramersMoyal(jump_method="moments")`` (drift-corrected cumulants, eq 8–9) and
``KramersMoyal(correction=False)`` (the raw eq 8–9 of the paper).

Run from the repository root: ``python benchmarks/km.py`` (about 15 s on 2 cores) or
``python benchmarks/km.py --smoke`` (a few seconds).
"""

from __future__ import annotations

import argparse
import importlib
import math
import statistics
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import psychic

PARAMS = ("diffusion", "jump_rate", "jump_var")
LABELS = ("sigma²", "lambda", "sigma_b²")
TOL = 1e-10  # both peers' default threshold on the smoothed count below which a bin is empty


@dataclass(frozen=True)
class Estimate:
    """Whole-record jump-diffusion parameters of one axis."""

    diffusion: float  # sigma², m²/s
    jump_rate: float  # lambda, 1/s
    jump_var: float  # sigma_b², m²


@dataclass(frozen=True)
class Case:
    """A simulated record and everything the estimators need from it."""

    name: str
    traj: psychic.Trajectory
    x: np.ndarray  # (T,) the single axis
    dt: float  # uniform sampling interval, s
    truth: Estimate


@dataclass(frozen=True)
class Row:
    """One estimator's result on one case: a median time and an estimate, or a failure."""

    name: str
    seconds: float | None
    estimate: Estimate | None
    failure: str | None = None
    note: str = ""


Runner = Callable[[Case], Estimate]


# ---------------------------------------------------------------------------------------- helpers
def eq89(m2: float, m4: float, m6: float) -> Estimate:
    """Paper eq 8–9 on per-second raw moments, unguarded (non-finite values are reported as such)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        jv = np.float64(m6) / (5.0 * np.float64(m4))
        lam = np.float64(m4) / (3.0 * jv**2)
        dif = np.float64(m2) - lam * jv
    return Estimate(float(dif), float(lam), float(jv))


def bin_average(weights: np.ndarray, values: np.ndarray) -> float:
    """Density-weighted average over bins, bins with a smoothed count below TOL excluded."""
    keep = weights >= TOL
    return float(np.sum(weights[keep] * values[keep]) / np.sum(weights[keep]))


def load_peer(module: str) -> Any | None:
    try:
        return importlib.import_module(module)
    except ImportError:
        return None


# -------------------------------------------------------------------------------------- estimators
def ours(**kwargs: Any) -> Runner:
    def run(case: Case) -> Estimate:
        g = psychic.KramersMoyal(**kwargs).fit(case.traj).global_
        return Estimate(float(g.diffusion[0]), float(g.jump_rate[0]), float(g.jump_var[0]))

    return run


def kramersmoyal_pooled(km_module: Any, bins: int) -> Runner:
    powers = (0, 2, 4, 6)

    def run(case: Case) -> Estimate:
        # km returns (kmc, edges); kmc[i] = M^(powers[i]) / powers[i]!, per sample, kmc[0] = counts.
        kmc, _edges = km_module.km(case.x, bins=[bins], powers=list(powers))
        w = kmc[0]
        m = {p: math.factorial(p) * bin_average(w, kmc[i]) / case.dt for i, p in enumerate(powers) if p}
        return eq89(m[2], m[4], m[6])

    return run


def jumpdiff_helpers(jd: Any, bins: int) -> Runner:
    def run(case: Case) -> Estimate:
        # moments returns (edges, moments); moments[n, bin, lag], per sample, not divided by n!.
        _edges, mom = jd.moments(case.x, bins=np.array([bins]), power=6)
        jv = float(jd.jump_amplitude(mom)[0])  # sigma_b² (m²): dt-free ratio M6 / (5 M4)
        lam = float(jd.jump_rate(mom)[0]) / case.dt  # per sample -> per second
        m2 = bin_average(mom[0, :, 0], mom[2, :, 0]) / case.dt
        return Estimate(m2 - lam * jv, lam, jv)

    return run


def jumpdiff_pooled(jd: Any, bins: int) -> Runner:
    def run(case: Case) -> Estimate:
        _edges, mom = jd.moments(case.x, bins=np.array([bins]), power=6)
        w = mom[0, :, 0]
        m2, m4, m6 = (bin_average(w, mom[n, :, 0]) / case.dt for n in (2, 4, 6))
        return eq89(m2, m4, m6)

    return run


def measure(name: str, runner: Runner | None, case: Case, repeats: int, missing: str = "") -> Row:
    """Median wall time of ``repeats`` runs; warnings are counted, exceptions become the row's failure."""
    if runner is None:
        return Row(name, None, None, failure=missing)
    times: list[float] = []
    estimate: Estimate | None = None
    n_warn = 0
    try:
        for _ in range(repeats):
            with warnings.catch_warnings(record=True) as caught, np.errstate(all="ignore"):
                warnings.simplefilter("always")
                t0 = time.perf_counter()
                estimate = runner(case)
                times.append(time.perf_counter() - t0)
            n_warn = max(n_warn, len(caught))
    except Exception as exc:  # a peer failing on this input is a result, not a crash
        return Row(name, None, None, failure=f"{type(exc).__name__}: {exc}"[:70])
    note = f"{n_warn} warning(s) suppressed" if n_warn else ""
    return Row(name, statistics.median(times), estimate, note=note)


# ----------------------------------------------------------------------------------------- report
def rel_error(est: Estimate, truth: Estimate) -> tuple[float, float, float]:
    return tuple((getattr(est, p) - getattr(truth, p)) / getattr(truth, p) for p in PARAMS)  # type: ignore[return-value]


def fmt_pct(v: float) -> str:
    return f"{100 * v:+8.1f}%" if math.isfinite(v) else f"{'n/a':>9}"


def fmt_ratio(num: float | None, den: float | None) -> str:
    if num is None or den is None or not (math.isfinite(num) and math.isfinite(den)) or den == 0:
        return f"{'n/a':>7}"
    return f"{num / den:7.2f}"


def report(case: Case, rows: Sequence[Row]) -> None:
    t = case.truth
    print(f"\n== {case.name}: {case.x.size} samples, dt = {case.dt:g} s")
    print(
        f"   truth: sigma² = {t.diffusion:.3g} m²/s, lambda = {t.jump_rate:.3g} /s, "
        f"sigma_b² = {t.jump_var:.3g} m²"
    )
    errs = "".join(f"{'err ' + label:>13}" for label in LABELS)
    ratio_heads = "".join(f"{label:>9}" for label in LABELS)
    head = f"{'estimator':<34}{'time ms':>9} |{errs} |{'t/ours':>7} | |e|/|e_ours|:{ratio_heads}  note"
    print(head)
    print("-" * len(head))
    ref = rows[0]
    ref_err = rel_error(ref.estimate, t) if ref.estimate is not None else (math.nan,) * 3
    for r in rows:
        if r.estimate is None or r.seconds is None:
            print(f"{r.name:<34}{'—':>9} | FAILED: {r.failure}")
            continue
        err = rel_error(r.estimate, t)
        cells = "".join(f"{fmt_pct(e):>13}" for e in err)
        ratios = "".join(f"{fmt_ratio(abs(e), abs(e0)):>9}" for e, e0 in zip(err, ref_err, strict=True))
        t_ratio = fmt_ratio(r.seconds, ref.seconds)
        print(f"{r.name:<34}{1e3 * r.seconds:9.1f} |{cells} |{t_ratio} | {'':13}{ratios}  {r.note}".rstrip())


def make_case(name: str, *, duration: float, theta: float) -> Case:
    sim = psychic.simulate_operator("tour", rng=0, n_axes=1, duration=duration, theta=theta)
    traj = sim.trajectory
    steps = np.asarray(traj.dt, float)
    if np.ptp(steps) > 1e-9 * steps.mean():
        raise RuntimeError("the peers assume uniform sampling; this record is not uniformly sampled")
    p = sim.truth.params
    truth = Estimate(float(p.diffusion[0]), float(p.total_jump_rate[0]), float(p.jump_var[0]))
    return Case(name, traj, np.asarray(traj.x[:, 0], float), float(steps.mean()), truth)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="tiny run (200 s record, 1 repeat)")
    parser.add_argument("--duration", type=float, default=None, help="record length in s (default 5000)")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs per estimator (default 3)")
    parser.add_argument("--bins", type=int, default=5000, help="peers' bin count (their default: 5000)")
    args = parser.parse_args(argv)
    duration = args.duration if args.duration is not None else (200.0 if args.smoke else 5000.0)
    repeats = args.repeats if args.repeats is not None else (1 if args.smoke else 3)
    if repeats < 1 or duration <= 0 or args.bins < 1:
        parser.error("--repeats and --bins must be >= 1 and --duration > 0")

    km_mod = load_peer("kramersmoyal")
    jd_mod = load_peer("jumpdiff")
    km_missing = "kramersmoyal not installed (pip install kramersmoyal)"
    jd_missing = "jumpdiff not installed (pip install jumpdiff)"
    estimators: list[tuple[str, Runner | None, str]] = [
        ("ours KramersMoyal() [mixture]", ours(), ""),
        ('ours jump_method="moments"', ours(jump_method="moments"), ""),
        ("ours correction=False (raw 8–9)", ours(correction=False), ""),
        ("kramersmoyal.km (pooled)", kramersmoyal_pooled(km_mod, args.bins) if km_mod else None, km_missing),
        ("jumpdiff.moments + helpers", jumpdiff_helpers(jd_mod, args.bins) if jd_mod else None, jd_missing),
        ("jumpdiff.moments (pooled)", jumpdiff_pooled(jd_mod, args.bins) if jd_mod else None, jd_missing),
    ]
    versions = ", ".join(
        f"{name} {getattr(mod, '__version__', '?')}"
        for name, mod in (("psychic", psychic), ("kramersmoyal", km_mod), ("jumpdiff", jd_mod))
        if mod is not None
    )
    print(f"Kramers–Moyal benchmark ({versions}); time = median of {repeats} run(s)")
    print("err = (estimate - truth) / truth; ratios are relative to the first row (ours, default)")
    for name, theta in (("tour, theta = 1.0/s", 1.0), ("tour, theta = 2.5/s (default, fast reaching)", 2.5)):
        case = make_case(name, duration=duration, theta=theta)
        report(case, [measure(label, run, case, repeats, missing) for label, run, missing in estimators])


if __name__ == "__main__":
    main()
