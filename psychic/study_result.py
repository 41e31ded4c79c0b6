"""The result of a retrospective study: its tables (pandas) and the per-record scores behind them."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .study_record import STRATEGIES

__all__ = ["StudyResult"]


@dataclass
class StudyResult:
    """Tables of a study run (pandas DataFrames) and the per-record scores they come from.

    ``scores`` one row per (trajectory, strategy, mode) with ``rss`` (NaN and ``error`` for a
    failed fit, excluded from the tables); ``goal_scores`` one row per (trajectory, goal
    strategy, mode); ``table1`` geometric means with 95 % CIs; ``table2`` the eq-13 xi (equal and
    SINDy-fitted) and the goal-track RSS; ``anova`` and ``tukey`` dicts by mode (Table III);
    ``goal_table`` goal-inference metrics; ``discovery`` goal-disc discovery of an unlisted goal;
    ``wall_time`` seconds; ``config``; ``calibration`` the reliability of goal-det's goal
    probabilities (``Belief.goal_probs``, ``GoalTracker.goal_probs_``) per mode and records: the
    expected calibration error over every goal's probability (``ece``) and over the top goal's
    (``ece_top``), and the 10-bin reliability table.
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
    calibration: Any = None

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
        if self.calibration is not None and len(self.calibration):
            parts += ["", "## Calibration of the goal probabilities (reliability, 10 bins)", ""]
            parts += ["goal-det's (offline, online) beside the Bayesian posterior's (beta 20/m).", ""]
            for (mode, which), part in self.calibration.groupby(["mode", "records"], sort=False):
                ece, top = part["ece"].iloc[0], part["ece_top"].iloc[0]
                head = f"{mode}, {which} records: ECE {ece:.3f} (top goal {top:.3f})"
                cols = ["bin", "count", "mean_probability", "frequency_right"]
                parts += [head, "", to_markdown(part[cols].reset_index(drop=True)), ""]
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
        if self.calibration is not None:
            self.calibration.to_csv(out / "calibration.csv", index=False)
        return out
