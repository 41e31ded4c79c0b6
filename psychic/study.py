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

Per-trajectory work is independent and runs through joblib (loky processes); with
``scheduler="tcp://host:8786"`` the same run executes on a Dask cluster (DESIGN §7). Every
estimator is built inside the worker.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import as_int, check_rng
from .exceptions import PsychicError, ValidationError
from .synthetic import Simulated, simulate_operator
from .trajectory import Trajectory

__all__ = ["MODELS", "STRATEGIES", "StudyResult", "make_cohort", "run_study"]

MODELS = ("NLL", "SINDy")
GOAL_STRATEGIES = ("NN", "det", "disc")
STRATEGIES = tuple(f"{m}/{g}" for m in MODELS for g in GOAL_STRATEGIES)
_MODE_OF = {"NN": "nn", "det": "det", "disc": "disc"}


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
    ops = [
        {
            "theta": float(2.0 * np.exp(0.25 * gen.normal())),
            "diffusion": float(0.02 * np.exp(0.25 * gen.normal())) ** 2,
            "jump_rate": float(0.3 * np.exp(0.35 * gen.normal())),
            "jump_var": float(0.03 * np.exp(0.25 * gen.normal())) ** 2,
            "hesitation_rate": float(gen.uniform(0.1, 0.3)),
            "onset_s": float(gen.uniform(0.15, 0.3)),
            "dwell_s": float(gen.uniform(0.8, 1.5)),
        }
        for _ in range(k)
    ]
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


# ------------------------------------------------------------------------- per record
@dataclass(frozen=True)
class _Config:
    online: bool = True
    nll_refit_every: int = 10
    hold: float = 0.25
    match_radius: float = 0.05


def _rss(pred: np.ndarray, actual: np.ndarray) -> float:
    err = pred - actual
    if not np.all(np.isfinite(err)):
        raise PsychicError("prediction: non-finite values")
    return float(np.sum(err**2))


