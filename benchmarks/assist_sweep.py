"""How far the MPC's assistance settings trade time to goal against operator-robot disagreement.

The issue's aims for the shared-control MPC, in every setting (the point-robot example and the
four MuJoCo scenes of ``psychic experiment``):

- time to goal at most 0.70 x direct teleoperation's and at most 0.85 x hindsight assistance's
  (the better baseline in every table);
- no more disagreement (m/s²) than policy blending;
- a yield within 0.5 s after a change of mind.

This script runs the three baselines (direct, blend, hindsight) once on a seed set and the MPC
once per setting of ``MPCConfig`` (a grid of ``assist_radius``, ``assist_speed``, ``alpha_max``,
``goal_weight``, ``confidence_ramp``, ``yield_speed`` or any other field) on the same seeds, and
prints per setting and scenario the paired ratios of time to goal against hindsight and against
direct (``exp(mean(log a - log b))``, 95 % t interval), the paired difference of disagreement
against blending (95 % t interval) and the yield, then the settings that are Pareto-optimal for
the worst ratio against hindsight and the worst disagreement ratio against blending over the
point robot and the three scenes where blending assists (single-goal, two-goal, change-of-mind),
among the settings whose yields stay within 0.5 s.

The runs are those of ``examples/assist_point_robot.py`` (its ``run``, run i on ``[seed, i]``,
the MPC rebuilt with the setting through the run's ``wrap`` hook) and of ``psychic experiment``
(``run_episode`` on ``episode_seed(scene_seed, scenario, i)``): the default setting's rows are the
example's and the experiment's. Yield: the point robot's (seconds until the command no longer
assists toward the abandoned goal; a 0, nothing assisted at the switch, is counted beside) and
the change-of-mind scene's (seconds until the end effector moves toward the new goal).

**Seeds.** The defaults are VALIDATION seeds: point robot ``--seed 7``, scenes
``--scene-seed 3000`` (set A); ``--seeds B`` is the confirmation set, ``--seed 11 --scene-seed
4000``. The seeds of the README's tables (the example's 2024 and the experiment's 0) are refused:
a setting chosen on them would be scored on the data it was chosen on. (The MPC's defaults were
chosen on ``run_experiment(seed=1000)`` and confirmed on ``seed=2000``; these sets are neither.)

    python benchmarks/assist_sweep.py                       # defaults + the coarse grid, set A
    python benchmarks/assist_sweep.py --grid assist_radius=0.08,inf --grid alpha_max=0.5,0.7
    python benchmarks/assist_sweep.py --seeds B --setting "assist_radius=inf alpha_max=0.5"
    python benchmarks/assist_sweep.py --smoke               # 4 runs, 2 episodes, two settings

A setting is ``KEY=VALUE`` pairs separated by spaces; a grid's values are separated by commas, a
tuple's items (``confidence_ramp=0.05:0.3``) by colons. Settings run one after another in this
one process.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from psychic.control import MPCConfig
from psychic.sim import SCENE_NAMES, SimulatedOperator, make_scene, run_episode
from psychic.sim.experiment import episode_seed
from scipy import stats

from psychic.exceptions import ValidationError

ROOT = Path(__file__).resolve().parents[1]
SEED_SETS = {"A": (7, 3000), "B": (11, 4000)}  # (point-robot seed, scene seed): validation only
REPORTED = {"seed": 2024, "scene_seed": 0}  # the README's tables: never swept on
BASELINES = ("direct", "blend", "hindsight")
SETTINGS = ("point robot", *SCENE_NAMES)
ASSISTED = ("point robot", "single-goal", "two-goal", "change-of-mind")  # where blending assists
AIMS = {"direct": 0.70, "hindsight": 0.85, "yield": 0.5}
COARSE = {"assist_radius": (0.04, 0.08, 0.15, 0.3, math.inf), "assist_speed": (0.0, 0.2, 0.5)}


def _sibling(name: str) -> Any:
    """The benchmark ``benchmarks/<name>.py`` as a module."""
    spec = importlib.util.spec_from_file_location(f"assist_sweep_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# the intent oracle's script loader, MPC rewiring and setting parser, not written twice
ORACLE = _sibling("intent_oracle")
load, reconfigured, parse_value = ORACLE.load, ORACLE.reconfigured, ORACLE.parse_value
EXAMPLE = load("examples/assist_point_robot.py", "assist_sweep_example")


# ---------------------------------------------------------------------- the runs
def robot_rows(
    controller: str, seed: int, n_runs: int, duration: float, changes: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """``controller`` on the example's runs ``[seed, i]`` (the MPC with ``changes``), one row each."""
    rows = []
    for i in range(n_runs):
        wrap = reconfigured(changes) if changes and controller == "mpc" else None
        r = EXAMPLE.run(controller, seed, i, duration, wrap=wrap)
        rows.append({"setting": "point robot", "run": i, "time_to_goal": r["time_to_goal"],
                     "success": bool(r["success"]), "disagreement": r["disagreement"],
                     "yield_time": r["yield_time"]})  # fmt: skip
    return rows


