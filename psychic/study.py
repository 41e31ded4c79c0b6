"""The retrospective study (paper §IV, Tables I–III): six strategies, offline and online, on a cohort.

A strategy is an operator model (``"NLL"`` or ``"SINDy"``) conditioned on a goal strategy
(``"NN"``, ``"det"`` or ``"disc"``, :class:`psychic.GoalTracker`). Per trajectory and strategy
the score is the RSS (m², summed over steps and axes) of one-step MAP predictions of the hand:

- **offline**: the goal track from the whole record; the SINDy model fitted to the whole record
  conditioned on that track (:class:`psychic.SindyOperator`), the NLL model by EM over the known
  goals (:class:`psychic.NLLOperator`, the goal track selecting the goal it predicts toward);
  predictions in sample.
- **online**: :class:`psychic.OnlineInference` streams the record; the prediction made at sample
  ``i`` (from the model and goal after sample ``i``) is scored against sample ``i + 1``. The
  SINDy coefficients equal a refit on each prefix; the NLL baseline is refitted every
  ``nll_refit_every`` samples, warm-started (the paper refitted at every sample).

Goal-inference metrics (:func:`psychic.goal_metrics`) of each goal strategy and of the Bayesian
goal posterior (:class:`psychic.BayesianGoalPosterior`) against the simulated intent, and for
goal-disc the discovery of an unlisted goal: on every two-goal record the place goal is removed
from the known set and the discovered goals are compared with it.

Tables: I — geometric means of the RSS with 95 % confidence intervals per strategy, task and
mode; II — the eq-13 xi fitted by SINDy (:func:`psychic.fit_goal_dynamics`) to the intended
goal track, with the goal track's one-step RSS under equal and fitted xi; III — two-way ANOVA
(model × goal strategy, log RSS) and Tukey HSD over the six strategies, per mode.

Per-trajectory work is independent and runs through :func:`psychic.map_records` (joblib's loky
processes); with ``scheduler="tcp://host:8786"`` the same run executes on a Dask cluster. Every
estimator is built inside the worker.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from functools import partial
from typing import Any

import numpy as np

from ._validation import as_int, check_rng
from .exceptions import ValidationError
from .operator_params import draw_cohort_operator
from .parallel import map_records
from .study_record import MODELS, STRATEGIES, StudyConfig, evaluate_record
from .study_result import StudyResult
from .synthetic import Simulated, simulate_operator
from .trajectory import Trajectory

__all__ = ["MODELS", "STRATEGIES", "StudyConfig", "StudyResult", "make_cohort", "run_study"]


# ----------------------------------------------------------------------------- cohort
def make_cohort(
    n_trajectories: int = 600,
    *,
    n_operators: int = 25,
    single_fraction: float = 0.6,
    rng: Any = 0,
) -> list[Simulated]:
    """A synthetic cohort shaped like the paper's: operators with individual parameters.

    ``n_operators`` operators each draw a drift rate theta (lognormal, median 2 /s), diffusion
    sigma (median 0.02 m/√s), per-axis jump rate (median 0.3 /s) and size (median 3 cm),
    hesitation rate, reach-onset time and dwell; ``single_fraction`` of the trajectories are
    single-goal reaches and the rest two-goal pick-and-place (360 and 240 of 600, as the paper),
    dealt round-robin over the operators; XYZ at 20 Hz. Deterministic for a given ``rng``.
    """
    n = as_int("n_trajectories", n_trajectories, minimum=2)
    k = as_int("n_operators", n_operators, minimum=1)
    if not 0.0 <= float(single_fraction) <= 1.0:
        raise ValidationError(f"single_fraction: expected a fraction in [0, 1], got {single_fraction!r}")
    gen = check_rng(rng)
    ops = [draw_cohort_operator(gen) for _ in range(k)]
    n_single = round(n * float(single_fraction))
    tasks = list(np.array(["single-goal"] * n_single + ["two-goal"] * (n - n_single))[gen.permutation(n)])
    seeds = gen.integers(0, 2**63 - 1, size=n)
    out = []
    for i, (task, seed) in enumerate(zip(tasks, seeds, strict=True)):
        op = i % k
        sim = simulate_operator(task, rng=int(seed), name=f"op{op:02d}-{task}-{i:04d}", **ops[op])
        traj = sim.trajectory
        meta = {**traj.meta, "operator": op, "task": task}
        traj = Trajectory(traj.t, traj.x, goals=traj.goals, name=traj.name, meta=meta, axes=traj.axes)
        out.append(Simulated(traj, sim.truth))
    return out


# --------------------------------------------------------------------------- driver
def _items(trajectories: Any) -> list[Simulated]:
    if isinstance(trajectories, (str, bytes, Simulated)) or not isinstance(trajectories, Iterable):
        raise ValidationError(
            f"trajectories: expected a sequence of Simulated records (make_cohort(n)), got "
            f"{type(trajectories).__name__}"
        )
    items = list(trajectories)
    if len(items) < 2:
        raise ValidationError(f"trajectories: a study needs at least 2 records, got {len(items)}")
    for i, item in enumerate(items):
        if not isinstance(item, Simulated):
            raise ValidationError(
                f"trajectories: item {i} is a {type(item).__name__}; the study scores goal inference "
                "against the simulated intent, so it takes Simulated records (make_cohort)"
            )
        if item.trajectory.goals is None:
            raise ValidationError(f"trajectories: item {i} ({item.trajectory.name!r}) has no known goals")
    return items


def run_study(
    trajectories: Any,
    *,
    online: bool = True,
    n_jobs: int = 1,
    scheduler: str | None = None,
    nll_refit_every: int = 10,
    table2_records: int = 60,
    progress: bool = False,
) -> StudyResult:
    """Run the six strategies offline (and online) on ``trajectories``; the paper's tables.

    Parameters
    ----------
    trajectories : sequence of Simulated
        Records with their simulated intent (:func:`make_cohort`).
    online : bool
        Also stream every record through :class:`psychic.OnlineInference`.
    n_jobs : int
        joblib workers (processes); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler (``"tcp://host:8786"``): run on that cluster instead.
    nll_refit_every : int
        Online NLL refit period in samples (warm-started refits).
    table2_records : int
        Records for the Table II fit of xi (the first ones): even positions train, odd ones are scored.
    progress : bool
        Show a progress bar on stderr.
    """
    import pandas as pd

    from ._stats import tukey_hsd, two_way_anova
    from .goal_dynamics import fit_goal_dynamics
    from .goals import DEFAULT_XI, GoalTracker

    items = _items(trajectories)
    n_jobs = as_int("n_jobs", n_jobs, minimum=1)
    table2_records = as_int("table2_records", table2_records, minimum=2)
    if scheduler is not None and not isinstance(scheduler, str):
        raise ValidationError(f"scheduler: expected an address like 'tcp://host:8786', got {scheduler!r}")
    cfg = StudyConfig(
        online=bool(online), nll_refit_every=as_int("nll_refit_every", nll_refit_every, minimum=1)
    )
    start = time.perf_counter()
    results = map_records(
        partial(evaluate_record, cfg=cfg),
        items,
        n_jobs=n_jobs,
        scheduler=scheduler,
        progress=progress,
        desc="study",
    )
    scores = pd.DataFrame([r for res in results for r in res["rows"]])
    goal_scores = pd.DataFrame([r for res in results for r in res["goals"]])
    disc = [res["discovery"] for res in results if res["discovery"] is not None]
    calibration = _calibration([res["calibration"] for res in results])
    ok = scores[scores["error"] == ""]

    table1 = _table1(ok)
    anova, tukey = {}, {}
    for mode, part in ok.groupby("mode", sort=False):
        anova[mode] = two_way_anova(part, "rss", "model", "goal")
        tukey[mode] = tukey_hsd(part, "rss", "strategy")

    # Table II: xi by SINDy on the intended goal track (train on the first half, score the rest).
    sub = items[: max(2, min(int(table2_records), len(items)))]
    pairs = [(it.trajectory, it.truth.goal) for it in sub]
    fit = fit_goal_dynamics(pairs[0::2], pairs[1::2])
    held_out = sub[1::2]

    def det_accuracy(xi: Any) -> float:
        return float(np.mean([GoalTracker("det", xi=xi).fit(it.trajectory).accuracy(it.truth.goal_index)
                              for it in held_out]))  # fmt: skip

    table2 = pd.DataFrame(
        [
            {
                "xi": "equal",
                **_xi_cols(DEFAULT_XI),
                "goal_rss": fit.rss_equal,
                "steps": fit.n_steps,
                "det_accuracy": det_accuracy(DEFAULT_XI),
            },
            {
                "xi": "SINDy",
                **_xi_cols(fit.xi_used),
                "goal_rss": fit.rss_fitted,
                "steps": fit.n_steps,
                "det_accuracy": det_accuracy(fit.xi_used),
            },
        ]
    )
    goal_table = (
        goal_scores.groupby(["mode", "strategy"], sort=False)
        .agg(
            accuracy=("accuracy", "mean"),
            latency_s=("latency", "mean"),
            missed=("missed", "sum"),
            switches=("switches", "mean"),
            false_switches=("false_switches", "mean"),
        )
        .reset_index()
    )
    discovery = None
    if disc:
        d = pd.DataFrame(disc)
        found = d[d["found"]]
        discovery = pd.DataFrame(
            [
                {
                    "records": len(d),
                    "found_rate": float(d["found"].mean()),
                    "median_distance_m": float(found["distance"].median()) if len(found) else np.nan,
                    "spurious_per_record": float(d["spurious"].mean()),
                }
            ]
        )
    wall = time.perf_counter() - start
    timing = pd.DataFrame([res["timing"] for res in results]).sum().to_dict()
    config = {
        "n_trajectories": len(items),
        "online": cfg.online,
        "n_jobs": n_jobs,
        "scheduler": scheduler,
        "nll_refit_every": cfg.nll_refit_every,
        "cpu_seconds": timing,
    }
    return StudyResult(
        scores, goal_scores, table1, table2, anova, tukey, goal_table, discovery, wall, config, calibration
    )


def _calibration(records: list[dict[str, Any]]) -> Any:
    """Reliability of goal-det's goal probabilities per mode (and of the offline Bayesian
    posterior's, beside them) and records (two-goal, all): ECE over every goal's probability and
    over the top goal's, and the 10-bin table of the first."""
    import pandas as pd

    from .goal_calibration import reliability

    rows = []
    for mode in ("offline", "online", "Bayes offline"):
        for which in ("two-goal", "all"):
            part = [r for r in records if mode in r["probs"] and (which == "all" or r["task"] == which)]
            if not part:
                continue
            probs = np.concatenate([r["probs"][mode] for r in part])
            truth = np.concatenate([r["truth"] for r in part])
            table = reliability(probs, truth)
            top = reliability(probs, truth, kind="top")
            for lo, hi, n, mean, freq in zip(
                table.lower, table.upper, table.count, table.mean, table.frequency, strict=True
            ):
                rows.append({"mode": mode, "records": which, "ece": table.ece, "ece_top": top.ece,
                             "bin": f"[{lo:.1f}, {hi:.1f}]", "count": int(n), "mean_probability": mean,
                             "frequency_right": freq})  # fmt: skip
    return pd.DataFrame(rows)


def _xi_cols(xi: Any) -> dict[str, float]:
    return {f"xi{i + 1}": float(v) for i, v in enumerate(xi)}


def _table1(ok: Any) -> Any:
    """Strategies as rows, (mode, task) as columns of ``geomean [lo, hi]`` (with n)."""
    import pandas as pd

    from ._stats import geometric_summary

    summ = geometric_summary(ok, "rss", ["mode", "task", "strategy"])
    cols = zip(summ["geomean"], summ["ci_low"], summ["ci_high"], strict=True)
    summ["cell"] = [f"{g:.4g} [{lo:.4g}, {hi:.4g}]" for g, lo, hi in cols]
    wide = summ.pivot_table(index="strategy", columns=["mode", "task"], values="cell", aggfunc="first")
    wide = wide.reindex([s for s in STRATEGIES if s in wide.index])
    wide.columns = [f"{mode} {task}" for mode, task in wide.columns]
    return pd.DataFrame(wide).reset_index()
