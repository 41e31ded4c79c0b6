"""Pick and place in MuJoCo under each controller, with each kind of simulated operator.

Every controller of psychic.control meets the same seeded operators (the jump-drift-diffusion
hand and the proportional, noisy and laggy users of the shared-autonomy literature) on the
two-goal scene: grasp the box at the first goal, carry it, place it at the second. One episode
is written as a Rerun recording and read back.

python examples/assisted_teleoperation.py            # 4 operator kinds x 4 controllers x 3 seeds
python examples/assisted_teleoperation.py --smoke    # one operator kind, two controllers, one seed
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from psychic.sim import (
    CONTROLLER_NAMES,
    OPERATOR_KINDS,
    SimulatedOperator,
    make_scene,
    run_episode,
    write_recording,
)

import psychic


def main(argv: Sequence[str] | None = None) -> dict[str, object]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--smoke", action="store_true", help="a short run for tests")
    parser.add_argument("--out", default=None, help="directory for the recording (default: a temporary one)")
    args = parser.parse_args(argv)

    kinds = ("jdd",) if args.smoke else OPERATOR_KINDS
    controllers = ("direct", "mpc") if args.smoke else CONTROLLER_NAMES
    seeds = (0,) if args.smoke else (0, 1, 2)
    scene = make_scene("two-goal")
    head = f"{'success':>8}{'time to goal (s)':>18}{'path (m)':>10}{'alpha':>7}"
    print(f"{'operator':<13}{'controller':<11}{head}")
    rates, kept = {}, None
    for kind in kinds:
        for controller in controllers:
            eps = [run_episode(scene, SimulatedOperator(kind), controller, seed=s) for s in seeds]
            success = np.mean([e.metrics.success for e in eps])
            ttg = np.nanmean([e.metrics.time_to_goal for e in eps]) if success else float("nan")
            path = np.mean([e.metrics.path_length for e in eps])
            alpha = np.mean([e.metrics.assistance for e in eps])
            print(f"{kind:<13}{controller:<11}{success:8.0%}{ttg:18.2f}{path:10.2f}{alpha:7.2f}")
            rates[f"{kind}/{controller}"] = float(success)
            if kept is None and controller == "mpc":
                kept = eps[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        rec = write_recording(kept, out / f"{kept.name}.rrd")
        back = psychic.load_trajectory(rec)
        same = back == kept.hand_track
        print(f"\nRecording of {kept.name}: {rec} ({rec.stat().st_size / 1e3:.0f} kB); hand track read back "
              f"{'identical' if same else 'DIFFERENT'} ({back.n_samples} samples)")  # fmt: skip
    return {"success": rates, "round_trip": same, "object_end": kept.record.object_p[-1]}


if __name__ == "__main__":
    main()
