"""The ``psychic demo``, ``psychic experiment`` and ``psychic review`` commands.

:func:`register` adds them to the ``psychic`` parser; MuJoCo, Rerun and the controllers are
imported only when a command runs, so ``psychic --help`` stays light.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

from psychic.cli_args import int_at_least, output_path
from psychic.exceptions import PsychicError

from .controllers import CONTROLLER_NAMES
from .operator import OPERATOR_KINDS
from .scenes import SCENE_NAMES

__all__ = ["cmd_demo", "cmd_experiment", "cmd_review", "format_summaries", "has_display", "register"]

_SHOWN = (
    ("success", "success", ""),
    ("time_to_goal", "time to goal", "s"),
    ("target_times", "target times", "s"),
    ("path_length", "path length", "m"),
    ("jerk", "RMS jerk", "m/s³"),
    ("disagreement", "disagreement", "m/s²"),
    ("assistance", "assistance (mean alpha)", ""),
    ("yield_time", "yield after change of mind", "s"),
    ("goal_accuracy", "goal inference accuracy", ""),
    ("goal_latency", "goal inference latency", "s"),
    ("fallbacks", "fallbacks", ""),
    ("solve_time_median", "median solve time", "ms"),
    ("duration", "episode length", "s"),
    ("wall_time", "wall time", "s"),
)


def has_display() -> bool:
    """A graphical display is available (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _fmt(key: str, value: Any) -> str:
    if value is None:
        return "—"
    if key == "solve_time_median":
        return f"{value * 1e3:.2f}"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "—" if math.isnan(value) else f"{value:.3g}"
    if isinstance(value, (list, tuple)):
        return ", ".join(_fmt(key, v if v is None else float(v)) for v in value) or "—"
    if isinstance(value, dict):
        return ", ".join(f"{k} {v}" for k, v in value.items()) or "none"
    return str(value)


def format_summaries(summaries: list[dict[str, Any]], labels: list[str]) -> str:
    """Episode summaries side by side, one column each."""
    width = max(12, *(len(x) for x in labels))
    head = f"{'':<30}" + "".join(f"{x:>{width + 2}}" for x in labels)
    lines = [head]
    for key, label, unit in _SHOWN:
        if not any(key in s for s in summaries):
            continue
        name = f"{label} ({unit})" if unit else label
        lines.append(f"{name:<30}" + "".join(f"{_fmt(key, s.get(key)):>{width + 2}}" for s in summaries))
    return "\n".join(lines)


def _spawn_viewer(paths: list[Path]) -> None:
    exe = shutil.which("rerun")
    if not has_display():
        print("--spawn: no display ($DISPLAY is not set); open the recording where there is one: "
              + " ".join(f"rerun {p}" for p in paths))  # fmt: skip
        return
    if exe is None:
        raise PsychicError("--spawn: the 'rerun' viewer of rerun-sdk is not on PATH")
    subprocess.Popen([exe, *map(str, paths)])  # the viewer outlives this command
    print(f"opened the Rerun viewer on {', '.join(map(str, paths))}")


def _replay(episode: Any) -> None:
    """Replay an episode in MuJoCo's passive viewer at real time (needs a display)."""
    if not has_display():
        print("--viewer: no display ($DISPLAY is not set); MuJoCo's viewer needs one (skipped)")
        return
    import mujoco
    import mujoco.viewer

    from .physics import Physics

    physics = Physics(episode.scene)
    rec = episode.record
    with mujoco.viewer.launch_passive(physics.model, physics.data) as viewer:
        for k in range(rec.n_steps):
            if not viewer.is_running():
                break
            physics.data.qpos[:3] = rec.p[k]
            if rec.object_p is not None:
                adr = physics.model.jnt_qposadr[physics.model.joint("object_free").id]
                physics.data.qpos[adr : adr + 3] = rec.object_p[k]
            mujoco.mj_forward(physics.model, physics.data)
            viewer.sync()
            time.sleep(episode.scene.control_dt)


def cmd_demo(args: argparse.Namespace) -> int:
    """Assisted against direct teleoperation on one seeded change-of-mind episode, recorded."""
    from .episode import run_episode
    from .operator import SimulatedOperator
    from .recording import episode_summary, write_recording
    from .scenes import make_scene

    output_path(args.out, "--out", directory=True)  # before the episodes run, not after
    start = time.perf_counter()
    scene = make_scene(args.scene)
    print(
        f"psychic demo: the {scene.name!r} scene in MuJoCo ({1 / scene.timestep:.0f} Hz physics, "
        f"{1 / scene.control_dt:.0f} Hz control), a simulated operator (seed {args.seed}) steering "
        "the robot,\nonline goal inference and the shared-control MPC, beside direct teleoperation "
        "on the same seed.\n"
    )
    runs = {c: run_episode(scene, SimulatedOperator(), c, seed=args.seed) for c in ("mpc", "direct")}
    out = Path(args.out)
    paths = {
        c: write_recording(ep, out / f"demo-{scene.name}-{c}-seed{args.seed}.rrd") for c, ep in runs.items()
    }
    summaries = [episode_summary(runs[c]) for c in runs]
    print(format_summaries(summaries, ["MPC (assisted)", "direct teleop"]))
    mpc, direct = runs["mpc"].metrics, runs["direct"].metrics
    if mpc.success and direct.success:
        print(f"\nTime to goal: assisted {mpc.time_to_goal:.2f} s, direct {direct.time_to_goal:.2f} s "
              f"({1 - mpc.time_to_goal / direct.time_to_goal:.0%} less).")  # fmt: skip
    print(f"\nRecording: {paths['mpc']}  (direct teleoperation: {paths['direct']})")
    print(f"Open it with:  rerun {paths['mpc']}")
    print(f"Compare them:  psychic review {paths['mpc']} {paths['direct']}")
    print(f"Done in {time.perf_counter() - start:.1f} s.")
    if args.viewer:
        _replay(runs["mpc"])
    if args.spawn:
        _spawn_viewer([paths["mpc"]])
    return 0


def cmd_review(args: argparse.Namespace) -> int:
    """Print the summaries of recorded episodes side by side, read back from the files."""
    from psychic.record import read_recording, read_summary

    paths = [Path(p) for p in args.paths]
    summaries, labels = [], []
    for p in paths:
        if not p.exists():
            raise PsychicError(f"path: no such file {str(p)!r}")
        if not p.is_file():
            raise PsychicError(f"path: {str(p)!r} is not a file; give recordings (.rrd)")
        contents = read_recording(p)
        summary = read_summary(p)
        summaries.append(summary)
        labels.append(p.stem if len(p.stem) <= 28 else p.stem[:27] + "…")
        n_ent = len(set(contents.temporal) | set(contents.static))
        print(f"{p}: recording {contents.recording_id!r} ({contents.application_id}), {n_ent} entities")
    print()
    for key in ("scene", "controller", "inference", "operator", "seed"):
        print(f"{key:<30}" + "".join(f"{s.get(key)!s:>{max(12, *map(len, labels)) + 2}}" for s in summaries))
    print(format_summaries(summaries, labels))
    if args.spawn:
        _spawn_viewer(paths)
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    """Every controller on seeded episodes of every scenario; tables, paired tests and figures."""
    from .experiment import run_experiment

    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    out = output_path(args.out, "--out", directory=True)  # before the episodes run, not after
    result = run_experiment(
        controllers,
        scenarios,
        n_episodes=args.episodes,
        seed=args.seed,
        n_jobs=args.jobs,
        scheduler=args.scheduler,
        progress=not args.quiet,
        record_dir=(out / "recordings") if args.record else None,
        operator_kind=args.operator,
    )
    result.save(out)
    print(result.to_markdown())
    print(f"\nTables, figures and per-episode rows written to {out}/ (experiment.md, *.csv, *.png); "
          f"{len(result.episodes)} episodes in {result.wall_time:.1f} s")  # fmt: skip
    return 0


def register(sub: Any) -> None:
    """Add ``demo``, ``experiment`` and ``review`` to the ``psychic`` command's subparsers."""
    p = sub.add_parser("demo", help="assisted teleoperation in MuJoCo beside direct teleoperation, recorded")
    p.add_argument("--seed", type=int_at_least(0), default=7, help="episode seed (operator, noise, jumps)")
    p.add_argument("--scene", choices=SCENE_NAMES, default="change-of-mind")
    p.add_argument("--out", default="runs", help="directory for the .rrd recordings")
    p.add_argument(
        "--viewer", action="store_true", help="replay the episode in MuJoCo's viewer (needs a display)"
    )
    p.add_argument("--spawn", action="store_true", help="open the recording in the Rerun viewer")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "experiment", help="controllers x scenarios over seeded episodes: tables, tests, plots"
    )
    p.add_argument("--controllers", default=",".join(CONTROLLER_NAMES), help="comma-separated controllers")
    p.add_argument("--scenarios", default=",".join(SCENE_NAMES), help="comma-separated scenes")
    p.add_argument("--episodes", type=int_at_least(2), default=50, help="episodes per scene and controller")
    p.add_argument("--operator", choices=OPERATOR_KINDS, default="jdd", help="simulated operator kind")
    p.add_argument("--out", default="exp", help="output directory")
    p.add_argument("--jobs", type=int_at_least(1), default=2, help="parallel workers (joblib processes)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:8786) to run on")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="first episode seed")
    p.add_argument("--record", action="store_true", help="also write one .rrd per episode to OUT/recordings")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("review", help="summaries of recorded episodes (.rrd), side by side")
    p.add_argument("paths", nargs="+", help="recordings written by demo or experiment --record")
    p.add_argument("--spawn", action="store_true", help="open them in the Rerun viewer")
    p.set_defaults(func=cmd_review)
