"""Benchmark: goal inference on real recorded hand motion, GunPoint (UCR archive), train split only.

Data: ``aeon.datasets.load_gunpoint(split="train")`` (50 series shipped inside the aeon package, no
download): the x-coordinate of an actor's hand centroid at 30 fps, 150 frames each: rest, reach,
dwell pointing at a target, return, rest. Values are z-normalised per series; read here as 0.2 m
per unit. Only the train split is used: the test split is held out and never loaded.

Per series: ``span`` = max - min; ``rest`` = median of the first 15 frames; the dwell = the longest
run of frames within 10 % of the span below the maximum (series whose run is < 12 frames are
skipped); ``plateau`` = its median; the motion onset = the first frame beyond ``rest`` + 10 % of the
span (series with onset < 20 or after the dwell starts are skipped). 44 of the 50 train series
qualify. Known goals are ``[rest, plateau]`` for nn, det and the Bayesian posterior; disc gets none.

Figures, each per series and then pooled (a goal is named "confidently" when the strategy's
probability on it is >= 0.8):

- at rest: the share of series with a confident target (the plateau) on some frame from 5 to the
  onset (excluded);
- latency: seconds from the onset to the first frame from which the target stays confident up to
  the dwell's start (the time to the dwell's start when it is not confident there), mean over series;
- held: the share of series with a confident target on every frame of the dwell's middle third;
- disc found / spurious: the offline ``GoalTracker("disc")``'s discovered goals, a goal within 10 %
  of the span of the plateau, and per series the discovered goals farther than that from both
  the plateau and the rest position;
- dynamic goal: the online disc stream's largest distance from the hand, in spans (median over
  series), and the share of series whose dynamic goal stays within 10 % of the span of the
  plateau over the dwell's middle third (an assistance target on the discovered goal).

Strategies, each ``OnlineInference(dt=1/30, goals, mode)`` streamed over the series:

- nn: ``mode="nn"``, the hand's proximity weights (``Belief.goal_weights``), as the baseline;
- det: ``mode="det"``, the calibrated goal probabilities ``Belief.goal_probs``; beside it, in the
  same run, det's eq-13 proximity weights (``goal_weights``, what det reported before it had
  calibrated probabilities);
- disc: ``mode="disc"`` without known goals (dynamic goal), and the offline tracker (discovery);
  beside it disc with the run-ahead unbounded (``theta=1e-9``: the reach ``|v| / theta`` is
  unlimited);
- Bayes: ``psychic.BayesianGoalFilter(goals, beta=20)``, the shared-autonomy goal posterior.

Targets: at rest <= 5 %; latency <= 0.5 x nn's; held >= 98 %; disc found >= 95 % with <= 0.05
spurious per series; the dynamic goal's largest distance <= 1 span.

Run from the repository root: ``python benchmarks/gunpoint.py`` (``--smoke``: 8 series). Needs
the ``bench`` extra (aeon).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

import psychic

FPS = 30.0
SCALE = 0.2  # metres per z-normalised unit
CONFIDENT = 0.8


class Series(NamedTuple):
    """One qualifying GunPoint series: ``t`` (T,) s, ``x`` (T, 1) m; ``rest``, ``plateau`` and
    ``span`` in metres; ``onset`` and the dwell ``[start, stop)`` as frame indices."""

    index: int
    t: np.ndarray
    x: np.ndarray
    rest: float
    plateau: float
    span: float
    onset: int
    start: int
    stop: int

    @property
    def goals(self) -> np.ndarray:
        return np.array([[self.rest], [self.plateau]])


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def qualify(index: int, values: np.ndarray) -> Series | None:
    """The per-series recipe (module docstring); None for a series it skips."""
    x = np.asarray(values, dtype=float)
    rest, top = float(np.median(x[:15])), float(x.max())
    span = top - float(x.min())
    start, stop = _longest_run(x >= top - 0.1 * span)
    beyond = np.flatnonzero(x > rest + 0.1 * span)
    if stop - start < 12 or beyond.size == 0 or not 20 <= beyond[0] <= start:
        return None
    t = np.arange(x.shape[0]) / FPS
    plateau = float(np.median(x[start:stop]))
    return Series(
        index, t, SCALE * x[:, None], SCALE * rest, SCALE * plateau, SCALE * span, int(beyond[0]), start, stop
    )


def load_series() -> list[Series]:
    """The qualifying series of GunPoint's train split (the test split is never loaded)."""
    from aeon.datasets import load_gunpoint

    data, _ = load_gunpoint(split="train")
    out = [qualify(i, row[0]) for i, row in enumerate(np.asarray(data))]
    return [s for s in out if s is not None]


class Confidence(NamedTuple):
    at_rest: bool
    latency: float
    held: bool


def confidence(p_target: np.ndarray, s: Series) -> Confidence:
    """The three confidence figures of one series from the probability (T,) on the plateau."""
    conf = p_target >= CONFIDENT
    first = s.start
    while first - 1 >= s.onset and conf[first - 1]:
        first -= 1
    latency = (first - s.onset) / FPS if conf[s.start] else (s.start - s.onset) / FPS
    third = (s.stop - s.start) // 3
    return Confidence(
        bool(conf[5 : s.onset].any()), latency, bool(conf[s.start + third : s.start + 2 * third].all())
    )


