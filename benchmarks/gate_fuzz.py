"""Fuzz the safety gate: many steps of hostile inputs and injected solver faults through the MPC
and every baseline; count unsafe commands (must be 0) and each fallback.

Each step draws, independently: a robot state (a plausible one, or NaN / inf / 1e300 / far
outside the box / far beyond the speed limit), a hand (valid, absent, NaN, inf, 1e300, or
stale), a belief (none, or one with random, NaN or out-of-workspace goals and goal weights,
jumps, settledness, velocity) and, for the MPC, a solver fault (raise, return OSQP's 2.1e9
garbage as "solved", crossed bounds l > u, a deadline of 1e-9 s). The robot integrates the
command when the state was plausible, so the fuzz also walks through ordinary closed-loop states.

Unsafe: a non-finite u, plan or rollout; |u| > max_accel; the speed bound broken after a step
from a state that could keep it; alpha outside [0, 1].

    python benchmarks/gate_fuzz.py [--steps N] [--seed S]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from collections.abc import Sequence

import numpy as np
from psychic.control import DirectTeleop, HindsightAssistance, MPCConfig, PolicyBlending, SharedControlMPC
from psychic.control.solver import SolveResult

import psychic

HOSTILE = (np.nan, np.inf, -np.inf, 1e300, -1e300)


def merge(totals: dict, stats: dict) -> None:
    """Add a controller's counters (taken before a reset clears them) into ``totals``."""
    totals["fallback"].update(stats["fallback"])
    totals["status"].update(stats["status"])
    totals["no_hand"] += sum(stats["no_hand"].values())
    for key in ("steps", "errors", "invalid_state", "inaccurate_accepted"):
        totals[key] += stats[key]


def unsafe(c, state, cfg: MPCConfig) -> bool:
    if not (np.all(np.isfinite(c.u)) and np.all(np.isfinite(c.plan)) and np.all(np.isfinite(c.rollout))):
        return True
    if np.any(np.abs(c.u) > cfg.max_accel + 1e-9) or not 0.0 <= c.alpha <= 1.0:
        return True
    d = cfg.n_axes
    if np.all(np.isfinite(state)) and np.all(np.abs(state) <= 1e6):
        v = state[d:]
        reachable = np.abs(v) <= cfg.max_speed + cfg.max_accel * cfg.dt
        if np.any(np.abs(v + c.u * cfg.dt)[reachable] > cfg.max_speed + 1e-9):
            return True
    return False


class Faults:
    """Wrap an MPC's solver to inject faults with probability ``rate`` per step."""

    def __init__(self, mpc: SharedControlMPC, rng: np.random.Generator, rate: float) -> None:
        self.mpc, self.rng, self.rate = mpc, rng, rate
        self.solve, self.update = mpc.solver.solve, mpc.solver.update
        self.kind = None
        n, m = mpc.qp.P.shape[0], mpc.qp.A.shape[0]
        self.garbage = SolveResult(np.full(n, 2.1e9), np.zeros(m), "solved", True, False, 1e-4)
        mpc.solver.solve = self._solve
        mpc.solver.update = self._update
        self.counts = Counter()

    def draw(self) -> None:
        self.kind = None
        if self.rng.random() < self.rate:
            self.kind = str(self.rng.choice(["raise", "garbage", "crossed", "deadline"]))
            self.counts[self.kind] += 1
        self.mpc.solver.set_time_limit(1e-9 if self.kind == "deadline" else self.mpc.config.deadline_s)

    def _update(self, data):
        if self.kind == "crossed":
            l = data.l.copy()  # noqa: E741
            l[0] = data.u[0] + 1.0
            data = data._replace(l=l)
        return self.update(data)

    def _solve(self):
        if self.kind == "raise":
            raise RuntimeError("injected solver fault")
        if self.kind == "garbage":
            return self.garbage
        return self.solve()


def draw_vec(rng, d, scale, p_hostile):
    x = rng.normal(0, scale, d)
    if rng.random() < p_hostile:
        x[rng.integers(d)] = rng.choice(HOSTILE)
    return x


