"""Calibration of 90 % reachability regions: true, SINDy and NLL models, paper vs propagated form.

The operator is the simulator's default jump-diffusion (theta = 2.5/s, sigma² = 4e-4 m²/s,
lambda = 0.4/s, sigma_b² = 9e-4 m²) in three axes. SINDy and the NLL baseline are fitted on a
10-minute simulated tour (linear drift: no smooth onsets or hesitations). Each trial starts at a
random position with one of the known goals and the true future position comes from the SDE
itself (exact mean-reverting step every 2.5 ms, Poisson jumps per step). The table is the share of
true futures inside each model's 90 % credible region, per horizon.

    python examples/calibration.py            # 1000 trials
    python examples/calibration.py --smoke    # 60 trials, as the tests run it
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

import psychic
from psychic.linear import LinearOperator
from psychic.reachability import coverage

THETA, SIGMA2, LAM, SIGMA_B2 = 2.5, 4e-4, 0.4, 9e-4


def simulate_futures(
    rng: np.random.Generator, starts: np.ndarray, goals: np.ndarray, horizon: float
) -> np.ndarray:
    """True positions ``horizon`` s after each start: exact OU steps of 2.5 ms plus jumps."""
    h = 0.0025
    decay = np.exp(-THETA * h)
    step_sd = np.sqrt(SIGMA2 * (1 - decay**2) / (2 * THETA))
    x = starts.copy()
    for _ in range(round(horizon / h)):
        k = rng.poisson(LAM * h, x.shape)
        x = goals + (x - goals) * decay + step_sd * rng.standard_normal(x.shape)
        x = x + np.sqrt(k * SIGMA_B2) * rng.standard_normal(x.shape)
    return x


def main(argv: Sequence[str] | None = None) -> dict[str, dict[float, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--trials", type=int, default=1000)
    args = parser.parse_args(argv)
    n = 60 if args.smoke else args.trials
    rng = np.random.default_rng(0)

    sim = psychic.simulate_operator(
        "tour",
        rng=1,
        duration=120.0 if args.smoke else 600.0,
        onset_s=0.0,
        hesitation_rate=0.0,
        sync_rate=0.0,
        jump_rate=LAM,
    )
    models = {
        "true": LinearOperator(
            {
                "theta": [THETA] * 3,
                "diffusion": [SIGMA2] * 3,
                "jump_rate": [LAM] * 3,
                "jump_var": [SIGMA_B2] * 3,
            }
        ),
        "SINDy": psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal),
        "NLL": psychic.NLLOperator().fit(sim.trajectory),
    }
    known = sim.trajectory.goals
    starts = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.3], (n, 3))
    goals = known[rng.integers(known.shape[0], size=n)]
    horizons = (0.5, 1.0, 2.0)
    futures = {h: simulate_futures(rng, starts, goals, h) for h in horizons}

    print(f"Share of true futures inside the 90 % credible region ({n} trials, 3 axes)")
    print(f"{'model':<8}{'form':<12}" + "".join(f"{f't = {h:g} s':>10}" for h in horizons))
    table: dict[str, dict[float, float]] = {}
    for name, model in models.items():
        for form in ("propagated", "paper"):
            rates = {}
            for h in horizons:
                cov = coverage(
                    model, starts, goals, futures[h], h, 0.9, form, grid_points=24 if args.smoke else 32
                )
                rates[h] = cov.rate
            table[f"{name} {form}"] = rates
            print(f"{name:<8}{form:<12}" + "".join(f"{rates[h]:>10.3f}" for h in horizons))
    return table


if __name__ == "__main__":
    main()
