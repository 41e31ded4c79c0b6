"""Fit the SINDy operator model and the NLL baseline to a simulated trajectory; print equations.

Also exports the SINDy model to CasADi and checks it against the Python model.

    python examples/fit_operator.py            # a 4-minute tour
    python examples/fit_operator.py --smoke    # 40 s, as the tests run it
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

import psychic


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    duration = 40.0 if args.smoke else 240.0
    # Linear drift toward the goal (no smooth onsets or hesitations): the form both models fit.
    sim = psychic.simulate_operator(
        "tour", rng=args.seed, duration=duration, onset_s=0.0, hesitation_rate=0.0
    )
    traj, truth = sim.trajectory, sim.truth
    print(f"{traj!r}; true theta = 2.5/s, sigma^2 = 4e-4 m^2/s, lambda = 0.4/s, sigma_b^2 = 9e-4 m^2\n")

    sindy = psychic.SindyOperator().fit(traj, truth.goal)
    print("SINDy (goal input: the intended goal)")
    for line in sindy.equations():
        print("  " + line)

    nll = psychic.NLLOperator().fit(traj)
    print("\nNLL baseline (EM over the known goals)")
    for line in nll.equations():
        print("  " + line)
    accuracy = float(np.mean(nll.goal_index_ == truth.goal_index[:-1]))
    print(f"  goal classification accuracy per step: {accuracy:.3f}")

    f = sindy.to_casadi()
    x, g = traj.x[10], truth.goal[10]
    err = max(
        float(np.max(np.abs(np.array(a).ravel() - b[0])))
        for a, b in zip(f(x, g), sindy.terms(x, g), strict=True)
    )
    print(
        f"\nCasADi export: {f.name()}({', '.join(f.name_in())}) -> {', '.join(f.name_out())}; "
        f"|casadi - python| = {err:.1e}"
    )
    theta = -np.array(
        [
            dict(zip(t.term_names(), t.coef, strict=True))[ax]
            for t, ax in zip(sindy.drift_, traj.axes, strict=True)
        ]
    )
    return {
        "theta_min": float(theta.min()),
        "theta_max": float(theta.max()),
        "accuracy": accuracy,
        "casadi_err": err,
    }


if __name__ == "__main__":
    main()