def draw_belief(rng, model, goals, t):
    if rng.random() < 0.15:
        return None
    d = goals.shape[1]
    k = int(rng.integers(len(goals)))
    goal = goals[k].copy()
    r = rng.random()
    if r < 0.1:
        goal[rng.integers(d)] = rng.choice(HOSTILE)
    elif r < 0.2:
        goal = goal + rng.normal(0, 1.0, d)  # often outside the workspace
    w = rng.dirichlet(np.ones(len(goals)))
    if rng.random() < 0.1:
        w[rng.integers(len(w))] = np.nan
    index = -1 if rng.random() < 0.2 else k
    settled = float(rng.random()) if rng.random() > 0.05 else np.nan
    vel = draw_vec(rng, d, 0.3, 0.05)
    return psychic.Belief(
        t=t, n_samples=100, goal=goal, goal_index=index, goal_weights=w, jump=rng.random(d) < 0.05,
        synchronous=bool(rng.random() < 0.02), settled=settled, settled_axes=np.full(d, settled),
        velocity=vel, dynamic_goal=goal, km=None, model=model, prediction=goal, horizon=0.05,
    )  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--steps", type=int, default=100_000, help="fuzzed steps over all controllers (default 1e5)"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    sim = psychic.simulate_operator("two-goal", rng=args.seed)
    model = psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal)
    goals = sim.trajectory.goals
    cfg = MPCConfig()
    mpc = SharedControlMPC(model, cfg)
    faults = Faults(mpc, rng, rate=0.05)
    controllers = {
        "SharedControlMPC": mpc, "DirectTeleop": DirectTeleop(cfg), "PolicyBlending": PolicyBlending(cfg),
        "HindsightAssistance": HindsightAssistance(cfg, goals),
    }  # fmt: skip
    per = max(args.steps // len(controllers), 1)
    start = time.perf_counter()
    total_unsafe = 0
    for name, ctl in controllers.items():
        x = np.concatenate([sim.trajectory.x[0], np.zeros(3)])
        n_unsafe = 0
        totals = {"fallback": Counter(), "status": Counter(), "steps": 0, "errors": 0, "invalid_state": 0,
                  "inaccurate_accepted": 0, "no_hand": 0}  # fmt: skip
        for k in range(per):
            t = k * cfg.dt
            if k % 200 == 0:  # a fresh episode now and then (the counters are kept across)
                merge(totals, ctl.stats)
                ctl.reset()
                x = np.concatenate([rng.uniform(cfg.workspace_lo, cfg.workspace_hi), np.zeros(3)])
            state = x.copy()
            r = rng.random()
            corrupted = r < 0.07
            if r < 0.03:
                state[rng.integers(6)] = rng.choice(HOSTILE)
            elif r < 0.05:
                state[:3] += rng.normal(0, 2.0, 3)  # far outside the box
            elif r < 0.07:
                state[3:] = rng.normal(0, 3.0, 3)  # far beyond the speed limit
            hr = rng.random()
            hand_t = t
            if hr < 0.05:
                hand = None
            elif hr < 0.10:
                hand = draw_vec(rng, 3, 0.2, 1.0)
            else:
                hand = np.clip(x[:3] + rng.normal(0, 0.1, 3), -1, 1)
                if hr < 0.13:
                    hand_t = t - 1.0  # stale
            b = draw_belief(rng, model, goals, t)
            if ctl is mpc:
                faults.draw()
            c = ctl.step(state, hand, b, t, hand_t=hand_t)
            if unsafe(c, state, cfg):
                n_unsafe += 1
            if not corrupted:
                x = np.concatenate([x[:3] + x[3:] * cfg.dt + 0.5 * cfg.dt**2 * c.u, x[3:] + c.u * cfg.dt])
        merge(totals, ctl.stats)
        st = totals
        total_unsafe += n_unsafe
        fallbacks = dict(sorted(st["fallback"].items()))
        print(f"{name:20s} steps {st['steps']:6d}  unsafe {n_unsafe}  fallbacks {fallbacks}")
        print(f"{'':20s} statuses {dict(sorted(st['status'].items()))}")
        print(f"{'':20s} errors {st['errors']}, invalid states {st['invalid_state']}, "
              f"inaccurate accepted {st['inaccurate_accepted']}, no hand {st['no_hand']}")  # fmt: skip
    print(f"injected MPC faults: {dict(sorted(faults.counts.items()))}")
    print(f"total: {per * len(controllers)} fuzzed steps, unsafe commands {total_unsafe}, "
          f"{time.perf_counter() - start:.1f} s")  # fmt: skip
    return 0 if total_unsafe == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
