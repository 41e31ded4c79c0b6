"""Shared control of a point robot: every controller of psychic.control against one simulated operator.

A double-integrator robot (exact zero-order-hold steps of 50 ms, no physics engine) is steered by
a simulated operator: a jump-drift-diffusion hand (``psychic.HandProcess``) that looks at the
*robot* and moves so as to bring the robot to its intended goal (``seen`` = the robot's
position), with hesitations, jumps and, in every second run, a change of mind half-way to the
first goal. Online inference (``psychic.OnlineInference``, det mode over the three known goals)
turns the hand samples into beliefs, and each controller turns robot state, hand and belief into
an acceleration. Every controller meets the same operators (same seeds, same noise).

Per run: time to goal (the robot held within 3 cm of the final goal for 0.1 s; a run that never
gets there counts at its end: 3 s after the operator's scenario is over, or 15 s), path length,
operator-robot disagreement (the RMS difference between the applied acceleration and the
operator's own command, what direct teleoperation would apply from the same state and hand)
and, after a change of mind, the yield time: seconds from the operator's switch until the
command no longer assists toward the abandoned goal (its assisted goal, the one it pulls toward
most, is another or none).
The table gives geometric means with 95 % t intervals on the log scale (of the positive values:
a yield of 0, nothing assisted toward the abandoned goal at the switch, is counted beside);
disagreement (zero for direct teleoperation) gets the arithmetic mean and its t interval. The
seeds are this example's own (``--seed``, run i uses ``[seed, i]``), not those the MPC's
defaults were tuned on.

    python examples/assist_point_robot.py            # 40 runs per controller
    python examples/assist_point_robot.py --smoke    # 4 short runs, as the tests run it
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence

import numpy as np
from psychic.control import DirectTeleop, HindsightAssistance, MPCConfig, PolicyBlending, SharedControlMPC
from scipy import stats

import psychic
from psychic.operator_params import draw_cohort_operator

CONTROLLERS = ("direct", "blend", "hindsight", "mpc")
DT = 0.05
REACH_TOL = 0.03  # m
HOLD_S = 0.1
GIVE_UP_S = 3.0  # s simulated after the operator's scenario is over


def draw_params(rng: np.random.Generator) -> psychic.OperatorParams:
    """An operator drawn about the cohort's medians (lognormal rates and sizes, uniform timing)."""
    return psychic.OperatorParams.make(3, **draw_cohort_operator(rng))


def make_controller(name: str, config: MPCConfig, goals: np.ndarray, model):
    if name == "direct":
        return DirectTeleop(config)
    if name == "blend":
        return PolicyBlending(config)
    if name == "hindsight":
        return HindsightAssistance(config, goals)
    return SharedControlMPC(model, config)


def run(
    name: str, seed: int, index: int, duration: float, *, wrap: Callable | None = None
) -> dict[str, float]:
    """One closed-loop run of controller ``name``; the operator is drawn from ``[seed, index]``.

    ``wrap(controller, hand)``, when given, is called once with the controller (built at the
    first belief) and the run's ``psychic.HandProcess``, and the controller it returns is the
    one stepped: for analyses that change what the controller sees (benchmarks/intent_oracle.py
    hands it the operator's true intent) without a copy of this loop.
    """
    goals = psychic.default_goals(3)
    config = MPCConfig()
    draw, noise = np.random.default_rng([seed, index]).spawn(2)
    scenario = "change-of-mind" if index % 2 else "single-goal"
    hand = psychic.HandProcess(draw_params(draw), goals, scenario=scenario, rng=noise)
    inference = psychic.OnlineInference(DT, goals, mode="det")
    shadow = DirectTeleop(config)  # the operator's own command, for the disagreement
    p, v = hand.x.copy(), np.zeros(3)
    final = goals[hand.goal_sequence[-1]]
    ctrl, near_since, reached, done_at = None, None, math.nan, None
    path = 0.0
    diffs = []
    old_goal, switch_t, yield_t = None, math.nan, math.nan
    n_steps = round(duration / DT)
    for k in range(n_steps):
        t = k * DT
        sample = hand.x.copy()
        belief = inference.update(t, sample)
        if ctrl is None:
            ctrl = make_controller(name, config, goals, belief.model)
            if wrap is not None:
                ctrl = wrap(ctrl, hand)
        state = np.concatenate([p, v])
        cmd = ctrl.step(state, sample, belief, t)
        ref = shadow.step(state, sample, None, t, hand_t=t)
        diffs.append(float(np.sum((cmd.u - ref.u) ** 2)))
        first = goals[hand.goal_sequence[0]]
        toward_first = cmd.goal is not None and cmd.alpha > 0 and np.allclose(cmd.goal, first, atol=1e-3)
        if old_goal is not None and math.isnan(yield_t) and not toward_first:
            yield_t = t - switch_t
        step = hand.step(DT, seen=p)
        if old_goal is None and scenario == "change-of-mind" and hand.stage == 1:
            # the operator decided at the start of this step, seeing the robot at time t; a
            # command that was not assisting toward the first goal then has nothing to yield
            old_goal, switch_t = first, t
            if not toward_first:
                yield_t = 0.0
        p_next = p + v * DT + 0.5 * DT**2 * cmd.u
        v = v + cmd.u * DT
        path += float(np.linalg.norm(p_next - p))
        p = p_next
        if np.linalg.norm(p - final) < REACH_TOL and (scenario == "single-goal" or hand.stage == 1):
            near_since = t + DT if near_since is None else near_since
            if t + DT - near_since >= HOLD_S - 1e-9:
                reached = t + DT
                break
        else:
            near_since = None
        if step.done and done_at is None:
            done_at = t + DT
        if done_at is not None and t + DT >= done_at + GIVE_UP_S - 1e-9:
            break  # the operator finished long ago; the robot never got there
    end = (k + 1) * DT
    return {
        "time_to_goal": reached if math.isfinite(reached) else end,
        "success": math.isfinite(reached),
        "path_length": path,
        "disagreement": math.sqrt(np.mean(diffs)),
        "yield_time": yield_t,
    }


