"""One-step MAP prediction error of SINDy and the NLL baseline on a simulated two-goal cohort.

For each record the models are fitted on that record (retrospectively, as in the paper) and
predict every next sample from the current one, with two goal inputs: the intended goal
(known, from the ground truth) and the known goal nearest to the hand (NN). The table gives the
residual sum of squares per record (cm², mean over the cohort) and its ratio to the
no-motion predictor ``x_{t+1} = x_t``.

    python examples/compare_models.py            # 20 records of 30 s
    python examples/compare_models.py --smoke    # 3 records, as the tests run it
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

import psychic
from psychic.nll import NLLOperator
from psychic.sindy import SindyOperator
from psychic.trajectory import nearest_goal_index


def nearest_goal(traj: psychic.Trajectory) -> np.ndarray:
    return traj.goals[nearest_goal_index(traj.x, traj.goals)]


def rss(model: psychic.operator.OperatorModel, traj: psychic.Trajectory, goal: np.ndarray) -> float:
    pred = model.predict(traj.x[:-1], goal[:-1], traj.dt)
    return float(np.sum((traj.x[1:] - pred) ** 2))


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--records", type=int, default=20)
    args = parser.parse_args(argv)
    n = 3 if args.smoke else args.records
    rows: dict[str, list[float]] = {
        k: [] for k in ("no motion", "SINDy known", "SINDy NN", "NLL known", "NLL NN")
    }
    for seed in range(n):
        s = psychic.simulate_operator("two-goal", rng=1000 + seed, duration=30.0)
        traj, known = s.trajectory, s.truth.goal
        nn = nearest_goal(traj)
        rows["no motion"].append(float(np.sum(np.diff(traj.x, axis=0) ** 2)))
        rows["SINDy known"].append(rss(SindyOperator().fit(traj, known), traj, known))
        rows["SINDy NN"].append(rss(SindyOperator().fit(traj, nn), traj, nn))
        nll = NLLOperator().fit(traj)
        rows["NLL known"].append(rss(nll, traj, known))
        rows["NLL NN"].append(rss(nll, traj, nn))
    base = np.mean(rows["no motion"])
    print(f"One-step MAP prediction, {n} two-goal records of 30 s (20 Hz, 3 axes)")
    print(f"{'model / goal input':<20}{'RSS per record (cm^2)':>24}{'vs no motion':>14}")
    out = {}
    for name, values in rows.items():
        mean = float(np.mean(values))
        out[name] = mean
        print(f"{name:<20}{mean * 1e4:>24.2f}{mean / base:>14.3f}")
    return out


if __name__ == "__main__":
    main()
