"""Reachability asks an OperatorModel for all horizons in one transition call: the result must be
bit for bit the one of a call per horizon (the transitions are row by row)."""

import numpy as np
import pytest

from psychic import SindyOperator, reachability, simulate_operator
from psychic.linear import LinearOperator
from psychic.reach_set import ReachSet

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
