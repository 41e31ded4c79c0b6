"""The ``psychic`` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib import import_module
from pathlib import Path

import numpy as np

from .cli_args import (
    OneLineParser,
    UsageError,
    error_message,
    finite_float,
    fraction,
    int_at_least,
    non_negative_float,
    output_path,
    parse_goals,
    positive_float,
    print_json,
    read_goal_track,
    write_arrays,
)
from .exceptions import PsychicError

_EPILOG = "Run 'psychic COMMAND --help' for a command's options."
_PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def _truth_path(text: str) -> Path:
    """Where ``--truth`` writes: the name given, with ``.npz`` added when it has another suffix."""
    p = Path(text)
    if p.is_dir():
        raise PsychicError(f"--truth: {text!r} is a directory; give a file name (e.g. {text}/truth.npz)")
    return p if p.suffix.lower() == ".npz" else p.with_name(p.name + ".npz")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ._validation import check_memory
    from .synthetic import simulate_operator
    from .trajectory import save_trajectory

    out = output_path(args.out, "--out", suffixes=(".csv", ".parquet", ".npz"))
    truth_path = None if args.truth is None else output_path(str(_truth_path(args.truth)), "--truth")
    extra = {}
    if args.duration is not None:
        extra["duration"] = args.duration
        # about 16 float64 arrays (T, D) of record and ground truth, before anything is drawn
        check_memory(16 * 8.0 * args.axes * args.duration * args.rate, "--duration/--rate: the record")
    sim = simulate_operator(
        args.scenario,
        rng=args.seed,
        n_axes=args.axes,
        dt=1.0 / args.rate,
        jump_rate=args.jump_rate,
        jump_var=args.jump_var,
        diffusion=args.diffusion,
        theta=args.theta,
        **extra,
    )
    out = save_trajectory(sim.trajectory, out)
    tr = sim.truth
    print(
        f"wrote {out} ({sim.trajectory.n_samples} samples, {sim.trajectory.duration:.2f} s, "
        f"{sim.trajectory.n_axes} axes); goal sequence {list(tr.goal_sequence)}, "
        f"{int(tr.jumps.any(axis=1).sum())} steps with jumps"
    )
    if truth_path is not None:
        fields = ("goal", "goal_index", "jumps", "jump_displacement", "synchronous", "hesitating", "dwelling")
        write_arrays(truth_path, {f: getattr(tr, f) for f in fields})
        print(f"wrote ground truth to {truth_path}")
    return 0


def _cmd_km(args: argparse.Namespace) -> int:
    from .jumps import JumpDetector
    from .km_report import km_report
    from .kramers_moyal import KramersMoyal
    from .trajectory import load_trajectory

    traj = load_trajectory(args.path, goals=parse_goals(args.goals))
    # The detector fits its KramersMoyal (km_) on the record: report that one, fit once.
    km = KramersMoyal(window_s=args.window_s, window_kind=args.window_kind, jump_method=args.jump_method)
    det = JumpDetector(km=km).fit(traj)
    km = det.km_
    if args.json:
        g = km.global_
        print_json(
            {
                "axes": list(traj.axes),
                **{f: np.asarray(getattr(g, f)).tolist() for f in g._fields},
                "jump_steps": np.flatnonzero(det.jumps_.any(axis=1)).tolist(),
                "synchronous_steps": np.flatnonzero(det.synchronous_).tolist(),
                "q_slope": det.q_ratio_.slope.tolist(),
                "verdict": list(det.verdict_),
            }
        )
    else:
        print(km_report(traj, km, det))
    return 0


def nearest_goal_track(traj) -> np.ndarray:
    """The known goal nearest to the hand at every sample (T, D): the NN goal input."""
    if traj.goals is None:
        raise PsychicError("goals: this needs known goals (a .goals.json sidecar or --goals)")
    from .trajectory import nearest_goal_index

    return traj.goals[nearest_goal_index(traj.x, traj.goals)]


def _goal_track(traj, args: argparse.Namespace) -> tuple[np.ndarray, str]:
    if getattr(args, "truth", None):
        return read_goal_track(args.truth, traj.x.shape), "intended goal from the ground truth"
    return nearest_goal_track(traj), "nearest known goal to the hand"


def _cmd_fit(args: argparse.Namespace) -> int:
    from .trajectory import load_trajectory

    output_path(args.out, "--out")
    traj = load_trajectory(args.path, goals=parse_goals(args.goals))
    if args.model == "sindy":
        from .sindy import SindyOperator

        goal, source = _goal_track(traj, args)
        model = SindyOperator(degree=args.degree).fit(traj, goal)
        print(f"SINDy operator model of {traj.name or args.path} (goal input: {source})")
    else:
        from .nll import NLLOperator

        if traj.goals is None:
            raise PsychicError("goals: the NLL baseline needs known goals (a .goals.json sidecar or --goals)")
        model = NLLOperator().fit(traj)
        print(f"NLL operator model of {traj.name or args.path} ({traj.goals.shape[0]} known goals, EM)")
    for line in model.equations():
        print("  " + line)
    out = model.save(args.out)
    print(f"wrote {out}")
    return 0


def _cmd_reach(args: argparse.Namespace) -> int:
    from ._validation import MAX_TIME_S, check_memory
    from .loading import load_model
    from .reachability import reachability
    from .trajectory import load_trajectory

    if args.plot:
        output_path(args.plot, "--plot", suffixes=_PLOT_SUFFIXES)
    model = load_model(args.model)
    traj = load_trajectory(args.path, goals=parse_goals(args.goals))
    if traj.goals is None:
        raise PsychicError("goals: reachability needs known goals (a .goals.json sidecar or --goals)")
    try:
        horizons = [float(h) for h in args.horizons.split(",") if h.strip()]
        if not horizons or not all(0 < h <= MAX_TIME_S for h in horizons):
            raise ValueError
    except ValueError:
        raise PsychicError(
            f"--horizons: expected comma-separated seconds like 0.5,1,2; got {args.horizons!r} "
            f"(positive, at most {MAX_TIME_S:g} s)"
        ) from None
    # the grid's arrays, and what the credible regions and the report take per horizon on top
    n_voxels = float(args.points) ** traj.n_axes
    check_memory(8.0 * (len(horizons) + 8) * n_voxels, f"--points: a {args.points}^{traj.n_axes} grid")
    at = traj.t[0] if args.at is None else float(args.at)
    if not traj.t[0] <= at <= traj.t[-1]:
        raise PsychicError(f"--at: {at} s is outside the record ({traj.t[0]:.3f} to {traj.t[-1]:.3f} s)")
    i = int(np.argmin(np.abs(traj.t - at)))
    x_s = traj.x[i]
    lo = np.minimum(traj.goals.min(axis=0), x_s) - args.margin
    hi = np.maximum(traj.goals.max(axis=0), x_s) + args.margin
    grid = [np.linspace(lo[k], hi[k], args.points) for k in range(traj.n_axes)]
    reach = reachability(model, x_s, traj.goals, horizons, grid, form=args.form)
    print(
        f"Reachability from t = {traj.t[i]:.3f} s, x_s = {np.round(x_s, 4).tolist()} m "
        f"({args.form} form, {args.points} points per axis, {traj.goals.shape[0]} goals, eq 14)"
    )
    cell = float(np.prod([np.ptp(g) / (len(g) - 1) for g in grid]))
    for h in horizons:
        mask = reach.credible(args.level, horizon=h)
        field = reach.logp_per_horizon[horizons.index(h)]
        best = np.unravel_index(int(np.argmax(field)), field.shape)
        mode = [float(grid[k][best[k]]) for k in range(traj.n_axes)]
        inside = [bool(reach.contains(g, args.level, horizon=h)) for g in traj.goals]
        print(
            f"  t + {h:g} s: most likely {np.round(mode, 3).tolist()} m; {args.level:.0%} region "
            f"{mask.sum() * cell * 1e6:.1f} cm^{traj.n_axes}; goals inside: "
            + ", ".join(f"{k}:{'yes' if v else 'no'}" for k, v in enumerate(inside))
        )
    if args.plot:
        from .plots import fig_reach_slices

        if traj.n_axes == 3:
            out = fig_reach_slices(reach, args.plot, axis=2, value=float(x_s[2]), x_s=x_s, goals=traj.goals)
        else:
            from .plots import fig_reach_horizons

            out = fig_reach_horizons(model, x_s, traj.goals, args.plot, form=args.form)
        print(f"wrote {out}")
    return 0


def _cmd_goals(args: argparse.Namespace) -> int:
    from .goals import GoalTracker
    from .trajectory import load_trajectory

    if args.plot:
        output_path(args.plot, "--plot", suffixes=_PLOT_SUFFIXES)
    traj = load_trajectory(args.path, goals=parse_goals(args.goals))
    if args.mode != "disc" and traj.goals is None:
        raise PsychicError(f"goals: mode {args.mode!r} needs known goals (a .goals.json sidecar or --goals)")
    tracker = GoalTracker(args.mode).fit(traj)
    idx, t = tracker.goal_index_, traj.t
    print(
        f"Goal inference (goal-{args.mode}) on {traj.name or args.path}: {traj.n_samples} samples, "
        f"{t[-1] - t[0]:.2f} s; {tracker.n_switches_} goal switches"
    )
    print(f"{'from (s)':>9} {'to (s)':>8}  goal  " + "  ".join(f"{a:>7}" for a in traj.axes) + "   settled")
    starts = np.concatenate([[0], np.flatnonzero(np.diff(idx)) + 1])
    ends = np.concatenate([starts[1:], [traj.n_samples]])
    for a, b in zip(starts, ends, strict=True):
        label = "disc" if idx[a] < 0 else f"{idx[a]:>4d}"
        where = tracker.goal_[b - 1]
        settled = float(np.mean(tracker.settled_[a:b] > 0.5))
        print(
            f"{t[a]:9.2f} {t[b - 1]:8.2f}  {label}  "
            + "  ".join(f"{v:7.3f}" for v in where)
            + f"   {settled:6.0%}"
        )
    if args.mode == "disc":
        if tracker.discovered_.shape[0]:
            print("Discovered goals (settled, not in the known set):")
            for g in tracker.discovered_:
                print("  " + ", ".join(f"{v:.3f}" for v in g) + " m")
        else:
            print("Discovered goals: none")
    if args.plot:
        from .plots import fig_goals

        print(f"Figure written to {fig_goals(traj, tracker, args.plot)}")
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    import time

    from .study import make_cohort, run_study

    output_path(args.out, "--out", directory=True)
    start = time.perf_counter()
    cohort = make_cohort(args.n, n_operators=min(args.operators, args.n), rng=args.seed)
    result = run_study(
        cohort,
        online=not args.offline_only,
        n_jobs=args.jobs,
        scheduler=args.scheduler,
        nll_refit_every=args.nll_refit_every,
        progress=not args.quiet,
    )
    out = result.save(args.out)
    print(result.to_markdown())
    print(f"Tables written to {out}/ (study.md and CSV); total {time.perf_counter() - start:.1f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .synthetic import SCENARIOS

    parser = OneLineParser(
        prog="psychic",
        description="Intent inference for teleoperation from jump-drift-diffusion models of the hand.",
        epilog=_EPILOG,
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"psychic {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate an operator with known intent and write the trajectory")
    p.add_argument("--scenario", choices=SCENARIOS, default="two-goal")
    p.add_argument("--seed", type=int_at_least(0), default=None, help="random seed (default: fresh entropy)")
    p.add_argument("--out", required=True, help="output file (.csv, .parquet or .npz)")
    p.add_argument("--duration", type=positive_float, default=None, help="record length in seconds")
    p.add_argument("--axes", type=int_at_least(1), default=3, help="number of Cartesian axes (1-3)")
    p.add_argument("--rate", type=positive_float, default=20.0, help="sampling rate in Hz")
    p.add_argument("--theta", type=finite_float, default=2.5, help="drift rate toward the goal (1/s)")
    p.add_argument("--diffusion", type=non_negative_float, default=4e-4, help="diffusion sigma^2 (m^2/s)")
    p.add_argument("--jump-rate", type=non_negative_float, default=0.3, help="per-axis jump rate (1/s)")
    p.add_argument("--jump-var", type=non_negative_float, default=9e-4, help="jump variance sigma_b^2 (m^2)")
    p.add_argument("--truth", default=None, help="also write the ground truth to this .npz")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("km", help="Kramers-Moyal coefficients, jump events and a jumpy/diffusive verdict")
    p.add_argument("path", help="trajectory file (.csv with header t,x,y,z; .parquet; .npz)")
    p.add_argument("--goals", default=None, help="known goals as JSON or a JSON file (else the sidecar)")
    p.add_argument("--window-s", type=positive_float, default=4.0, help="time-local window (s)")
    p.add_argument("--window-kind", choices=("centred", "causal"), default="centred", help="window placement")
    p.add_argument(
        "--jump-method", choices=("mixture", "moments"), default="mixture", help="eq 8-9 estimator"
    )
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.set_defaults(func=_cmd_km)

    p = sub.add_parser("fit", help="fit an operator model (SINDy or the NLL baseline) and save it as JSON")
    p.add_argument("path", help="trajectory file (.csv with header t,x,y,z; .parquet; .npz)")
    p.add_argument("--model", choices=("sindy", "nll"), default="sindy", help="operator model kind")
    p.add_argument("--out", required=True, help="output model file (.json)")
    p.add_argument("--goals", default=None, help="known goals as JSON or a JSON file (else the sidecar)")
    p.add_argument(
        "--truth", default=None, help="ground-truth .npz from 'psychic simulate --truth' (goal track)"
    )
    p.add_argument("--degree", type=int_at_least(1), default=1, help="SINDy drift library degree in (x, g)")
    p.set_defaults(func=_cmd_fit)

    p = sub.add_parser("reach", help="probabilistic reachability sets (eq 14) from a saved model")
    p.add_argument("model", help="model file written by 'psychic fit'")
    p.add_argument("path", help="trajectory file with known goals")
    p.add_argument(
        "--at", type=finite_float, default=None, help="time (s) of the start position (default: first sample)"
    )
    p.add_argument("--horizons", default="0.5,1,2", help="comma-separated horizons in seconds")
    p.add_argument("--form", choices=("paper", "propagated"), default="propagated")
    p.add_argument("--points", type=int_at_least(2), default=48, help="grid points per axis")
    p.add_argument(
        "--margin", type=non_negative_float, default=0.15, help="grid margin around goals and start (m)"
    )
    p.add_argument("--level", type=fraction, default=0.9, help="credible level")
    p.add_argument("--goals", default=None, help="known goals as JSON or a JSON file (else the sidecar)")
    p.add_argument("--plot", default=None, help="write a Fig-8 style figure (.png)")
    p.set_defaults(func=_cmd_reach)

    p = sub.add_parser("goals", help="goal inference (NN, goal-det, goal-disc): a table and a Fig-3 plot")
    p.add_argument("path", help="trajectory file (.csv with header t,x,y,z; .parquet; .npz)")
    p.add_argument("--mode", choices=("nn", "det", "disc"), default="det")
    p.add_argument("--goals", default=None, help="known goals as JSON or a JSON file (else the sidecar)")
    p.add_argument("--plot", default=None, help="write a Fig-3 style figure (.png)")
    p.set_defaults(func=_cmd_goals)

    p = sub.add_parser("study", help="retrospective study: six strategies, offline and online (Tables I-III)")
    p.add_argument(
        "--n", type=int_at_least(2), default=600, help="trajectories (60 %% single-goal, 40 %% two-goal)"
    )
    p.add_argument("--operators", type=int_at_least(1), default=25, help="simulated operators in the cohort")
    p.add_argument("--jobs", type=int_at_least(1), default=2, help="parallel workers (joblib processes)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:8786) to run on")
    p.add_argument("--out", default="study", help="output directory for study.md and the CSV tables")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="cohort seed")
    p.add_argument(
        "--nll-refit-every", type=int_at_least(1), default=10, help="online NLL refit period (samples)"
    )
    p.add_argument("--offline-only", action="store_true", help="skip the online runs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_study)

    # demo, experiment and review run the MuJoCo loop: psychic.sim.cli registers them. It is looked
    # up by name so that no module of the core imports psychic.sim; it loads no MuJoCo or Rerun.
    import_module("psychic.sim.cli").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args))
    # Bad input (our errors), the file system's refusals and requests too large for memory are
    # one line and exit status 2; anything else is a bug and keeps its traceback.
    except (PsychicError, OSError, MemoryError) as exc:
        print(f"psychic {args.command}: error: {error_message(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
