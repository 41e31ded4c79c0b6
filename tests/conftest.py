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


@pytest.fixture(scope="session")
def sim():
    """``sim(scenario, seed, **params)``: a cached simulate_operator call."""

    def make(scenario: str, seed: int, **params):
        return _sim(scenario, seed, tuple(sorted(params.items())))

    return make
