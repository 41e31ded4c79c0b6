"""One record of the retrospective study: every strategy and mode scored against the simulated intent.

Runs inside a worker (:func:`psychic.map_records`): every estimator is built here, nothing
unpicklable crosses the process boundary. :func:`psychic.run_study` documents the scores.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .exceptions import PsychicError
from .goals import MATCH_RADIUS
from .synthetic import Simulated
from .trajectory import Trajectory

__all__ = ["GOAL_STRATEGIES", "MODELS", "STRATEGIES", "StudyConfig", "evaluate_record"]

MODELS = ("NLL", "SINDy")
GOAL_STRATEGIES = ("NN", "det", "disc")
STRATEGIES = tuple(f"{m}/{g}" for m in MODELS for g in GOAL_STRATEGIES)
_MODE_OF = {"NN": "nn", "det": "det", "disc": "disc"}


@dataclass(frozen=True)
class StudyConfig:
    """How each record is scored: ``online`` also streams it; ``nll_refit_every`` online NLL refit
    period (samples); ``hold`` (s) and ``match_radius`` (m) of the goal metrics and discovery."""

    online: bool = True
    nll_refit_every: int = 10
    hold: float = 0.25
    match_radius: float = MATCH_RADIUS


def _rss(pred: np.ndarray, actual: np.ndarray) -> float:
    err = pred - actual
    if not np.all(np.isfinite(err)):
        raise PsychicError("prediction: non-finite values")
    return float(np.sum(err**2))


def evaluate_record(item: Simulated, cfg: StudyConfig) -> dict[str, Any]:
    """Every strategy and mode on one record: RSS rows, goal-metric rows, discovery, goal-det's
    goal probabilities with the intended goal (calibration), timings."""
    from .goal_metrics import BayesianGoalPosterior, discovery_distance, goal_metrics
    from .goals import GoalTracker
    from .jumps import JumpDetector
    from .nll import NLLOperator
    from .online import OnlineInference
    from .sindy import SindyOperator

    traj, truth = item.trajectory, item.truth
    name, task = traj.name, traj.meta.get("task", "")
    x, dt, goals = traj.x, traj.dt, traj.goals
    rows: list[dict[str, Any]] = []
    goal_rows: list[dict[str, Any]] = []
    timing: dict[str, float] = {}
    probs: dict[str, np.ndarray] = {}  # goal probabilities (T, K): goal-det's by mode, the Bayes posterior's

    def add(model: str, goal: str, mode: str, fn: Any) -> None:
        try:
            rows.append(_row(name, task, model, goal, mode, rss=fn(), error=""))
        except PsychicError as exc:  # recorded, excluded from the tables, counted in the report
            rows.append(_row(name, task, model, goal, mode, rss=np.nan, error=f"{type(exc).__name__}: {exc}"))

    def score_goals(strategy: str, mode: str, index: np.ndarray) -> None:
        m = goal_metrics(traj.t, index, truth.goal_index, hold=cfg.hold)
        goal_rows.append(
            {
                "trajectory": name,
                "task": task,
                "strategy": strategy,
                "mode": mode,
                "accuracy": m.accuracy,
                "latency": m.mean_latency,
                "missed": m.n_missed,
                "switches": m.n_switches,
                "false_switches": m.false_switches,
            }
        )

    # Offline: one jump detection, three goal tracks, one NLL fit, three SINDy fits.
    t0 = time.perf_counter()
    det = JumpDetector().fit(traj)
    size = det.jump_std_
    tracks = {}
    for g in GOAL_STRATEGIES:
        gt = GoalTracker(_MODE_OF[g], jumps=det.jumps_, jump_std=size, match_radius=cfg.match_radius)
        gt.fit(traj)
        tracks[g] = gt.goal_
        score_goals(g, "offline", gt.goal_index_)
        if g == "det":
            probs["offline"] = gt.goal_probs_
    bayes = BayesianGoalPosterior().fit(traj)
    score_goals("Bayes", "offline", bayes.goal_index_)
    probs["Bayes offline"] = bayes.posterior_
    nll = None
    try:
        nll = NLLOperator().fit(traj.with_goals(goals))
    except PsychicError as exc:
        nll_error = exc
    for g in GOAL_STRATEGIES:
        track = tracks[g]

        def nll_rss(track: np.ndarray = track) -> float:
            if nll is None:
                raise nll_error
            return _rss(nll.predict(x[:-1], track[:-1], dt), x[1:])

        def sindy_rss(track: np.ndarray = track) -> float:
            model = SindyOperator().fit(traj, track)
            return _rss(model.predict(x[:-1], track[:-1], dt), x[1:])

        add("NLL", g, "offline", nll_rss)
        add("SINDy", g, "offline", sindy_rss)
    timing["offline"] = time.perf_counter() - t0

    # Discovery: the place goal of a two-goal record left out of the known set.
    discovery = None
    seq = truth.goal_sequence
    if task == "two-goal" and len(seq) == 2:
        hidden = goals[seq[1]]
        partial = Trajectory(traj.t, x, goals=np.delete(goals, seq[1], axis=0))
        gt = GoalTracker("disc", jumps=det.jumps_, jump_std=size, match_radius=cfg.match_radius).fit(partial)
        dd = discovery_distance(gt.discovered_, hidden[None], radius=cfg.match_radius)
        discovery = {
            "trajectory": name,
            "found": bool(dd.found[0]),
            "distance": float(dd.to_discovered[0]) if gt.discovered_.shape[0] else np.nan,
            "spurious": int(dd.n_spurious),
        }

    # Online: each strategy streamed; predictions are prequential.
    if cfg.online:
        t0 = time.perf_counter()
        nominal = float(np.median(dt))
        for g in GOAL_STRATEGIES:
            for model in MODELS:

                def stream(model: str = model, g: str = g) -> float:
                    oi = OnlineInference(
                        nominal,
                        goals,
                        _MODE_OF[g],
                        model=model.lower(),
                        match_radius=cfg.match_radius,
                        nll_refit_every=cfg.nll_refit_every,
                    )
                    beliefs = oi.run(traj)
                    if model == "SINDy":
                        score_goals(g, "online", np.array([b.goal_index for b in beliefs]))
                        if g == "det":
                            probs["online"] = np.array([b.goal_probs for b in beliefs])
                    pred = np.array([b.prediction for b in beliefs[:-1]])
                    return _rss(pred, x[1:])

                add(model, g, "online", stream)
        timing["online"] = time.perf_counter() - t0
    calibration = {"task": task, "truth": truth.goal_index, "probs": probs}
    return {
        "rows": rows,
        "goals": goal_rows,
        "discovery": discovery,
        "calibration": calibration,
        "timing": timing,
    }


def _row(name: str, task: str, model: str, goal: str, mode: str, *, rss: float, error: str) -> dict[str, Any]:
    return {
        "trajectory": name,
        "task": task,
        "model": model,
        "goal": goal,
        "strategy": f"{model}/{goal}",
        "mode": mode,
        "rss": rss,
        "error": error,
    }