def scene_rows(
    controller: str,
    seed: int,
    n_episodes: int,
    changes: dict[str, Any] | None = None,
    scenarios: Sequence[str] = SCENE_NAMES,
) -> list[dict[str, Any]]:
    """``controller`` on ``psychic experiment``'s episodes (the MPC with ``changes``), one row each."""
    config = MPCConfig().replace(**changes) if changes and controller == "mpc" else None
    rows = []
    for scenario in scenarios:
        scene = make_scene(scenario)
        for i in range(n_episodes):
            m = run_episode(scene, SimulatedOperator("jdd"), controller, seed=episode_seed(seed, scenario, i),
                            config=config).metrics  # fmt: skip
            rows.append({"setting": scenario, "run": i,
                         "time_to_goal": m.time_to_goal if m.success else m.duration,  # failure: its end
                         "success": m.success, "disagreement": m.disagreement,
                         "yield_time": m.yield_time})  # fmt: skip
    return rows


def all_rows(controller: str, seeds: tuple[int, int], counts: tuple[int, float, int], changes=None) -> list:
    """Point-robot and scene rows of ``controller``; ``counts`` = (runs, run duration s, episodes)."""
    n_runs, duration, n_eps = counts
    return robot_rows(controller, seeds[0], n_runs, duration, changes) + scene_rows(
        controller, seeds[1], n_eps, changes
    )


# ---------------------------------------------------------------------- statistics
def paired_interval(d: np.ndarray) -> tuple[float, float, float]:
    """Mean of the paired differences ``d`` and its 95 % t interval."""
    m = float(np.mean(d))
    if d.size < 2:
        return m, math.nan, math.nan
    half = float(stats.t.ppf(0.975, d.size - 1) * np.std(d, ddof=1) / math.sqrt(d.size))
    return m, m - half, m + half


