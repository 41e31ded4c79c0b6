"""Draw reachability figures: over the horizon per goal (Fig 5) and plane slices (Fig 8).

python examples/reachability_figures.py --out figures/    # writes fig5.png and fig8.png
python examples/reachability_figures.py --smoke           # small grid, as the tests run it
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import psychic
from psychic import plots


def main(argv: Sequence[str] | None = None) -> dict[str, object]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="psychic-figures-"))
    sim = psychic.simulate_operator("two-goal", rng=4, duration=20.0)
    model = psychic.LinearOperator.from_truth(sim.truth.params)
    traj = sim.trajectory
    x_s, goals = traj.x[0], traj.goals[list(sim.truth.goal_sequence)]
    n = 24 if args.smoke else 64
    grid = [
        np.linspace(min(goals[:, k].min(), x_s[k]) - 0.1, max(goals[:, k].max(), x_s[k]) + 0.1, n)
        for k in range(3)
    ]
    horizons = [0.25, 0.5, 1.0, 2.0]
    reach = psychic.reachability(model, x_s, goals, horizons, grid, form="propagated")
    f5 = plots.fig_reach_horizons(model, x_s, goals, out / "fig5.png", axis=0)
    f8 = plots.fig_reach_slices(reach, out / "fig8.png", axis=2, value=float(x_s[2]), x_s=x_s, goals=goals)
    print(f"wrote {f5} and {f8}")
    for h in horizons:
        mask = reach.credible(0.9, horizon=h)
        print(f"  t + {h:g} s: 90 % region holds {mask.mean():.1%} of the grid")
    return {"fig5": f5, "fig8": f8, "reach": reach}


if __name__ == "__main__":
    main()
