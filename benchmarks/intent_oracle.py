"""Where the shared controllers' time to goal goes: goal inference, design, or the robot's limits.

The MPC and hindsight assistance both read the online belief, so both pay for the goal
inference's latency and errors. To separate that from the controllers' design and from what
the limits allow, every episode is run in five ways on the same seeds:

- ``direct``, ``hindsight``, ``mpc``: the controllers as they are, on the online belief. These
  are the runs of ``examples/assist_point_robot.py`` (its ``run``, same seeds) and of
  ``psychic experiment`` (``run_episode`` on ``episode_seed(seed, scenario, i)``), so with the
  default seeds and counts they reproduce those figures; the script checks that it does.
- ``hindsight*``, ``mpc*``: the same controllers told the operator's TRUE intent.
  :class:`TrueIntent` wraps a controller and replaces the belief's ``goal``, ``goal_index`` and
  ``goal_probs`` by the simulated operator's intended goal (one-hot) at every step; everything
  else (the operator model, jumps, settledness, velocity) stays as inferred. The intent is the
  one that governs the operator's coming step: the wrapper lets the hand process judge the robot
  position the loop is about to show it (``HandProcess.observe(p)``, the very call the hand's
  next ``step`` makes with the same ``p``, so the operator's course is unchanged: direct
  teleoperation wrapped is bitwise the same episode). An unlisted goal (the ``unlisted-goal``
  scene) is told as if it were one more known goal, index K, with probability 1.
- ``bound``: the least time to goal the limits allow from the start, knowing the goal at
  t = 0 and ignoring the operator: a time-optimal command sequence under the speed,
  acceleration and jerk limits, with success scored as the tasks score it (within the success
  radius for 0.1 s; for pick and place, grasp, place slowly and release). See
  ``benchmarks/limits_bound.py``; the MuJoCo scenes' radius gets 2 mm for the physics' deviation
  from the double integrator (at most 1 mm accumulated).

Times are geometric means with 95 % t intervals (log scale; ``psychic._stats``); a failed
episode counts at its end, as the experiment counts it. Ratios are paired (same seeds):
``exp(mean(log a - log b))`` with its t interval. The decomposition, from the geometric means:
the share of a controller's time above the bound, ``1 - B / T``, and the share of that excess
the true intent removes, ``(T - T*) / (T - B)``.

    python benchmarks/intent_oracle.py                 # 40 point-robot runs, 50 episodes per scene
    python benchmarks/intent_oracle.py --smoke         # 4 runs, 2 episodes per scene
    python benchmarks/intent_oracle.py --seed 7 --scene-seed 3000   # validation seeds
    python benchmarks/intent_oracle.py --seed 7 --scene-seed 3000 --mpc-config assist_radius=inf

``--mpc-config KEY=VALUE`` runs ``mpc`` and ``mpc*`` with MPCConfig settings other than the
defaults: for analyses of a design change, on validation seeds (never the ones reported).
The operator-robot disagreement (m/s², as the example and the experiment define it) is printed
beside, since a faster controller can buy its speed with it.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from psychic.control import MPCConfig, SharedControlMPC
from psychic.sim import SCENE_NAMES, SimulatedOperator, make_scene, run_episode, scene_config
from psychic.sim.experiment import episode_seed

import psychic
from psychic._stats import geometric_summary

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("direct", "hindsight", "mpc", "hindsight*", "mpc*")
#: Figures the default runs reproduce (README): the point-robot example (seed 2024, 40 runs)
#: and ``psychic experiment --episodes 50`` (seed 0); direct, hindsight, MPC time to goal (s).
PUBLISHED = {
    "point robot": (2.60, 1.74, 1.61),
    "single-goal": (1.91, 1.29, 1.19),
    "two-goal": (6.48, 3.96, 3.84),
    "change-of-mind": (3.10, 1.96, 2.05),
    "unlisted-goal": (1.82, 1.82, 1.72),
}
AIM = 0.85  # the aim: the MPC at most 85 % of the better baseline's time to goal
SCENE_MARGIN = 2e-3  # m added to the scenes' success radius (physics vs the double integrator)


def load(relative: str, name: str) -> Any:
    """A script of this repository (``examples/...``, ``benchmarks/...``) as a module."""
    spec = importlib.util.spec_from_file_location(name, ROOT / relative)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


limits_bound = load("benchmarks/limits_bound.py", "intent_oracle_limits_bound")
true_intent = load("benchmarks/true_intent.py", "intent_oracle_true_intent")
TrueIntent, told, told_controller, noting = (
    true_intent.TrueIntent, true_intent.told, true_intent.told_controller, true_intent.noting
)  # fmt: skip


def reconfigured(changes: dict[str, Any], then: Any = None) -> Any:
    """A ``wrap`` hook that rebuilds the example's MPC with ``changes`` to its config (then ``then``)."""

    def wrap(ctrl: Any, hand: psychic.HandProcess) -> Any:
        ctrl = SharedControlMPC(ctrl.model, ctrl.config.replace(**changes))
        return ctrl if then is None else then(ctrl, hand)

    return wrap


