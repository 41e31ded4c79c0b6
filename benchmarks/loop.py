"""The shared-control loop: realtime factor of a 30 s two-goal episode and the time per stage.

Ours: ``run_episode`` on the ``two-goal`` scene (500 Hz MuJoCo physics, 20 Hz control) with the
closed-loop jump-drift-diffusion operator, online det inference and the MPC, run for the full
``--duration`` (30 s simulated; the episode does not stop at success), then its Rerun
recording written in bulk (``write_recording``: ``send_columns`` per entity). It runs two ways,
alternately: with ``overlap=True`` (the operator's steps, the online inference and the
operator's reference command one control period ahead in a second process) and in one process. The realtime
factor is simulated seconds per wall second of loop + logging (target >= 50), the best of
``--repeats`` runs of the same episode (bit for bit the same each time and both ways: the
spread is the host's; the median and the slowest are printed beside it). The share of wall
time per stage, from the one-process runs: physics (MuJoCo steps and checks), inference
(``OnlineInference.update``), control (the controller's ``step`` plus the direct-teleoperation
reference command beside it), operator (the simulated hand), logging (the recording), and the
loop's own bookkeeping.

References in the same run:

- the same episode under direct teleoperation (no solver), for the cost of the MPC;
- logging the recording's time series one step at a time (``set_time`` + ``log`` per step and
  entity, the naive use of Rerun) against the bulk ``send_columns`` path, as a ratio.

    python benchmarks/loop.py [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from psychic.sim import SimulatedOperator, make_scene, run_episode, write_recording
from psychic.sim.stream import can_run_ahead

STAGES = ("physics", "inference", "control", "operator")


def episode(controller: str, duration: float, seed: int, overlap: bool = False):
    scene = make_scene("two-goal")
    start = time.perf_counter()
    ep = run_episode(
        scene, SimulatedOperator(), controller, seed=seed, max_duration=duration, linger_s=duration,
        give_up_s=duration, overlap=overlap,
    )  # fmt: skip
    return ep, time.perf_counter() - start


def per_step_logging(ep, path: Path) -> float:
    """The naive reference: every series and track logged one step at a time."""
    import rerun as rr

    rec = ep.record
    stream = rr.RecordingStream("psychic-bench", recording_id="per-step")
    stream.save(path)
    start = time.perf_counter()
    for k in range(rec.n_steps):
        stream.set_time("step", sequence=k)
        stream.set_time("sim_time", duration=float(rec.t[k]))
        stream.log("world/robot", rr.Points3D([rec.p[k]]))
        stream.log("world/hand", rr.Points3D([rec.hand[k]]))
        if np.all(np.isfinite(rec.plan[k])):
            stream.log("world/plan", rr.LineStrips3D([rec.plan[k]]))
            stream.log("world/rollout", rr.LineStrips3D([rec.rollout[k]]))
        stream.log("series/alpha", rr.Scalars(float(rec.alpha[k])))
        stream.log("series/solve_time_ms", rr.Scalars(float(rec.solve_time[k] * 1e3)))
        if np.all(np.isfinite(rec.goal_weights[k])):
            stream.log("series/belief/weights", rr.Scalars(rec.goal_weights[k]))
            stream.log("series/belief/settled", rr.Scalars(float(rec.settled[k])))
            for f, v in rec.km.items():
                stream.log(f"series/km/{f}", rr.Scalars(v[k]))
        if rec.object_p is not None:
            stream.log("world/object", rr.Boxes3D(centers=[rec.object_p[k]], half_sizes=[[0.02] * 3]))
    stream.flush()
    stream.disconnect()
    return time.perf_counter() - start


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--repeats",
        type=int,
        default=5,
        help="runs of the MPC episode (the best is reported, and the median)",
    )
    ap.add_argument("--smoke", action="store_true", help="a 3 s episode, one repeat")
    args = ap.parse_args(argv)
    duration, repeats = (3.0, 1) if args.smoke else (args.duration, max(1, args.repeats))
    info = f"python {platform.python_version()}, {os.cpu_count()} cores"
    print(f"{info}; two-goal scene, {duration:g} s simulated")

    overlap = can_run_ahead()
    with tempfile.TemporaryDirectory() as tmp:
        write_recording(
            episode("mpc", 1.0, args.seed)[0], Path(tmp) / "warm.rrd"
        )  # warm-up: imports, the MPC's built functions, the recording path
        runs: dict[bool, list] = {False: [], True: []}
        for r in range(repeats):  # alternate pairs, each way first in turn
            for ahead in ((True, False) if r % 2 == 0 else (False, True)) if overlap else (False,):
                ep, loop_s = episode("mpc", duration, args.seed, ahead)
                start = time.perf_counter()
                path = write_recording(ep, Path(tmp) / f"mpc{r}.rrd")
                runs[ahead].append((loop_s + time.perf_counter() - start, loop_s, ep, path.stat().st_size))
        best = {k: min(v, key=lambda run: run[0]) for k, v in runs.items() if v}
        _, loop_s, ep, size = best[False]
        naive_s = per_step_logging(ep, Path(tmp) / "naive.rrd")
        start = time.perf_counter()
        write_recording(ep, Path(tmp) / "bulk.rrd", reach=False)
        bulk_s = time.perf_counter() - start
        direct, direct_s = episode("direct", duration, args.seed)

    sim_s = float(ep.record.t[-1])
    n = ep.record.n_steps
    print(f"\nMPC episode: {n} control steps, {n * ep.scene.n_substeps} physics steps, "
          f"success {ep.metrics.success}, recording {size / 1e6:.2f} MB")  # fmt: skip
    for ahead, label in (
        (True, "operator, inference and reference a period ahead in a second process"),
        (False, "one process"),
    ):
        if ahead not in best:
            print(f"  ({label}: not available here: see psychic.sim.stream.can_run_ahead)")
            continue
        total, loop_ahead, _, _ = best[ahead]
        totals = [run[0] for run in runs[ahead]]
        med, slow = sim_s / float(np.median(totals)), sim_s / max(totals)
        print(f"  {label}: loop {loop_ahead:.3f} s + logging {total - loop_ahead:.3f} s = {total:.3f} s wall")
        print(f"    realtime factor: {sim_s / total:.1f}x (loop alone {sim_s / loop_ahead:.1f}x; "
              f"target >= 50x), best of {repeats} runs of one episode; median {med:.1f}x, "
              f"slowest {slow:.1f}x")  # fmt: skip
    every = [run[2].record for way in runs.values() for run in way]
    same = all(np.array_equal(r.u, every[0].u) and np.array_equal(r.p, every[0].p) for r in every)
    print(f"  the {len(every)} runs are one episode bit for bit (commands and positions): {same}")
    if True in best:
        ratio = [a[0] / b[0] for a, b in zip(runs[True], runs[False], strict=True)]
        print(f"  overlapped / one process, wall of each alternate pair: median {np.median(ratio):.2f} "
              f"(best / best {best[True][0] / best[False][0]:.2f})")  # fmt: skip
    total, log_s = best[False][0], best[False][0] - loop_s
    stages = ep.record.stage_time.sum(axis=0)
    print("  share of wall time per stage (one process):")
    shares = dict(zip(STAGES, stages, strict=True))
    shares["logging"] = log_s
    shares["loop bookkeeping"] = total - sum(shares.values())
    for name, s in shares.items():
        print(f"    {name:<17} {s:7.3f} s  {s / total:6.1%}")
    per_step = ep.record.step_time[ep.record.step_time > 0]
    print(f"  controller step: median {np.median(per_step) * 1e3:.2f} ms, solver median "
          f"{ep.metrics.solve_time_median * 1e3:.2f} ms; inference update median "
          f"{np.median(ep.record.stage_time[:, 1]) * 1e3:.2f} ms")  # fmt: skip
    rt_direct = float(direct.record.t[-1]) / direct_s
    print(f"\nDirect teleoperation, same episode length: {direct_s:.3f} s wall, realtime factor "
          f"{rt_direct:.1f}x; MPC loop / direct loop = {loop_s / direct_s:.2f}")  # fmt: skip
    print(f"Logging the series (no reachability sets): bulk send_columns {bulk_s * 1e3:.1f} ms, "
          f"one step at a time {naive_s * 1e3:.1f} ms: per-step/bulk = {naive_s / bulk_s:.1f}x")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