def paired_ratio(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """``exp(mean(log a - log b))`` with its 95 % t interval (same seeds, positive times)."""
    return tuple(math.exp(x) for x in paired_interval(np.log(a) - np.log(b)))


def column(rows: list[dict[str, Any]], setting: str, key: str) -> np.ndarray:
    sub = sorted((r for r in rows if r["setting"] == setting), key=lambda r: r["run"])
    return np.array([r[key] for r in sub], dtype=float)


def yield_summary(y: np.ndarray) -> dict[str, float]:
    """Geometric mean of the positive yields (s; 0 if none), counts of zeros, NaNs (never) and > 0.5 s."""
    finite = y[np.isfinite(y)]
    pos = finite[finite > 0]
    return {"geomean": float(np.exp(np.mean(np.log(pos)))) if pos.size else 0.0,
            "zeros": int(np.sum(finite <= 0)), "never": int(np.sum(~np.isfinite(y))),
            "late": int(np.sum(finite > AIMS["yield"]))}  # fmt: skip


def analyse(baselines: dict[str, list], mpc: list) -> dict[str, dict[str, Any]]:
    """Per setting: the MPC's paired ratios, disagreement against blending, yield, aims met."""
    out = {}
    for s in SETTINGS:
        t = column(mpc, s, "time_to_goal")
        dis = column(mpc, s, "disagreement")
        blend_dis = column(baselines["blend"], s, "disagreement")
        r = {
            "time": float(np.exp(np.mean(np.log(t)))),
            "vs hindsight": paired_ratio(t, column(baselines["hindsight"], s, "time_to_goal")),
            "vs direct": paired_ratio(t, column(baselines["direct"], s, "time_to_goal")),
            "disagreement": float(np.mean(dis)),
            "blend disagreement": float(np.mean(blend_dis)),
            "minus blend": paired_interval(dis - blend_dis),
            "failures": int(sum(not x["success"] for x in mpc if x["setting"] == s)),
            "n": int(t.size),
        }
        r["disagreement ratio"] = (
            r["disagreement"] / r["blend disagreement"] if r["blend disagreement"] else math.inf
        )
        y = column(mpc, s, "yield_time")
        if s == "point robot":
            y = y[1::2]  # the odd runs change their mind
        r["yield"] = yield_summary(y) if s in ("point robot", "change-of-mind") else None
        r["aims"] = {
            "direct": r["vs direct"][0] <= AIMS["direct"],
            "hindsight": r["vs hindsight"][0] <= AIMS["hindsight"],
            "disagreement": r["minus blend"][0] <= 0.0,
            "yield": r["yield"] is None or r["yield"]["geomean"] <= AIMS["yield"],
        }
        out[s] = r
    return out


def overall(res: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Worst figures over the assisted settings, the yields, and whether every aim holds everywhere."""
    return {
        "worst vs hindsight": max(res[s]["vs hindsight"][0] for s in ASSISTED),
        "worst vs direct": max(res[s]["vs direct"][0] for s in ASSISTED),
        "worst disagreement ratio": max(res[s]["disagreement ratio"] for s in ASSISTED),
        "yield robot": res["point robot"]["yield"]["geomean"],
        "yield scene": res["change-of-mind"]["yield"]["geomean"],
        "yield ok": res["point robot"]["aims"]["yield"] and res["change-of-mind"]["aims"]["yield"],
        "aims in assisted": all(all(res[s]["aims"].values()) for s in ASSISTED),
        "aims everywhere": all(all(r["aims"].values()) for r in res.values()),
        "unlisted vs direct": res["unlisted-goal"]["vs direct"][0],
    }


def pareto(summaries: dict[str, dict[str, Any]]) -> list[str]:
    """Labels of the settings (yields within the aim) no other such setting beats on both worst figures."""
    ok = {k: v for k, v in summaries.items() if v["yield ok"]}
    keys = ("worst vs hindsight", "worst disagreement ratio")
    front = []
    for k, v in ok.items():
        dominated = any(
            all(w[x] <= v[x] for x in keys) and any(w[x] < v[x] for x in keys)
            for j, w in ok.items()
            if j != k
        )
        if not dominated:
            front.append(k)
    return sorted(front, key=lambda k: ok[k]["worst vs hindsight"])


# ---------------------------------------------------------------------- printing
def _ci(x: tuple[float, float, float], digits: int = 2) -> str:
    return f"{x[0]:.{digits}f} [{x[1]:.{digits}f}, {x[2]:.{digits}f}]"


def print_detail(label: str, res: dict[str, dict[str, Any]]) -> None:
    print(f"\n#### {label}\n")
    head = ("setting", "n", "MPC time (s)", "/ hindsight", "/ direct", "disagreement MPC (blend)",
            "MPC - blend (m/s²)", "yield (s)", "fails", "aims d/h/dis/y")  # fmt: skip
    print("| " + " | ".join(head) + " |\n|:--|" + "--:|" * (len(head) - 1))
    for s, r in res.items():
        y = r["yield"]
        ycell = (
            ""
            if y is None
            else f"{y['geomean']:.2f} ({y['zeros']} zero, {y['late']} > 0.5, {y['never']} never)"
        )
        aims = "".join("y" if r["aims"][k] else "-" for k in ("direct", "hindsight", "disagreement", "yield"))
        print(f"| {s} | {r['n']} | {r['time']:.2f} | {_ci(r['vs hindsight'])} | {_ci(r['vs direct'])} | "
              f"{r['disagreement']:.2f} ({r['blend disagreement']:.2f}) | {_ci(r['minus blend'])} | "
              f"{ycell} | {r['failures']} | {aims} |")  # fmt: skip


def print_reference(baselines: dict[str, list]) -> None:
    """Hindsight's own disagreement against blending's and direct's times: the baselines' corner."""
    cells = []
    for s in SETTINGS:
        h, b = (column(baselines[c], s, "disagreement") for c in ("hindsight", "blend"))
        t = paired_ratio(*(column(baselines[c], s, "time_to_goal") for c in ("hindsight", "direct")))
        ratio = f"{np.mean(h) / np.mean(b):.2f}" if np.mean(b) > 0 else "-"
        cells.append(f"{s}: /direct {t[0]:.2f}, dis/blend {ratio}")
    print("\nHindsight assistance itself: " + "; ".join(cells))


def print_summary(summaries: dict[str, dict[str, Any]], results: dict[str, dict[str, Any]]) -> None:
    print("\n### Settings against the aims (point estimates; details with 95 % CIs above)\n")
    cols = [f"/hindsight {s}" for s in SETTINGS]
    head = ("setting", *cols, "worst /direct (assisted)", "worst dis/blend (assisted)",
            "yield robot/scene (s)", "all aims (assisted)", "all aims (all 5)")  # fmt: skip
    print("| " + " | ".join(head) + " |\n|:--|" + "--:|" * (len(head) - 1))
    for k, v in summaries.items():
        cells = [f"{results[k][s]['vs hindsight'][0]:.2f}" for s in SETTINGS]
        print(f"| {k} | " + " | ".join(cells) + f" | {v['worst vs direct']:.2f} | "
              f"{v['worst disagreement ratio']:.2f} | {v['yield robot']:.2f}/{v['yield scene']:.2f} | "
              f"{'yes' if v['aims in assisted'] else 'no'} | "
              f"{'yes' if v['aims everywhere'] else 'no'} |")  # fmt: skip
    front = pareto(summaries)
    print("\n### Pareto front (yield within 0.5 s): worst MPC/hindsight vs worst disagreement MPC/blend, "
          "over point robot, single-goal, two-goal, change-of-mind\n")  # fmt: skip
    for k in front:
        v = summaries[k]
        print(f"- {k}: worst /hindsight {v['worst vs hindsight']:.2f}, worst dis/blend "
              f"{v['worst disagreement ratio']:.2f}, worst /direct {v['worst vs direct']:.2f}")  # fmt: skip


# ---------------------------------------------------------------------- command line
def settings_from(grids: Sequence[str], explicit: Sequence[str]) -> list[dict[str, Any]]:
    """The defaults ({}), then the grid's product, then the explicit settings (duplicates dropped)."""
    axes = []
    for g in grids:
        key, _, values = g.partition("=")
        axes.append([(key, parse_value(v)) for v in values.split(",")])
    out: list[dict[str, Any]] = [{}]
    if axes:
        out += [dict(c) for c in itertools.product(*axes)]
    for s in explicit:
        out.append({k: parse_value(v) for k, v in (item.split("=", 1) for item in s.split())})
    seen, unique = set(), []
    for c in out:
        key = tuple(sorted((k, v) for k, v in c.items() if getattr(MPCConfig(), k) != v))
        if key not in seen:
            seen.add(key)
            unique.append(dict(key))
    for c in unique:
        MPCConfig().replace(**c)  # a bad setting fails here, before any run
    return unique


def cached_baselines(path: Path | None, seeds: tuple[int, int], counts: tuple) -> dict[str, list]:
    """The baselines' rows: read from ``path`` if it holds these seeds and counts, else run (and written)."""
    key = {"seeds": list(seeds), "counts": list(counts)}
    if path is not None and path.exists():
        data = json.loads(path.read_text())
        if data["key"] == key:
            return data["rows"]
    rows = {c: all_rows(c, seeds, counts) for c in BASELINES}
    if path is not None:
        path.write_text(json.dumps({"key": key, "rows": rows}))
    return rows


def saved_rows(paths: Sequence[Path], seeds: tuple[int, int], counts: tuple) -> tuple[dict, dict]:
    """Baselines and MPC rows per setting from ``--save`` files, which must share ``seeds`` and ``counts``."""
    baselines, mpc = None, {}
    for path in paths:
        data = json.loads(path.read_text())
        if data["seeds"] != list(seeds) or data["counts"] != list(counts):
            raise ValidationError(f"--from: {path} holds seeds {data['seeds']} and counts {data['counts']}, "
                                  f"not {list(seeds)} and {list(counts)}")  # fmt: skip
        baselines = data["baselines"] if baselines is None else baselines
        mpc.update(data["mpc"])
    return baselines, mpc


def label(changes: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in changes.items()) or "defaults"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", choices=sorted(SEED_SETS), default="A", help="validation seed set")
    parser.add_argument("--seed", type=int, default=None, help="point-robot seed (overrides --seeds)")
    parser.add_argument("--scene-seed", type=int, default=None, help="scene seed (overrides --seeds)")
    parser.add_argument("--runs", type=int, default=40, help="point-robot runs (half change their mind)")
    parser.add_argument("--episodes", type=int, default=50, help="MuJoCo episodes per scene")
    parser.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...")
    parser.add_argument("--setting", action="append", default=[], metavar='"KEY=V KEY=V"')
    parser.add_argument("--coarse", action="store_true", help="add assist_radius x assist_speed (COARSE)")
    parser.add_argument("--baselines", type=Path, default=None, metavar="JSON",
                        help="reuse the baselines' rows from this file when its seeds and counts match, "
                        "else run them and write it")  # fmt: skip
    parser.add_argument("--save", type=Path, default=None, metavar="JSON", help="write every row here")
    parser.add_argument("--from", dest="saved", type=Path, action="append", default=[], metavar="JSON",
                        help="no runs: tabulate the rows of earlier --save files (same seeds and counts) "
                        "together")  # fmt: skip
    parser.add_argument("--no-detail", action="store_true", help="print only the summary tables")
    parser.add_argument("--smoke", action="store_true", help="4 short runs, 2 episodes, two settings")
    args = parser.parse_args(argv)
    seeds = SEED_SETS[args.seeds]
    seeds = (
        seeds[0] if args.seed is None else args.seed,
        seeds[1] if args.scene_seed is None else args.scene_seed,
    )
    if seeds[0] == REPORTED["seed"] or seeds[1] == REPORTED["scene_seed"]:
        raise ValidationError(f"--seed/--scene-seed: got {seeds}; the README's tables report seed 2024 and "
                              "scene seed 0: sweep on validation seeds only")  # fmt: skip
    grids = list(args.grid)
    if args.coarse:
        grids += [f"{k}=" + ",".join(str(v) for v in vs) for k, vs in COARSE.items()]
    explicit = list(args.setting) + (["assist_radius=inf"] if args.smoke and not grids else [])
    settings = settings_from(grids, explicit)
    counts = (4, 6.0, 2) if args.smoke else (max(2, args.runs), 15.0, max(2, args.episodes))
    start = time.perf_counter()
    if args.saved:
        baselines, runs = saved_rows(args.saved, seeds, counts)
        n_saved = len(args.saved)
        print(f"Validation seeds: point robot {seeds[0]}, scenes {seeds[1]}; rows of {n_saved} earlier runs")
    else:
        baselines = cached_baselines(args.baselines, seeds, counts)
        print(f"Validation seeds: point robot {seeds[0]} ({counts[0]} runs), scenes {seeds[1]} ({counts[2]} "
              f"episodes each); baselines {time.perf_counter() - start:.0f} s wall, one process")  # fmt: skip
        runs = {label(c): c for c in settings}
    results, summaries, mpc_rows = {}, {}, {}
    for k, changes in runs.items():
        t0 = time.perf_counter()
        mpc_rows[k] = changes if args.saved else all_rows("mpc", seeds, counts, changes)
        results[k] = analyse(baselines, mpc_rows[k])
        summaries[k] = overall(results[k])
        if not args.no_detail:
            print_detail(k if args.saved else f"{k} ({time.perf_counter() - t0:.0f} s)", results[k])
    print_reference(baselines)
    print_summary(summaries, results)
    print(f"\n{len(runs)} settings, {time.perf_counter() - start:.0f} s wall in all")
    if args.save is not None:
        args.save.write_text(
            json.dumps({"seeds": seeds, "counts": counts, "baselines": baselines, "mpc": mpc_rows})
        )
    return {
        "seeds": seeds,
        "results": results,
        "summaries": summaries,
        "baselines": baselines,
        "mpc": mpc_rows,
    }


if __name__ == "__main__":
    main()