def point_robot_rows(
    seed: int, n_runs: int, duration: float, mpc_config: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Every variant on the point-robot example's runs ``[seed, i]``, with each run's bound."""
    ex = load("examples/assist_point_robot.py", "intent_oracle_example")
    config = ex.MPCConfig()
    hold = round(ex.HOLD_S / ex.DT)
    bounds: dict[tuple, tuple[float, float]] = {}
    rows = []
    for i in range(n_runs):
        hands: list = []
        wraps = {"direct": noting(hands), "hindsight*": told, "mpc*": told}  # direct: the example's run
        if mpc_config:
            wraps["mpc"], wraps["mpc*"] = reconfigured(mpc_config), reconfigured(mpc_config, told)
        for variant in VARIANTS:
            wrap = wraps.get(variant)
            r = ex.run(variant.rstrip("*"), seed, i, duration, wrap=wrap)
            setting = "change-of-mind" if i % 2 else "single-goal"
            rows.append({"setting": setting, "run": i, "variant": variant, "time_to_goal": r["time_to_goal"],
                         "success": bool(r["success"]), "disagreement": r["disagreement"]})  # fmt: skip
        hand = hands[0]
        key = (tuple(hand.start), hand.goal_sequence[-1])
        if key not in bounds:
            goal = hand.goals[hand.goal_sequence[-1]]
            bounds[key] = tuple(
                limits_bound.reach_bound(hand.start, goal, config, radius=ex.REACH_TOL, hold_steps=hold,
                                         jerk=jerk).time
                for jerk in (True, False)
            )  # fmt: skip
        for jerk, value in zip((True, False), bounds[key], strict=True):
            rows.append({"setting": setting, "run": i, "variant": "bound" if jerk else "bound (no jerk)",
                         "time_to_goal": value, "success": True})  # fmt: skip
    return rows


def scene_bound(scene: Any, *, jerk: bool = True) -> float:
    """The limits' least time to goal (s) in ``scene`` (module docstring)."""
    cfg = scene_config(scene)
    goals = scene.operator_goals[list(scene.targets)]
    radius = scene.reach_tol + SCENE_MARGIN
    if scene.task == "pick-place":
        b = limits_bound.pick_place_bound(
            scene.start, goals[0], goals[1], cfg, radius=radius, release_speed=0.1 + SCENE_MARGIN, jerk=jerk
        )
    else:
        b = limits_bound.reach_bound(scene.start, goals[-1], cfg, radius=radius, jerk=jerk)
    return b.time


def scene_episode(scenario: str, variant: str, seed: int, config: Any = None) -> Any:
    """One episode of ``psychic experiment`` (the same call), or its true-intent twin."""
    scene = make_scene(scenario)
    operator = SimulatedOperator("jdd")
    if variant.endswith("*"):
        return run_episode(scene, operator, told_controller(variant[:-1], scene, operator, config), seed=seed)
    return run_episode(scene, operator, variant, seed=seed, config=config)


def scene_rows(
    seed: int, n_episodes: int, scenarios: Sequence[str] = SCENE_NAMES, mpc_config: dict | None = None
) -> list[dict[str, Any]]:
    changed = MPCConfig().replace(**mpc_config) if mpc_config else None
    rows = []
    for scenario in scenarios:
        scene = make_scene(scenario)
        bound = {"bound": scene_bound(scene), "bound (no jerk)": scene_bound(scene, jerk=False)}
        for i in range(n_episodes):
            s = episode_seed(seed, scenario, i)
            for variant in VARIANTS:
                config = changed if variant.startswith("mpc") else None
                m = scene_episode(scenario, variant, s, config).metrics
                ttg = m.time_to_goal if m.success else m.duration  # a failure counts at its end
                rows.append({"setting": scenario, "run": i, "variant": variant, "time_to_goal": ttg,
                             "success": m.success, "disagreement": m.disagreement})  # fmt: skip
            for variant, value in bound.items():
                rows.append({"setting": scenario, "run": i, "variant": variant, "time_to_goal": value,
                             "success": True})  # fmt: skip
    return rows


# ---------------------------------------------------------------------- the tables
def _summary(values: np.ndarray) -> tuple[float, float, float]:
    """Geometric mean and its 95 % t interval (``psychic._stats.geometric_summary``)."""
    import pandas as pd

    r = geometric_summary(pd.DataFrame({"x": values}), "x", [], level=0.95)
    return float(r["geomean"].iloc[0]), float(r["ci_low"].iloc[0]), float(r["ci_high"].iloc[0])


def _times(df: Any, setting: str, variant: str) -> np.ndarray:
    sub = df[(df.setting == setting) & (df.variant == variant)].sort_values("run")
    return sub["time_to_goal"].to_numpy(dtype=float)


def _fmt(s: tuple[float, float, float]) -> str:
    return f"{s[0]:.3g} [{s[1]:.3g}, {s[2]:.3g}]"


def analyse(df: Any, settings: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per setting: geometric means (with CIs), paired ratios and the decomposition."""
    out = {}
    for setting in settings:
        t = {v: _summary(_times(df, setting, v)) for v in (*VARIANTS, "bound", "bound (no jerk)")}
        pairs = {
            "mpc/hindsight": ("mpc", "hindsight"), "mpc*/hindsight*": ("mpc*", "hindsight*"),
            "hindsight/bound": ("hindsight", "bound"), "mpc/bound": ("mpc", "bound"),
            "hindsight*/bound": ("hindsight*", "bound"), "mpc*/bound": ("mpc*", "bound"),
            "hindsight*/hindsight": ("hindsight*", "hindsight"), "mpc*/mpc": ("mpc*", "mpc"),
        }  # fmt: skip
        ratios = {k: _summary(_times(df, setting, a) / _times(df, setting, b)) for k, (a, b) in pairs.items()}
        b = t["bound"][0]
        decomposition = {}
        for c in ("hindsight", "mpc"):
            on, told = t[c][0], t[f"{c}*"][0]
            decomposition[c] = {"above bound": 1.0 - b / on, "removed by true intent": (on - told) / (on - b)}
        target = AIM * t["hindsight"][0]
        sub = df[df.setting == setting]
        fails = {v: int((~sub[sub.variant == v]["success"]).sum()) for v in VARIANTS}
        agree = {v: float(sub[sub.variant == v]["disagreement"].mean()) for v in VARIANTS}
        out[setting] = {"times": t, "ratios": ratios, "decomposition": decomposition, "target": target,
                        "failures": fails, "n": len(_times(df, setting, "mpc")),
                        "disagreement": agree}  # fmt: skip
    return out


def print_tables(res: dict[str, dict[str, Any]]) -> None:
    head = ["setting", "n", *VARIANTS, "bound", "bound (no jerk)", "failures d/h/m/h*/m*",
            "disagreement h/m/h*/m* (m/s²)"]  # fmt: skip
    print("### Time to goal (s), geometric mean [95 % CI]; * = told the true intent\n")
    print("| " + " | ".join(head) + " |\n|" + "|".join([":--"] + ["--:"] * (len(head) - 1)) + "|")
    for s, r in res.items():
        cells = [_fmt(r["times"][v]) for v in (*VARIANTS, "bound", "bound (no jerk)")]
        fails = "/".join(map(str, r["failures"].values()))
        agree = "/".join(f"{r['disagreement'][v]:.2f}" for v in VARIANTS[1:])
        print(f"| {s} | {r['n']} | " + " | ".join(cells) + f" | {fails} | {agree} |")
    keys = list(next(iter(res.values()))["ratios"])
    print("\n### Paired ratios of time to goal (geometric mean [95 % CI], same seeds)\n")
    print("| setting | " + " | ".join(keys) + " |\n|:--|" + "--:|" * len(keys))
    for s, r in res.items():
        print(f"| {s} | " + " | ".join(_fmt(r["ratios"][k]) for k in keys) + " |")
    print("\n### Decomposition (from the geometric means; B = the limits' bound)\n")
    head = ["setting", "hindsight: share above B", "of it removed by true intent", "MPC: share above B",
            "of it removed by true intent", "aim: 0.85 x hindsight (s)", "B / aim", "MPC* / aim"]  # fmt: skip
    print("| " + " | ".join(head) + " |\n|:--|" + "--:|" * (len(head) - 1))
    for s, r in res.items():
        d, aim = r["decomposition"], r["target"]
        parts = ("above bound", "removed by true intent")
        cells = [f"{d[c][k]:.0%}" for c in ("hindsight", "mpc") for k in parts]
        cells += [f"{aim:.3g}", f"{r['times']['bound'][0] / aim:.2f}", f"{r['times']['mpc*'][0] / aim:.2f}"]
        print(f"| {s} | " + " | ".join(cells) + " |")


def check_published(res: dict[str, dict[str, Any]]) -> bool:
    """Whether direct, hindsight and MPC reproduce ``PUBLISHED`` (to the printed 3 figures)."""
    ok = True
    for s, published in PUBLISHED.items():
        if s not in res:
            continue
        ours = tuple(res[s]["times"][v][0] for v in ("direct", "hindsight", "mpc"))
        same = all(round(a, 2) == b for a, b in zip(ours, published, strict=True))
        ok &= same
        verdict = "reproduced" if same else "DIFFERENT"
        print(f"{s}: direct/hindsight/MPC {' / '.join(f'{a:.2f}' for a in ours)} s; published "
              f"{' / '.join(f'{b:.2f}' for b in published)} s: {verdict}")  # fmt: skip
    return ok


def parse_value(text: str) -> Any:
    """A command-line setting's value: a bool, an int, a float (``inf`` too), a colon-separated
    tuple, else the text."""
    if ":" in text:
        return tuple(parse_value(t) for t in text.split(":"))
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    import pandas as pd

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=40, help="point-robot runs (half change their mind)")
    parser.add_argument("--episodes", type=int, default=50, help="MuJoCo episodes per scene")
    parser.add_argument("--seed", type=int, default=2024, help="the point-robot example's seed")
    parser.add_argument("--scene-seed", type=int, default=0, help="the experiment's seed (episode_seed)")
    parser.add_argument("--only", choices=("robot", "scenes"), default=None)
    parser.add_argument("--mpc-config", action="append", default=[], metavar="KEY=VALUE",
                        help="an MPCConfig setting for mpc, mpc* (not the defaults; repeatable)")  # fmt: skip
    parser.add_argument("--smoke", action="store_true", help="4 short runs and 2 episodes per scene")
    args = parser.parse_args(argv)
    n_runs, duration, n_eps = (4, 6.0, 2) if args.smoke else (max(2, args.runs), 15.0, max(2, args.episodes))
    changes = {k: parse_value(v) for k, v in (item.split("=", 1) for item in args.mpc_config)}
    MPCConfig().replace(**changes)  # a bad setting fails here, before any run
    start = time.perf_counter()
    rows = []
    if args.only != "scenes":
        robot = point_robot_rows(args.seed, n_runs, duration, changes)
        for r in robot:
            r["setting"] = f"robot: {r['setting']}"
        rows += robot + [{**r, "setting": "point robot"} for r in robot]
    if args.only != "robot":
        rows += scene_rows(args.scene_seed, n_eps, mpc_config=changes)
    df = pd.DataFrame(rows)
    settings = list(dict.fromkeys(df["setting"]))
    res = analyse(df, settings)
    print(f"point robot: {n_runs} runs, seed {args.seed}; scenes: {n_eps} episodes each, seed "
          f"{args.scene_seed}; {time.perf_counter() - start:.0f} s wall, one process")  # fmt: skip
    print(f"MPC settings changed from the defaults: {changes}\n" if changes else "")
    print_tables(res)
    published_args = not args.smoke and not changes
    published_args &= (args.seed, n_runs, args.scene_seed, n_eps) == (2024, 40, 0, 50)
    print()
    if published_args:
        reproduced = check_published(res)
    else:
        reproduced = None
        print("Not the published seeds and counts: no comparison with the published figures.")
    return {"results": res, "reproduced": reproduced, "rows": df}


if __name__ == "__main__":
    main()