def _evaluate(item: Simulated, cfg: _Config) -> dict[str, Any]:
    """Every strategy and mode on one record: RSS rows, goal-metric rows, discovery, timings."""
    from .goal_metrics import BayesianGoalPosterior, discovery_distance, goal_metrics
    from .goals import GoalTracker
    from .jumps import JumpDetector
    from .nll import NLLOperator
    from .online import OnlineInference
    from .sindy import SindyOperator

    traj, truth = item.trajectory, item.truth
    name, task = traj.name, traj.meta.get("task", "")
    x, dt, goals = traj.x, traj.dt, traj.goals
    rows: list[dict[str, Any]] = []
    goal_rows: list[dict[str, Any]] = []
    timing: dict[str, float] = {}

    def add(model: str, goal: str, mode: str, fn: Any) -> None:
        try:
            rows.append(_row(name, task, model, goal, mode, rss=fn(), error=""))
        except PsychicError as exc:  # recorded, excluded from the tables, counted in the report
            rows.append(_row(name, task, model, goal, mode, rss=np.nan, error=f"{type(exc).__name__}: {exc}"))

    def score_goals(strategy: str, mode: str, index: np.ndarray) -> None:
        m = goal_metrics(traj.t, index, truth.goal_index, hold=cfg.hold)
        goal_rows.append(
            {
                "trajectory": name,
                "task": task,
                "strategy": strategy,
                "mode": mode,
                "accuracy": m.accuracy,
                "latency": m.mean_latency,
                "missed": m.n_missed,
                "switches": m.n_switches,
                "false_switches": m.false_switches,
            }
        )

    # Offline: one jump detection, three goal tracks, one NLL fit, three SINDy fits.
    t0 = time.perf_counter()
    det = JumpDetector().fit(traj)
    size = det.jump_size_
    tracks = {}
    for g in GOAL_STRATEGIES:
        gt = GoalTracker(_MODE_OF[g], jumps=det.jumps_, jump_size=size, match_radius=cfg.match_radius)
        gt.fit(traj)
        tracks[g] = gt.goal_
        score_goals(g, "offline", gt.goal_index_)
    bayes = BayesianGoalPosterior().fit(traj)
    score_goals("Bayes", "offline", bayes.goal_index_)
    nll = None
    try:
        nll = NLLOperator().fit(traj.with_goals(goals))
    except PsychicError as exc:
        nll_error = exc
    for g in GOAL_STRATEGIES:
        track = tracks[g]

        def nll_rss(track: np.ndarray = track) -> float:
            if nll is None:
                raise nll_error
            return _rss(nll.predict(x[:-1], track[:-1], dt), x[1:])

        def sindy_rss(track: np.ndarray = track) -> float:
            model = SindyOperator().fit(traj, track)
            return _rss(model.predict(x[:-1], track[:-1], dt), x[1:])

        add("NLL", g, "offline", nll_rss)
        add("SINDy", g, "offline", sindy_rss)
    timing["offline"] = time.perf_counter() - t0

    # Discovery: the place goal of a two-goal record left out of the known set.
    discovery = None
    seq = truth.goal_sequence
    if task == "two-goal" and len(seq) == 2:
        hidden = goals[seq[1]]
        partial = Trajectory(traj.t, x, goals=np.delete(goals, seq[1], axis=0))
        gt = GoalTracker("disc", jumps=det.jumps_, jump_size=size, match_radius=cfg.match_radius).fit(partial)
        dd = discovery_distance(gt.discovered_, hidden[None], radius=cfg.match_radius)
        discovery = {
            "trajectory": name,
            "found": bool(dd.found[0]),
            "distance": float(dd.to_discovered[0]) if gt.discovered_.shape[0] else np.nan,
            "spurious": int(dd.n_spurious),
        }

    # Online: each strategy streamed; predictions are prequential.
    if cfg.online:
        t0 = time.perf_counter()
        nominal = float(np.median(dt))
        for g in GOAL_STRATEGIES:
            for model in MODELS:

                def stream(model: str = model, g: str = g) -> float:
                    oi = OnlineInference(
                        nominal,
                        goals,
                        _MODE_OF[g],
                        model=model.lower(),
                        match_radius=cfg.match_radius,
                        nll_refit_every=cfg.nll_refit_every,
                    )
                    beliefs = oi.run(traj)
                    if model == "SINDy":
                        score_goals(g, "online", np.array([b.goal_index for b in beliefs]))
                    pred = np.array([b.prediction for b in beliefs[:-1]])
                    return _rss(pred, x[1:])

                add(model, g, "online", stream)
        timing["online"] = time.perf_counter() - t0
    return {"rows": rows, "goals": goal_rows, "discovery": discovery, "timing": timing}


def _row(name: str, task: str, model: str, goal: str, mode: str, *, rss: float, error: str) -> dict[str, Any]:
    return {
        "trajectory": name,
        "task": task,
        "model": model,
        "goal": goal,
        "strategy": f"{model}/{goal}",
        "mode": mode,
        "rss": rss,
        "error": error,
    }


