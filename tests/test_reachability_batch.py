"""Reachability asks an OperatorModel for all horizons in one transition call: the result must be
bit for bit the one of a call per horizon (the transitions are row by row)."""

import numpy as np
import pytest

from psychic import PsychicError, SindyOperator, reachability, simulate_operator
from psychic.linear import LinearOperator
from psychic.reach_set import ReachSet
from psychic.reachability import reachability_batch

HORIZONS = [0.5, 1.0, 2.0]


def per_horizon(model, x_s, goals, grid, form) -> np.ndarray:
    """The per-axis log tables the fast path needs, one ``transition`` call per horizon."""
    out = []
    for tau in HORIZONS:
        single = reachability(model, x_s, goals, [tau], grid, form=form)
        out.append(single.logp_per_horizon[0])
    return np.stack(out)


def models():
    traj = simulate_operator("two-goal", rng=3).trajectory
    goal_track = np.repeat(traj.goals[:1], traj.n_samples, axis=0)
    sindy = SindyOperator(degree=2).fit(traj, goal_track)
    linear = LinearOperator(
        {
            k: np.full(traj.n_axes, v)
            for k, v in {
                "theta": 2.0,
                "diffusion": 4e-4,
                "jump_rate": 0.4,
                "jump_var": 9e-4,
                "jump_mean": 0.01,
            }.items()
        }
    )
    return traj.goals, {"sindy": sindy, "linear": linear}


@pytest.mark.parametrize("form", ["paper", "propagated"])
@pytest.mark.parametrize("name", ["sindy", "linear"])
def test_all_horizons_in_one_call_equal_one_call_each(name, form):
    goals, by_name = models()
    model = by_name[name]
    x_s = goals.mean(axis=0) + 0.03
    grid = [np.linspace(lo - 0.1, hi + 0.1, 9) for lo, hi in zip(goals.min(0), goals.max(0), strict=True)]
    rs = reachability(model, x_s, goals, HORIZONS, grid, form=form)
    expected = per_horizon(model, x_s, goals, grid, form)
    assert np.array_equal(rs.logp_per_horizon, expected)
    assert np.array_equal(rs.logp, expected.max(axis=0))


class _DuckModel:
    """Not an OperatorModel: only ``transition`` for one horizon at a time (as the docs allow)."""

    def __init__(self, model):
        self.model, self.calls = model, []

    def transition(self, x_s, g, tau, form):
        assert np.ndim(tau) == 0
        self.calls.append(tau)
        return self.model.transition(x_s, g, tau, form)


def test_other_models_are_asked_one_horizon_at_a_time():
    goals, by_name = models()
    duck = _DuckModel(by_name["sindy"])
    x_s = goals.mean(axis=0)
    grid = [np.linspace(-0.5, 0.5, 7)] * 3
    rs = reachability(duck, x_s, goals, HORIZONS, grid, form="propagated")
    assert duck.calls == HORIZONS
    ref = reachability(by_name["sindy"], x_s, goals, HORIZONS, grid, form="propagated")
    assert isinstance(rs, ReachSet)
    assert np.array_equal(rs.logp_per_horizon, ref.logp_per_horizon)


def _same(a: ReachSet, b: ReachSet) -> bool:
    fields = ("logp", "logp_per_horizon", "horizons")
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields) and all(
        np.array_equal(u, v) for u, v in zip(a.axes, b.axes, strict=True)
    )


@pytest.mark.parametrize("form", ["paper", "propagated"])
def test_a_batch_of_cases_equals_one_call_each(form):
    goals, by_name = models()
    cases = [  # different models, starts and grid sizes: each case and horizon keeps its own window
        (by_name["sindy"], goals.mean(axis=0) + 0.03, 9),
        (by_name["linear"], goals[0] - 0.05, 6),
        (by_name["sindy"], goals[1], 11),
    ]
    grids = [
        [
            np.linspace(lo - 0.1, hi + 0.1, n + i)
            for i, (lo, hi) in enumerate(zip(goals.min(0), goals.max(0), strict=True))
        ]
        for _, _, n in cases
    ]
    models_, starts = [c[0] for c in cases], [c[1] for c in cases]
    batch = reachability_batch(models_, starts, goals, HORIZONS, grids, form=form)
    for rs, model, x_s, grid in zip(batch, models_, starts, grids, strict=True):
        one = reachability(model, x_s, goals, HORIZONS, grid, form=form)
        assert _same(rs, one)
        for h in (None, *HORIZONS):
            assert np.array_equal(rs.credible(0.9, horizon=h), one.credible(0.9, horizon=h))
    kept = reachability_batch(models_, starts, goals, HORIZONS, grids, form=form, keep_per_horizon=False)
    assert all(
        np.array_equal(a.logp, b.logp) and a.logp_per_horizon is None
        for a, b in zip(kept, batch, strict=True)
    )


def test_a_batch_with_one_point_grids_and_many_goals_equals_one_call_each():
    """A one-column table (D = 1, one grid point) is summed over the goals on its own: over one
    column numpy sums pairwise from eight values on, over several in order."""
    many = np.linspace(-0.3, 0.3, 16)[:, None]  # K = 16 goals on one axis
    # a wide diffusion: several goals' terms weigh alike, so the order of the sum shows in the bits
    params = {"theta": 2.0, "diffusion": 4e-2, "jump_rate": 0.4, "jump_var": 9e-4, "jump_mean": 0.01}
    model = LinearOperator({k: np.full(1, v) for k, v in params.items()})
    grids = [[np.array([v])] for v in np.linspace(-0.35, 0.35, 15)] + [[np.linspace(-0.4, 0.4, 5)]]
    starts = [np.array([0.02 * i]) for i in range(len(grids))]
    batch = reachability_batch([model] * len(grids), starts, many, HORIZONS, grids)
    for rs, x_s, grid in zip(batch, starts, grids, strict=True):  # against one call per case and horizon
        assert np.array_equal(rs.logp_per_horizon, per_horizon(model, x_s, many, grid, "paper"))


def test_horizons_whose_jump_counts_lie_far_apart_equal_one_call_each():
    # 10 and 2e5 expected jumps: the two horizons' series windows are far more than
    # MAX_EXTRA_TERMS apart, and each must still be that of its own call.
    law = {"theta": np.array([1.0]), "diffusion": np.array([1e-2]), "jump_rate": np.array([1000.0]),
           "jump_var": np.array([1e-6]), "jump_mean": np.array([0.0])}  # fmt: skip
    model, x_s, goals, grid = LinearOperator(law), np.array([0.0]), np.array([[0.1]]), [np.linspace(-1, 1, 5)]
    both = reachability(model, x_s, goals, [0.01, 200.0], grid)
    for i, tau in enumerate((0.01, 200.0)):
        one = reachability(model, x_s, goals, [tau], grid)
        assert np.array_equal(both.logp_per_horizon[i], one.logp)


def test_batch_arguments_are_checked():
    goals, by_name = models()
    with pytest.raises(PsychicError, match="models, starts, grids"):
        reachability_batch([by_name["linear"]], [], goals, HORIZONS, [])
    assert reachability_batch([], [], goals, HORIZONS, []) == []
