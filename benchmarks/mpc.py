"""Per-step cost of the shared-control MPC beside CasADi Opti + IPOPT, casadi.conic("osqp") and
do-mpc (when installed), all on the same problems.

One closed loop (N = 20, D = 3, the default MPCConfig): a double-integrator robot driven by
``SharedControlMPC`` from a simulated 'change-of-mind' hand (20 Hz) and its online beliefs.
Ours is the wall time of each ``step`` call (input checks, rollout, trust, arbitration,
reference, QP values, OSQP update and solve, gate, the Command), with OSQP's own run time inside
it, beside the same loop with ``fixed_hessian=False`` (the goal and tracking weights in ``P``:
OSQP refactorises whenever alpha changes). The beliefs are computed before the loop, their
deferred fields (the online model snapshot) read: that is the inference's cost. The peers then
solve the same sequence of problems (the same state, rollout target, weights, alpha and goal per
step) in the same run:

- **Opti + IPOPT**: the MPC written as a CasADi Opti problem (parameters set per step,
  warm-started from the previous solution), ``opti.solve()`` timed;
- **conic("osqp")**: CasADi's OSQP interface on our QP matrices, the call timed;
- **do-mpc**: a discrete-time do-mpc model and MPC (IPOPT), ``make_step`` timed.

Each peer's plan is compared with ours (max |difference| of the planned positions).

The host's speed varies (other work on the machine preempts the process and competes for its
caches), so our closed loop is run ``--repeats`` times (5); the steps give the same commands
bit for bit each time. Two sets of figures are printed: over every step of every repeat, and
per step the fastest of its repeats (with OSQP's time of that same call): the step's own cost
with the interference taken out, as timeit takes the minimum of its repeats. The peers'
ratios are to every step of every repeat (the slower figure of ours).

    python benchmarks/mpc.py [--steps N] [--repeats R] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Sequence

import numpy as np
from psychic.control import MPCConfig, SharedControlMPC

import psychic


def record_loop(n_steps: int, seed: int = 3, repeats: int = 1, **config):
    """Run our MPC in closed loop ``repeats`` times; return its step and OSQP times (repeats, n)
    and the per-step problems (of the first run: every run gives the same commands)."""
    sim = psychic.simulate_operator("change-of-mind", rng=seed, duration=n_steps * 0.05 + 0.05)
    traj = sim.trajectory
    oi = psychic.OnlineInference(0.05, goals=traj.goals, mode="det")
    beliefs = [oi.update(t, x) for t, x in zip(traj.t, traj.x, strict=True)]
    for b in beliefs:  # the online model snapshot is built when first read: inference's cost, not ours
        b.model  # noqa: B018
    model = psychic.SindyOperator().fit(traj, sim.truth.goal)
    cfg = MPCConfig(**config)
    mpc = SharedControlMPC(model, cfg)
    steps, osqp_ts, commands = [], [], []
    for r in range(repeats):
        mpc.reset()
        x = np.concatenate([traj.x[0], np.zeros(3)])
        step, osqp_t, plans, probs, px, us = [], [], [], [], [], []
        for k in range(min(n_steps, len(traj.t))):
            t0 = time.perf_counter()
            c = mpc.step(x, traj.x[k], beliefs[k], traj.t[k])
            step.append(time.perf_counter() - t0)  # the whole call, the gate and the Command included
            osqp_t.append(c.solve_time)
            us.append(c.u)
            if r == 0:
                plans.append(c.plan)
                # the state, previous command, reference, weights, alpha and goal that gave the QP
                probs.append(tuple(mpc.last_problem.args))
                px.append(mpc.last_problem.data.Px)
            x = np.concatenate([x[:3] + x[3:] * cfg.dt + 0.5 * cfg.dt**2 * c.u, x[3:] + c.u * cfg.dt])
        if r == 0:
            first = (plans, probs, px)
        steps.append(step)
        osqp_ts.append(osqp_t)
        commands.append(np.array(us))
    if any(not np.array_equal(u, commands[0]) for u in commands[1:]):
        raise RuntimeError("the repeats of the closed loop gave different commands")
    plans, probs, px = first
    changed = int(sum(not np.array_equal(a, b) for a, b in zip(px[1:], px[:-1], strict=True)))
    return cfg, mpc, np.array(steps), np.array(osqp_ts), plans, probs, changed


def opti_ipopt(cfg: MPCConfig, probs, plans):
    import casadi as ca

    n, d, dt = cfg.horizon, cfg.n_axes, cfg.dt
    opti = ca.Opti()
    p, v, a = opti.variable(d, n + 1), opti.variable(d, n + 1), opti.variable(d, n)
    p0, v0, a_prev, goal = (opti.parameter(d) for _ in range(4))
    target, weights, alpha = opti.parameter(d, n), opti.parameter(d, n), opti.parameter()
    opti.subject_to(p[:, 0] == p0)
    opti.subject_to(v[:, 0] == v0)
    cost = 0
    for k in range(n):
        opti.subject_to(p[:, k + 1] == p[:, k] + dt * v[:, k] + 0.5 * dt**2 * a[:, k])
        opti.subject_to(v[:, k + 1] == v[:, k] + dt * a[:, k])
        prev = a_prev if k == 0 else a[:, k - 1]
        opti.subject_to(opti.bounded(-cfg.max_accel_change, a[:, k] - prev, cfg.max_accel_change))
        e = p[:, k + 1] - target[:, k]
        cost += ca.sum1(weights[:, k] * e**2) + alpha * cfg.goal_weight * ca.sumsqr(p[:, k + 1] - goal)
        cost += cfg.accel_weight * ca.sumsqr(a[:, k]) + cfg.jerk_weight * ca.sumsqr(a[:, k] - prev)
    opti.subject_to(opti.bounded(-cfg.max_speed, v[:, 1:], cfg.max_speed))
    opti.subject_to(opti.bounded(-cfg.max_accel, a, cfg.max_accel))
    lo, hi = ca.DM(cfg.workspace_lo), ca.DM(cfg.workspace_hi)
    for k in range(1, n + 1):
        opti.subject_to(opti.bounded(lo, p[:, k], hi))
    opti.minimize(cost)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-8})
    times, diffs, failed = [], [], 0
    for (pp, vv, ap, tgt, w, al, g), plan in zip(probs, plans, strict=True):
        opti.set_value(p0, pp)
        opti.set_value(v0, vv)
        opti.set_value(a_prev, ap)
        opti.set_value(target, tgt.T)
        opti.set_value(weights, w.T)
        opti.set_value(alpha, al if g is not None else 0.0)
        opti.set_value(goal, g if g is not None else np.zeros(d))
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
        except RuntimeError:  # a failed step is timed and counted
            times.append(time.perf_counter() - t0)
            failed += 1
            continue
        times.append(time.perf_counter() - t0)
        opti.set_initial(sol.value_variables())
        diffs.append(np.max(np.abs(np.asarray(sol.value(p)).T - plan)))
    return np.array(times), max(diffs), failed


def conic_osqp(mpc, probs, plans):
    import casadi as ca
    import scipy.sparse as sp
    from psychic.control.qp import qp_data, split_solution

    qp = mpc.qp

    def sparsity(m):
        m = m.tocsc()
        return ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist())

    full = qp.P + sp.triu(qp.P, 1).T
    opts = {"osqp": {"eps_abs": mpc.config.eps_abs, "eps_rel": mpc.config.eps_rel, "polishing": True,
                     "verbose": False}, "warm_start_primal": True, "error_on_fail": False}  # fmt: skip
    solver = ca.conic("mpc", "osqp", {"h": sparsity(full), "a": sparsity(qp.A)}, opts)
    a_dm = ca.DM(sparsity(qp.A), qp.A.tocsc().data)
    times, diffs, x0, failed = [], [], np.zeros(qp.P.shape[0]), 0
    for args, plan in zip(probs, plans, strict=True):
        data = qp_data(qp, *args)
        P = sp.csc_matrix((data.Px, qp.P.indices, qp.P.indptr), shape=qp.P.shape)
        H = (P + sp.triu(P, 1).T).tocsc()
        t0 = time.perf_counter()
        h_dm = ca.DM(sparsity(H), H.data)
        sol = solver(h=h_dm, g=data.q, a=a_dm, lba=data.l, uba=data.u, x0=x0)
        times.append(time.perf_counter() - t0)
        if not solver.stats()["success"]:
            failed += 1
            continue
        x0 = np.asarray(sol["x"]).ravel()
        diffs.append(np.max(np.abs(split_solution(qp, x0, args[0])[0] - plan)))
    return np.array(times), max(diffs), failed


def do_mpc_peer(cfg: MPCConfig, probs, plans):
    try:
        import do_mpc
    except ImportError:
        return None
    import casadi as ca

    n, d, dt = cfg.horizon, cfg.n_axes, cfg.dt
    model = do_mpc.model.Model("discrete")
    p = model.set_variable("_x", "p", (d, 1))
    v = model.set_variable("_x", "v", (d, 1))
    a_last = model.set_variable("_x", "a_last", (d, 1))
    a = model.set_variable("_u", "a", (d, 1))
    target = model.set_variable("_tvp", "target", (d, 1))
    weights = model.set_variable("_tvp", "weights", (d, 1))
    goal = model.set_variable("_tvp", "goal", (d, 1))
    alpha = model.set_variable("_tvp", "alpha")
    model.set_rhs("p", p + dt * v + 0.5 * dt**2 * a)
    model.set_rhs("v", v + dt * a)
    model.set_rhs("a_last", a)
    model.set_expression("jerk", a - a_last)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = n
    mpc.settings.t_step = dt
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    # stage cost on the state after each input: do-mpc's lterm acts on x_k, so the tracking of
    # step k+1 is written on the predicted next state
    nxt = p + dt * v + 0.5 * dt**2 * a
    lterm = ca.sum1(weights * (nxt - target) ** 2) + alpha * cfg.goal_weight * ca.sumsqr(nxt - goal)
    lterm += cfg.accel_weight * ca.sumsqr(a) + cfg.jerk_weight * ca.sumsqr(a - a_last)
    mpc.set_objective(lterm=lterm, mterm=ca.DM(0))
    mpc.bounds["lower", "_u", "a"] = -cfg.max_accel
    mpc.bounds["upper", "_u", "a"] = cfg.max_accel
    mpc.bounds["lower", "_x", "v"] = -cfg.max_speed
    mpc.bounds["upper", "_x", "v"] = cfg.max_speed
    mpc.bounds["lower", "_x", "p"] = cfg.workspace_lo
    mpc.bounds["upper", "_x", "p"] = cfg.workspace_hi
    mpc.set_nl_cons("jerk_hi", model.aux["jerk"], cfg.max_accel_change)
    mpc.set_nl_cons("jerk_lo", -model.aux["jerk"], cfg.max_accel_change)
    tvp = mpc.get_tvp_template()
    current = {"target": np.zeros((n, d)), "weights": np.zeros((n, d)), "alpha": 0.0, "goal": np.zeros(d)}

    def tvp_fun(t_now):
        tgt, w, al, g = current["target"], current["weights"], current["alpha"], current["goal"]
        for k in range(n + 1):
            j = min(k, n - 1)
            tvp["_tvp", k, "target"] = tgt[j]
            tvp["_tvp", k, "weights"] = w[j]
            tvp["_tvp", k, "goal"] = g
            tvp["_tvp", k, "alpha"] = al
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    times, diffs, failed = [], [], 0
    for k, ((pp, vv, ap, tgt, w, al, g), plan) in enumerate(zip(probs, plans, strict=True)):
        current.update(target=tgt, weights=w, alpha=al if g is not None else 0.0,
                       goal=g if g is not None else np.zeros(d))  # fmt: skip
        x0 = np.concatenate([pp, vv, ap]).reshape(-1, 1)
        if k == 0:
            mpc.x0 = x0
            mpc.set_initial_guess()
        t0 = time.perf_counter()
        u0 = mpc.make_step(x0)
        times.append(time.perf_counter() - t0)
        if not mpc.solver_stats["success"]:
            failed += 1
            continue
        a0 = np.asarray(u0).ravel()
        want = (plan[1] - pp - dt * vv) / (0.5 * dt**2)
        diffs.append(np.max(np.abs(a0 - want)) * 0.5 * dt**2)  # as a first-step position difference
    return np.array(times), max(diffs), failed


def _fmt(t: np.ndarray) -> str:
    return f"median {np.median(t) * 1e3:8.3f} ms   p99 {np.percentile(t, 99) * 1e3:8.3f} ms"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=400, help="closed-loop steps (default 400)")
    ap.add_argument("--repeats", type=int, default=5, help="runs of our closed loop (default 5)")
    ap.add_argument("--smoke", action="store_true", help="40 steps, a quick check that it runs")
    args = ap.parse_args(argv)
    n, repeats = (40, 1) if args.smoke else (args.steps, max(1, args.repeats))
    cfg, mpc, step, osqp_t, plans, probs, changed = record_loop(n, repeats=repeats)
    warm = min(10, step.shape[1] // 4)  # the first steps build caches; leave them out of every figure
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{load}, python {platform.python_version()}")  # fmt: skip
    status = mpc.stats["status"]
    print(f"problem: N = {cfg.horizon}, D = {cfg.n_axes}, {step.shape[1]} closed-loop steps x {repeats} "
          f"repeats (the same commands each time), statuses of the last {status}")  # fmt: skip
    step, osqp_t = step[:, warm:], osqp_t[:, warm:]
    # per step, the fastest of its repeats, with OSQP's time of that same call
    best = np.argmin(step, axis=0)
    cols = np.arange(step.shape[1])
    figures = [("every step of every repeat", step.ravel(), osqp_t.ravel())]
    if repeats > 1:
        figures.append(("per step, the fastest of its repeats", step[best, cols], osqp_t[best, cols]))
    for title, ours_k, own_k in figures:
        overhead = ours_k - own_k
        print(f"{title}:")
        print(f"  ours (SharedControlMPC.step)  {_fmt(ours_k)}   (P's values changed at {changed} steps)")
        print(f"    OSQP's own run time inside  {_fmt(own_k)}")
        share = np.median(overhead) / np.median(own_k)
        print(f"    our overhead around OSQP    {_fmt(overhead)}   (median overhead / OSQP = {share:.2f})")
        slow = ours_k > 2e-3
        # OSQP's iterations are fixed per problem (fixed rho interval): a solve over 1 ms was preempted
        preempted = int((own_k[slow] > 1e-3).sum())
        print(f"    steps over 2 ms: {int(slow.sum())} of {len(ours_k)}, {preempted} of them with over 1 ms "
              "inside OSQP's own run time")  # fmt: skip
    ours = step.ravel()
    # the same loop with the goal and tracking weights in P (fixed_hessian=False): P's values
    # change with alpha, and every change is a new KKT factorisation inside OSQP's solve
    _, _, step_x, osqp_x, _, _, changed_x = record_loop(n, fixed_hessian=False)
    ex, ex_own, own = step_x[0, warm:], osqp_x[0, warm:], osqp_t[0]
    print(f"ours, fixed_hessian=False       {_fmt(ex)}   (P's values changed at {changed_x} steps)")
    print(f"    OSQP's own run time inside  {_fmt(ex_own)}   (OSQP fixed / changing P: "
          f"{np.median(own) / np.median(ex_own):.2f}, first repeats)")  # fmt: skip
    rows = [
        ("Opti + IPOPT", opti_ipopt(cfg, probs, plans)),
        ('casadi.conic("osqp")', conic_osqp(mpc, probs, plans)),
    ]
    dm = do_mpc_peer(cfg, probs, plans)
    rows.append(("do-mpc (IPOPT)", dm))
    for name, res in rows:
        if res is None:
            print(f"{name:28s}  not installed")
            continue
        t, diff, failed = res
        t = t[warm:]
        r50, r99 = np.median(t) / np.median(ours), np.percentile(t, 99) / np.percentile(ours, 99)
        print(f"{name:28s}  {_fmt(t)}   ratio to ours: median {r50:6.1f}x, p99 {r99:6.1f}x   "
              f"(plan max |diff| {diff:.2e} m; {failed} steps not solved)")  # fmt: skip
    print("targets: >= 20x faster than Opti + IPOPT at the median; overhead <= OSQP's time; median <= 1 ms, "
          "p99 <= 2 ms")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
