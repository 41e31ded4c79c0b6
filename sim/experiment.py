"""Assistance experiments: every controller on the same seeded episodes of every scenario.

Episode ``i`` of a scenario has one seed, shared by every controller, so the controllers meet
the same operator (parameters, noise, jumps, change of mind) and the comparison is paired.
Episodes run through :func:`psychic.map_records` (joblib processes, or a Dask cluster with a
scheduler address); each worker builds its own scene, controller and solver.

Tables (:meth:`ExperimentResult.summary`, :meth:`ExperimentResult.paired`):

- per controller and scenario, the success rate and the geometric mean with a 95 % t interval
  (on the log scale) of time to goal (a failed episode counts at its end: censored, so failures
  are penalised), path length, jerk and yield time after a change of mind (episodes that
  yielded), and the arithmetic mean with a 95 % t interval of disagreement and assistance
  (zero for direct teleoperation, where a geometric mean is undefined);
- paired against direct teleoperation (same seeds): the ratio of geometric means
  ``exp(mean(log x_c - log x_direct))`` with its 95 % interval, the paired t-test's p and the
  Wilcoxon signed-rank p; for disagreement, the paired difference against policy blending.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from psychic._stats import geometric_summary, mean_summary, to_markdown
from psychic._validation import as_int
from psychic.exceptions import ValidationError

from .controllers import CONTROLLER_NAMES
from .scenes import SCENE_NAMES

__all__ = ["ExperimentResult", "episode_seed", "run_experiment"]

GEOMETRIC = ("time_to_goal", "path_length", "jerk", "yield_time")
ARITHMETIC = ("disagreement", "assistance", "goal_accuracy")


def episode_seed(seed: int, scenario: str, episode: int) -> int:
    """The seed of episode ``episode`` of ``scenario`` (shared by every controller)."""
    ss = np.random.SeedSequence([int(seed), SCENE_NAMES.index(scenario), int(episode)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def _run_one(
    task: tuple[str, str, int, int], *, record_dir: str | None, operator_kind: str
) -> dict[str, Any]:
    """One episode (a picklable, module-level function for the workers)."""
    from .episode import run_episode
    from .operator import SimulatedOperator
    from .scenes import make_scene

    scenario, controller, episode, seed = task
    scene = make_scene(scenario)
    ep = run_episode(scene, SimulatedOperator(operator_kind), controller, seed=seed)
    m = ep.metrics
    row = {"scenario": scenario, "controller": controller, "episode": episode, "seed": seed}
    row.update({k: v for k, v in m.to_dict().items() if k not in ("target_times", "fallbacks")})
    for kind in ("shifted", "operator", "brake"):
        row[f"fallback_{kind}"] = int(m.fallbacks.get(kind, 0))
    row["wall_time"] = ep.wall_time
    row["recording"] = ""
    if record_dir is not None:
        from .recording import write_recording

        row["recording"] = str(write_recording(ep, Path(record_dir) / f"{ep.name}.rrd"))
    return row


@dataclass(frozen=True, eq=False)
class ExperimentResult:
    """Per-episode rows (``episodes``, a pandas DataFrame) and the run's settings."""

    episodes: Any
    controllers: tuple[str, ...]
    scenarios: tuple[str, ...]
    n_episodes: int
    seed: int
    wall_time: float

    def _data(self) -> Any:
        df = self.episodes.copy()
        # A failed episode counts at its end (censored): failures are penalised, not dropped.
        df["time_to_goal"] = df["time_to_goal"].where(df["success"], df["duration"])
        return df

    def summary(self) -> Any:
        """One row per (scenario, controller): success rate, geometric and arithmetic means with CIs."""
        import pandas as pd

        df = self._data()
        keys = ["scenario", "controller"]
        out = (
            df.groupby(keys, sort=False).agg(n=("episode", "size"), success=("success", "mean")).reset_index()
        )
        for metric in GEOMETRIC + ARITHMETIC:
            sub = df[np.isfinite(df[metric].astype(float))]
            if metric in GEOMETRIC:
                sub = sub[sub[metric] > 0]
            parts = []
            for (sc, ct), g in sub.groupby(keys, sort=False):
                if len(g) < 2:
                    continue
                summ = geometric_summary if metric in GEOMETRIC else mean_summary
                r = summ(g, metric, [], level=0.95)
                centre = "geomean" if metric in GEOMETRIC else "mean"
                lo, hi = float(r["ci_low"].iloc[0]), float(r["ci_high"].iloc[0])
                row = {"scenario": sc, "controller": ct, metric: float(r[centre].iloc[0])}
                parts.append({**row, f"{metric}_lo": lo, f"{metric}_hi": hi})
            if parts:
                out = out.merge(pd.DataFrame(parts), on=keys, how="left")
        order = {c: i for i, c in enumerate(self.controllers)}
        sorder = {s: i for i, s in enumerate(self.scenarios)}
        return out.sort_values(
            keys, key=lambda c: c.map(sorder if c.name == "scenario" else order)
        ).reset_index(drop=True)

    def paired(self, reference: str = "direct") -> Any:
        """Paired comparisons against ``reference`` (same seeds); see the module docstring."""
        import pandas as pd
        from scipy import stats

        df = self._data()
        rows = []
        for scenario in self.scenarios:
            base = df[(df.scenario == scenario) & (df.controller == reference)].set_index("episode")
            for controller in self.controllers:
                if controller == reference:
                    continue
                other = df[(df.scenario == scenario) & (df.controller == controller)].set_index("episode")
                for metric in GEOMETRIC:
                    a, b = other[metric].astype(float), base[metric].astype(float)
                    ok = a.index.intersection(b.index)
                    a, b = a[ok], b[ok]
                    keep = (
                        np.isfinite(a.to_numpy())
                        & np.isfinite(b.to_numpy())
                        & (a.to_numpy() > 0)
                        & (b.to_numpy() > 0)
                    )
                    d = np.log(a.to_numpy()[keep]) - np.log(b.to_numpy()[keep])
                    if d.size < 3 or np.ptp(d) == 0:
                        continue
                    t_res = stats.ttest_1samp(d, 0.0)
                    half = stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size)
                    m = d.mean()
                    rows.append(
                        {
                            "scenario": scenario,
                            "controller": controller,
                            "versus": reference,
                            "metric": metric,
                            "n": int(d.size),
                            "ratio": math.exp(m),
                            "ci_low": math.exp(m - half),
                            "ci_high": math.exp(m + half),
                            "p_t": float(t_res.pvalue),
                            "p_wilcoxon": float(stats.wilcoxon(d).pvalue),
                        }
                    )
        return pd.DataFrame(rows)

    def disagreement_vs(self, reference: str = "blend") -> Any:
        """Paired difference of disagreement (m/s²) of each controller against ``reference``."""
        import pandas as pd
        from scipy import stats

        df = self._data()
        rows = []
        if reference not in self.controllers:
            return pd.DataFrame(rows)
        for scenario in self.scenarios:
            base = df[(df.scenario == scenario) & (df.controller == reference)].set_index("episode")[
                "disagreement"
            ]
            for controller in self.controllers:
                if controller in (reference, "direct"):
                    continue
                other = df[(df.scenario == scenario) & (df.controller == controller)].set_index("episode")
                d = (other["disagreement"] - base).dropna().to_numpy(dtype=float)
                if d.size < 3 or np.ptp(d) == 0:
                    continue
                half = stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size)
                m = d.mean()
                rows.append(
                    {
                        "scenario": scenario,
                        "controller": controller,
                        "versus": reference,
                        "n": int(d.size),
                        "difference": m,
                        "ci_low": m - half,
                        "ci_high": m + half,
                        "p_t": float(stats.ttest_1samp(d, 0.0).pvalue),
                    }
                )
        return pd.DataFrame(rows)

    def to_markdown(self) -> str:
        """The summary and the paired tables as Markdown."""
        parts = [
            f"## Assistance experiment: {self.n_episodes} episodes per scenario and controller "
            f"(seed {self.seed}, {self.wall_time:.0f} s)",
            "",
            "Geometric means [95 % CI] (time to goal s, failures counted at the episode's end; path m; "
            "jerk m/s³; yield s); arithmetic means [95 % CI] (disagreement m/s², assistance alpha).",
            "",
            to_markdown(_compact(self.summary())),
        ]
        paired = self.paired()
        if len(paired):
            parts += ["", "### Paired against direct teleoperation (ratio of geometric means)", "",
                      to_markdown(paired)]  # fmt: skip
        dis = self.disagreement_vs()
        if len(dis):
            parts += [
                "",
                "### Disagreement against policy blending (paired difference, m/s²)",
                "",
                to_markdown(dis),
            ]
        return "\n".join(parts)

    def save(self, out: str | Path) -> Path:
        """Write episodes.csv, summary.csv, paired.csv, experiment.md and the figures to ``out``."""
        from .experiment_plots import plot_metrics

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        self.episodes.to_csv(out / "episodes.csv", index=False)
        self.summary().to_csv(out / "summary.csv", index=False)
        self.paired().to_csv(out / "paired.csv", index=False)
        self.disagreement_vs().to_csv(out / "disagreement_vs_blend.csv", index=False)
        (out / "experiment.md").write_text(self.to_markdown() + "\n")
        plot_metrics(self._data(), self.controllers, self.scenarios, out)
        return out


