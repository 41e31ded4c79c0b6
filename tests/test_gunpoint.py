"""Goal inference on real recorded hand motion: GunPoint's train split (benchmarks/gunpoint.py).

Skipped without aeon (the ``bench`` extra), which ships the data. Only the train split is used.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("aeon")

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "gunpoint.py"
_spec = importlib.util.spec_from_file_location("benchmark_gunpoint", _PATH)
gp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gp)


def test_the_recipe_on_hand_built_series():
    """rest, dwell, plateau and onset as the recipe defines them; the skips."""
    x = np.concatenate(
        [np.zeros(30), np.linspace(0.0, 2.0, 11)[1:], np.full(20, 2.0), np.linspace(2.0, 0.0, 11)[1:]]
    )
    x = np.concatenate([x, np.zeros(150 - x.size)])
    s = gp.qualify(7, x)
    assert s.index == 7 and s.span == pytest.approx(0.2 * 2.0)
    assert s.rest == 0.0 and s.plateau == pytest.approx(0.4)
    assert (s.start, s.stop) == (38, 61)  # frames >= 1.8 (10 % of the span below the maximum)
    assert s.onset == 31  # the first frame beyond 0.2 (rest + 10 % of the span); frame 30 is at it
    early = np.concatenate([np.zeros(12), np.linspace(0.0, 2.0, 11)[1:], np.full(20, 2.0), np.zeros(108)])
    assert gp.qualify(0, early) is None  # onset before frame 20
    short = x.copy()
    short[45:] = 0.0  # a dwell of 6 frames
    assert gp.qualify(0, short) is None


def test_train_split_qualifying_series():
    series = gp.load_series()
    assert len(series) == 44  # of the 50 train series
    assert all(s.x.shape == (150, 1) and 20 <= s.onset <= s.start and s.stop - s.start >= 12 for s in series)


def test_belief_on_the_first_train_series():
    """The first 8 qualifying series. Measured: det confident at rest in none (the Bayesian
    posterior in 6 of 8), latency 0.058 s against NN's 0.238 s (0.25 x), the target held through
    every dwell's middle third; disc finds the plateau in 7 of 8 with no spurious goal, its dynamic
    goal at most 0.60 spans from the hand (median; 10.2 unbounded)."""
    series = gp.load_series()[:8]
    fig = gp.summarise(series)
    det, nn, bayes = fig["det"], fig["nn"], fig["Bayes"]
    assert det["at_rest"] == 0.0 and bayes["at_rest"] >= 0.5
    assert det["latency"] <= 0.5 * nn["latency"], (det, nn)
    assert det["held"] == 1.0
    disc, free = fig["disc"], fig["disc unbounded"]
    assert disc["found"] >= 7 / 8 and disc["spurious"] == 0.0
    assert disc["max_ahead"] <= 1.0 < free["max_ahead"], (disc, free)


@pytest.mark.slow
def test_gunpoint_table_targets():
    """All 44 qualifying train series (about 40 s). Measured: det confident at rest in 4.5 %
    (the Bayesian posterior 77 %, NN 0 %), latency 0.077 s (0.23 x NN's 0.333 s), held 100 %; disc
    finds the plateau in 97.7 % with 0 spurious goals per series, the dynamic goal at most 0.57
    spans from the hand (median; 11.0 unbounded) and on the plateau over 95.5 % of the dwells'
    middle thirds."""
    fig = gp.summarise(gp.load_series())
    det, nn = fig["det"], fig["nn"]
    assert det["at_rest"] <= 0.05 and det["latency"] <= 0.5 * nn["latency"] and det["held"] >= 0.98, det
    assert fig["Bayes"]["at_rest"] > 0.5
    disc = fig["disc"]
    assert disc["found"] >= 0.95 and disc["spurious"] <= 0.05 and disc["max_ahead"] <= 1.0, disc