# ----------------------------------------------------------------------------- result
@dataclass
class StudyResult:
    """Tables of a study run (pandas DataFrames) and the per-record scores they come from.

    ``scores`` one row per (trajectory, strategy, mode) with ``rss`` (NaN and ``error`` for a
    failed fit, excluded from the tables); ``goal_scores`` one row per (trajectory, goal
    strategy, mode); ``table1`` geometric means with 95 % CIs; ``table2`` the eq-13 xi (equal and
    SINDy-fitted) and the goal-track RSS; ``anova`` and ``tukey`` dicts by mode (Table III);
    ``goal_table`` goal-inference metrics; ``discovery`` goal-disc discovery of an unlisted goal;
    ``wall_time`` seconds; ``config``.
    """

    scores: Any
    goal_scores: Any
    table1: Any
    table2: Any
    anova: dict[str, Any]
    tukey: dict[str, Any]
    goal_table: Any
    discovery: Any
    wall_time: float
    config: dict[str, Any] = field(default_factory=dict)

    def to_markdown(self) -> str:
        """All tables as one Markdown document."""
        from ._stats import to_markdown

        n_traj = self.scores["trajectory"].nunique()
        failed = self.scores[self.scores["error"] != ""]
        parts = [
            "# Retrospective study",
            "",
            f"{n_traj} trajectories, strategies {', '.join(STRATEGIES)}; modes "
            f"{', '.join(sorted(self.scores['mode'].unique()))}. Wall time {self.wall_time:.1f} s.",
            f"Failed fits (excluded): {len(failed)}.",
            "",
            "## Table I: one-step prediction RSS (m²), geometric mean [95 % CI]",
            "",
            to_markdown(self.table1),
            "",
            "## Table II: goal dynamics (eq 13) — xi, the intended goal's one-step RSS from the dynamic goal "
            "(m², held-out records) and goal-det accuracy with those xi",
            "",
            to_markdown(self.table2),
        ]
        for mode in self.anova:
            parts += [
                "",
                f"## Table III ({mode}): two-way ANOVA of log RSS (model × goal strategy)",
                "",
                to_markdown(self.anova[mode]),
                "",
                f"### Tukey HSD over the six strategies ({mode}, log RSS; ratio = exp(meandiff))",
                "",
                to_markdown(self.tukey[mode]),
            ]
        parts += ["", "## Goal inference against the simulated intent", "", to_markdown(self.goal_table)]
        if self.discovery is not None and len(self.discovery):
            parts += ["", "## goal-disc: discovery of an unlisted place goal", ""]
            parts.append(to_markdown(self.discovery))
        return "\n".join(parts) + "\n"

    def save(self, out_dir: str | os.PathLike[str]) -> Path:
        """Write ``study.md`` and one CSV per table into ``out_dir``; returns the directory."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "study.md").write_text(self.to_markdown())
        self.scores.to_csv(out / "scores.csv", index=False)
        self.goal_scores.to_csv(out / "goal_scores.csv", index=False)
        self.table1.to_csv(out / "table1.csv", index=False)
        self.table2.to_csv(out / "table2.csv", index=False)
        for mode in self.anova:
            self.anova[mode].to_csv(out / f"table3_anova_{mode}.csv")
            self.tukey[mode].to_csv(out / f"table3_tukey_{mode}.csv", index=False)
        self.goal_table.to_csv(out / "goal_metrics.csv", index=False)
        if self.discovery is not None:
            self.discovery.to_csv(out / "discovery.csv", index=False)
        return out


# --------------------------------------------------------------------------- driver
def _items(trajectories: Any) -> list[Simulated]:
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


def _map(items: list[Simulated], cfg: _Config, n_jobs: int, scheduler: str | None, progress: bool) -> list:
    from joblib import Parallel, delayed, parallel_config
    from tqdm.auto import tqdm

    tasks = (delayed(_evaluate)(item, cfg) for item in items)
    bar = tqdm(total=len(items), desc="study", unit="traj", disable=not progress, file=sys.stderr)
    out = []
    try:
        if scheduler is not None:
            try:
                from dask.distributed import Client
            except ImportError:  # pragma: no cover - dask is in the test and distributed extras
                raise ValidationError(
                    "scheduler: running on a Dask cluster needs dask.distributed "
                    "(pip install 'psychic-teleop[distributed]')"
                ) from None

            try:
                client = Client(scheduler)
            except OSError as exc:
                raise ValidationError(
                    f"scheduler: cannot reach the Dask scheduler at {scheduler!r} ({exc})"
                ) from None
            with client, parallel_config(backend="dask", wait_for_workers_timeout=60):
                for res in Parallel(return_as="generator")(tasks):
                    out.append(res)
                    bar.update()
        else:
            for res in Parallel(n_jobs=n_jobs, return_as="generator", batch_size=1)(tasks):
                out.append(res)
                bar.update()
    finally:
        bar.close()
    return out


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
    cfg = _Config(online=bool(online), nll_refit_every=as_int("nll_refit_every", nll_refit_every, minimum=1))
    start = time.perf_counter()
    results = _map(items, cfg, n_jobs, scheduler, progress)
    scores = pd.DataFrame([r for res in results for r in res["rows"]])
    goal_scores = pd.DataFrame([r for res in results for r in res["goals"]])
    disc = [res["discovery"] for res in results if res["discovery"] is not None]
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
    return StudyResult(scores, goal_scores, table1, table2, anova, tukey, goal_table, discovery, wall, config)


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
