"""Figures of an assistance experiment: one box plot per metric, controllers side by side per scenario."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PLOTTED", "plot_metrics"]

PLOTTED = {
    "time_to_goal": ("time to goal (s)", True),
    "path_length": ("path length (m)", True),
    "jerk": ("RMS jerk (m/s³)", True),
    "disagreement": ("disagreement (m/s²)", False),
    "yield_time": ("yield time after a change of mind (s)", False),
}


def plot_metrics(df: Any, controllers: tuple[str, ...], scenarios: tuple[str, ...], out: Path) -> list[Path]:
    """Write ``<metric>.png`` to ``out`` for each plotted metric; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for metric, (label, log) in PLOTTED.items():
        fig, axes = plt.subplots(1, len(scenarios), figsize=(3.2 * len(scenarios), 3.2), squeeze=False)
        drawn = False
        for ax, scenario in zip(axes[0], scenarios, strict=True):
            data = []
            for c in controllers:
                v = df[(df.scenario == scenario) & (df.controller == c)][metric].to_numpy(dtype=float)
                data.append(v[np.isfinite(v) & ((v > 0) if log else True)])
            if not any(d.size for d in data):
                ax.set_visible(False)
                continue
            drawn = True
            ax.boxplot(
                [d if d.size else [np.nan] for d in data], tick_labels=list(controllers), showfliers=False
            )
            ax.set_title(scenario, fontsize=9)
            if log:
                ax.set_yscale("log")
            ax.tick_params(axis="x", labelrotation=30, labelsize=8)
        axes[0][0].set_ylabel(label)
        fig.tight_layout()
        if drawn:
            path = out / f"{metric}.png"
            fig.savefig(path, dpi=110)
            paths.append(path)
        plt.close(fig)
    return paths