def stream(s: Series, goals: np.ndarray | None, mode: str, **params) -> list[psychic.Belief]:
    traj = psychic.Trajectory(s.t, s.x, goals=goals)
    return psychic.OnlineInference(1.0 / FPS, goals, mode, **params).run(traj)


def confidence_rows(series: Sequence[Series]) -> dict[str, list[Confidence]]:
    rows: dict[str, list[Confidence]] = {"nn": [], "det": [], "det weights": [], "Bayes": []}
    for s in series:
        nn = stream(s, s.goals, "nn")
        det = stream(s, s.goals, "det")
        bayes = psychic.BayesianGoalFilter(s.goals, beta=20.0)
        probs = {
            "nn": [b.goal_weights[1] for b in nn],
            "det": [b.goal_probs[1] for b in det],
            "det weights": [b.goal_weights[1] for b in det],
            "Bayes": [bayes.update(t, x)[1] for t, x in zip(s.t, s.x, strict=True)],
        }
        for name, p in probs.items():
            rows[name].append(confidence(np.asarray(p), s))
    return rows


class Discovery(NamedTuple):
    found: bool
    spurious: int
    max_ahead: float  # spans
    on_goal: bool


def discovery(s: Series, **params) -> Discovery:
    """disc on one series: the offline discovery and the online dynamic goal (module docstring)."""
    tol = 0.1 * s.span
    found = psychic.GoalTracker("disc", **params).fit(psychic.Trajectory(s.t, s.x)).discovered_[:, 0]
    near_plateau = np.abs(found - s.plateau) <= tol
    spurious = int(np.sum(~near_plateau & (np.abs(found - s.rest) > tol)))
    g = np.array([b.dynamic_goal[0] for b in stream(s, None, "disc", **params)])
    third = (s.stop - s.start) // 3
    middle = g[s.start + third : s.start + 2 * third]
    on_goal = bool(np.all(np.abs(middle - s.plateau) <= tol))
    return Discovery(
        bool(near_plateau.any()), spurious, float(np.max(np.abs(g - s.x[:, 0])) / s.span), on_goal
    )


def summarise(series: Sequence[Series]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name, rows in confidence_rows(series).items():
        out[name] = {
            "at_rest": float(np.mean([r.at_rest for r in rows])),
            "latency": float(np.mean([r.latency for r in rows])),
            "held": float(np.mean([r.held for r in rows])),
        }
    for name, params in (("disc", {}), ("disc unbounded", {"theta": 1e-9})):
        rows = [discovery(s, **params) for s in series]
        out[name] = {
            "found": float(np.mean([r.found for r in rows])),
            "spurious": float(np.mean([r.spurious for r in rows])),
            "max_ahead": float(np.median([r.max_ahead for r in rows])),
            "on_goal": float(np.mean([r.on_goal for r in rows])),
        }
    return out


def print_table(fig: dict[str, dict[str, float]], n: int) -> None:
    nn_latency = fig["nn"]["latency"]
    cols = ("nn", "det", "det weights", "Bayes")
    print(
        f"GunPoint train split, {n} qualifying series; 'confident' = probability on the target >= {CONFIDENT}"
    )
    print()
    print(f"| figure | {' | '.join(cols)} | target |")
    print("|---|" + "---|" * (len(cols) + 1))
    rest = " | ".join(f"{100 * fig[c]['at_rest']:.1f} %" for c in cols)
    print(f"| series with a confident target at rest (frames 5 ... onset) | {rest} | <= 5 % |")
    lat = " | ".join(f"{fig[c]['latency']:.3f} s ({fig[c]['latency'] / nn_latency:.2f} x nn)" for c in cols)
    print(f"| latency from onset to a confident target held until the dwell | {lat} | <= 0.5 x nn |")
    held = " | ".join(f"{100 * fig[c]['held']:.1f} %" for c in cols)
    print(f"| confident target held through the middle third of the dwell | {held} | >= 98 % |")
    print()
    print("| disc figure | disc | disc unbounded (theta -> 0) | target |")
    print("|---|---|---|---|")
    d, u = fig["disc"], fig["disc unbounded"]
    print(f"| a discovered goal within 10 % of the span of the plateau | {100 * d['found']:.1f} % | "
          f"{100 * u['found']:.1f} % | >= 95 % |")  # fmt: skip
    print(f"| spurious discovered goals per series | {d['spurious']:.3f} | {u['spurious']:.3f} | <= 0.05 |")
    print(f"| dynamic goal's largest distance from the hand, spans (median) | {d['max_ahead']:.2f} | "
          f"{u['max_ahead']:.2f} | <= 1 |")  # fmt: skip
    print(f"| dynamic goal within 10 % of the span of the plateau over the dwell's middle third | "
          f"{100 * d['on_goal']:.1f} % | {100 * u['on_goal']:.1f} % | |")  # fmt: skip
    print()


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="the first 8 qualifying series")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    series = load_series()
    if args.smoke:
        series = series[:8]
    fig = summarise(series)
    print_table(fig, len(series))
    print(f"Total benchmark time: {time.perf_counter() - start:.1f} s")
    return fig


if __name__ == "__main__":
    main()
