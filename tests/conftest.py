"""Shared fixtures. Simulations are cached per session: they are the expensive part."""

from __future__ import annotations

import functools
import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@functools.cache
def _sim(scenario: str, seed: int, items: tuple) -> object:
    from psychic import simulate_operator

    return simulate_operator(scenario, rng=seed, **dict(items))


@pytest.fixture(scope="session", autouse=True)
def _native_cache(request, tmp_path_factory):
    """The native libraries the tests build go to the checkout's pytest cache (kept between
    runs), never to the user's own cache directory."""
    cache = getattr(request.config, "cache", None)
    path = cache.mkdir("psychic-native") if cache is not None else tmp_path_factory.mktemp("psychic-native")
    patch = pytest.MonkeyPatch()
    patch.setenv("PSYCHIC_CACHE_DIR", str(path))
    yield path
    patch.undo()


@pytest.fixture
def lifted_deadline(monkeypatch):
    """``MPCConfig``'s default ``deadline_s`` at 1 s instead of 10 ms, for tests that compare two
    runs of the MPC bit for bit through code that builds its own default config (the experiment,
    the benchmarks' runners): on a loaded machine a solve may be cut short by the 10 ms wall-clock
    deadline in one run and not the other, and take the shifted fallback there. A config that
    sets ``deadline_s`` keeps it."""
    import inspect

    from psychic.control import MPCConfig

    init = MPCConfig.__init__
    names = list(inspect.signature(init).parameters)[1:]
    defaults = list(init.__defaults__)
    defaults[names.index("deadline_s") - (len(names) - len(defaults))] = 1.0
    monkeypatch.setattr(init, "__defaults__", tuple(defaults))
    assert MPCConfig().deadline_s == 1.0
    return 1.0


@pytest.fixture(scope="session")
def sim():
    """``sim(scenario, seed, **params)``: a cached simulate_operator call."""

    def make(scenario: str, seed: int, **params):
        return _sim(scenario, seed, tuple(sorted(params.items())))

    return make


@functools.cache
def _change_of_mind_stream(duration: float) -> tuple:
    from psychic import OnlineInference, SindyOperator, simulate_operator

    sim = simulate_operator("change-of-mind", rng=3, duration=duration)
    traj = sim.trajectory
    online = OnlineInference(0.05, goals=traj.goals, mode="det")
    beliefs = [online.update(t, x) for t, x in zip(traj.t, traj.x, strict=True)]
    return sim, beliefs, SindyOperator().fit(traj, sim.truth.goal)


@pytest.fixture(scope="session")
def change_of_mind_stream():
    """``change_of_mind_stream(duration)``: a change-of-mind hand (seed 3, 20 Hz), its online
    goal-det beliefs and an offline SINDy fit on the true goal, cached per duration."""
    return _change_of_mind_stream