def _compact(summary: Any) -> Any:
    """Summary with ``value [lo, hi]`` cells."""
    import pandas as pd

    out = summary[["scenario", "controller", "n"]].copy()
    out["success"] = summary["success"].map(lambda v: f"{v:.0%}")
    for metric in GEOMETRIC + ARITHMETIC:
        if metric not in summary:
            continue
        lo, hi = summary[f"{metric}_lo"], summary[f"{metric}_hi"]
        out[metric] = [
            "" if pd.isna(v) else f"{v:.3g} [{a:.3g}, {b:.3g}]"
            for v, a, b in zip(summary[metric], lo, hi, strict=True)
        ]
    return out


def run_experiment(
    controllers: tuple[str, ...] | list[str] = CONTROLLER_NAMES,
    scenarios: tuple[str, ...] | list[str] = SCENE_NAMES,
    *,
    n_episodes: int = 50,
    seed: int = 0,
    n_jobs: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
    record_dir: str | Path | None = None,
    operator_kind: str = "jdd",
) -> ExperimentResult:
    """Run every controller on ``n_episodes`` seeded episodes of every scenario (module docstring)."""
    import pandas as pd

    from psychic import map_records

    controllers = tuple(controllers)
    scenarios = tuple(scenarios)
    for c in controllers:
        if c not in CONTROLLER_NAMES:
            raise ValidationError(f"controllers: {c!r} is not one of {CONTROLLER_NAMES}")
    for s in scenarios:
        if s not in SCENE_NAMES:
            raise ValidationError(f"scenarios: {s!r} is not one of {SCENE_NAMES}")
    if not controllers or not scenarios:
        raise ValidationError("controllers, scenarios: need at least one of each")
    n = as_int("n_episodes", n_episodes, minimum=2)
    seed = as_int("seed", seed, minimum=0)
    tasks = [(s, c, i, episode_seed(seed, s, i)) for s in scenarios for i in range(n) for c in controllers]
    fn = partial(
        _run_one, record_dir=None if record_dir is None else str(record_dir), operator_kind=operator_kind
    )
    start = time.perf_counter()
    rows = map_records(fn, tasks, n_jobs=n_jobs, scheduler=scheduler, progress=progress, desc="episodes")
    return ExperimentResult(pd.DataFrame(rows), controllers, scenarios, n, seed, time.perf_counter() - start)
