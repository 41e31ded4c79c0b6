"""Shared fixtures. Simulations are cached per session: they are the expensive part."""

from __future__ import annotations

import functools
import os

import numpy as np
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


def pooled_prf(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    tp = int(np.sum(pred & truth))
    fp = int(np.sum(pred & ~truth))
    fn = int(np.sum(~pred & truth))
    p = tp / max(tp + fp, 1)
    r = tp / max(tp + fn, 1)
    return p, r, 2 * p * r / max(p + r, 1e-12)
