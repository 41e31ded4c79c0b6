"""Simulate an operator, estimate the jump-drift-diffusion parameters, detect jumps, print them.

python examples/estimate_jumps.py            # a 2-minute pick-and-place tour
python examples/estimate_jumps.py --smoke    # a few seconds, as the tests run it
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
    parser.add_argument("--smoke", action="store_true", help="a short run for tests")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    duration = 30.0 if args.smoke else 120.0
    sim = psychic.simulate_operator("tour", rng=args.seed, duration=duration)
    traj, truth = sim.trajectory, sim.truth

    km = psychic.KramersMoyal().fit(traj)
    det = psychic.JumpDetector(km=km).fit(traj)
    g, p = km.global_, truth.params

    print(f"{traj!r}")
    print(
        f"{'axis':<5}{'sigma^2 est':>13}{'true':>10}{'lambda est':>12}{'true':>7}"
        f"{'sigma_b est':>13}{'true':>7}"
    )
    for k, ax in enumerate(traj.axes):
        print(
            f"{ax:<5}{g.diffusion[k]:13.3g}{p.diffusion[k]:10.3g}{g.jump_rate[k]:12.3g}"
            f"{p.total_jump_rate[k]:7.2g}{np.sqrt(g.jump_var[k]):13.3g}{np.sqrt(p.jump_var[k]):7.2g}"
        )
    # Jump sizes are N(0, sigma_b^2): many are smaller than a step's noise and cannot be seen.
    # Score against the jumps larger than five per-step diffusion standard deviations; a flag on
    # a smaller true jump is neither a hit nor a false alarm.
    step_std = np.sqrt(p.diffusion * np.median(traj.dt))
    visible = truth.jumps & (np.abs(truth.jump_displacement) > 5 * step_std)
    small = truth.jumps & ~visible
    m = psychic.jump_metrics(det.jumps_ & ~small, visible)
    precision, recall, f1 = m.precision, m.recall, m.f1
    print(
        f"jumps: precision {precision:.2f}, recall {recall:.2f} of the {int(visible.sum())} larger than "
        f"5 step stds (of {int(truth.jumps.sum())} in all), F1 {f1:.2f}"
    )
    print(f"Q-ratio slopes {np.round(det.q_ratio_.slope, 2).tolist()} -> {det.verdict_}")
    return {"f1": f1, "precision": precision, "recall": recall}


if __name__ == "__main__":
    main()