def _interval(values: np.ndarray, geometric: bool) -> tuple[float, float, float]:
    x = np.log(values) if geometric else values
    m = float(x.mean())
    half = math.nan
    if x.size > 1:
        half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    lo, hi = m - half, m + half
    return (math.exp(m), math.exp(lo), math.exp(hi)) if geometric else (m, lo, hi)


def _cell(values: list[float], geometric: bool) -> str:
    x = np.array([v for v in values if math.isfinite(v)])
    if x.size == 0:
        return "—"
    zeros = int(np.sum(x <= 0)) if geometric else 0
    if zeros == x.size:
        return "0 (all)"
    m, lo, hi = _interval(x[x > 0] if geometric else x, geometric)
    note = f" ({zeros} of {x.size} are 0)" if zeros else ""
    return f"{m:.3g} [{lo:.3g}, {hi:.3g}]{note}"


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=40, help="runs per controller (half change their mind)")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--smoke", action="store_true", help="4 runs of at most 6 s, for the tests")
    args = parser.parse_args(argv)
    n_runs, duration = (4, 6.0) if args.smoke else (max(2, args.runs), 15.0)
    start = time.perf_counter()
    rows = {c: [run(c, args.seed, i, duration) for i in range(n_runs)] for c in CONTROLLERS}
    wall = time.perf_counter() - start
    print(f"{n_runs} runs per controller ({n_runs // 2} with a change of mind), seed {args.seed}, "
          f"{wall:.0f} s wall")  # fmt: skip
    print("geometric means [95 % CI]; disagreement: arithmetic mean [95 % CI]\n")
    head = ("controller", "success", "time to goal (s)", "path (m)", "disagreement (m/s²)", "yield (s)")
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join([":--"] + ["--:"] * (len(head) - 1)) + "|")
    out = {}
    for c, rs in rows.items():
        col = {key: [r[key] for r in rs] for key in rs[0]}
        cells = [
            f"{np.mean(col['success']):.0%}",
            _cell(col["time_to_goal"], True),
            _cell(col["path_length"], True),
            _cell(col["disagreement"], False),
            _cell(col["yield_time"], True),
        ]
        print(f"| {c} | " + " | ".join(cells) + " |")
        ttg = np.array(col["time_to_goal"])
        yields = np.array([y for y in col["yield_time"] if math.isfinite(y)])
        out[c] = {
            "success": float(np.mean(col["success"])),
            "time_to_goal": float(np.exp(np.mean(np.log(ttg)))),
            "disagreement": float(np.mean(col["disagreement"])),
            "yield_time": float(np.mean(yields)) if yields.size else math.nan,
        }
    best = min(out["blend"]["time_to_goal"], out["hindsight"]["time_to_goal"])
    mpc = out["mpc"]["time_to_goal"]
    print(f"\nMPC time to goal / direct teleoperation = {mpc / out['direct']['time_to_goal']:.2f}; "
          f"/ the better baseline = {mpc / best:.2f}")  # fmt: skip
    return out


if __name__ == "__main__":
    main()
