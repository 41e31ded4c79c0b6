"""An episode's Rerun recording, written from its record after the loop (one ``.rrd`` per episode).

Entities (all positions in metres in the robot's frame, timelines ``step`` and ``sim_time``):

- ``world/table``, ``world/pedestals`` (static boxes), ``world/goals/known`` and
  ``world/goals/unlisted`` (static points);
- ``world/robot``, ``world/hand`` (true), ``world/hand_sample`` (what the controller received),
  ``world/object`` (the box of pick and place);
- ``world/plan`` and ``world/rollout`` (the MPC's plan and the operator rollout it tracked, one
  strip per step), ``world/belief/goal`` and ``world/belief/dynamic_goal``;
- ``world/reach/<h>s``: the 90 % credible region of the reachability set (eq 14, propagated
  form, coarse grid) ``h`` seconds ahead from the hand, as points, at a few steps (spread over
  the steps where the record kept the belief's model);
- ``series/belief/weights`` (one line per known goal), ``series/belief/settled``,
  ``series/alpha``, ``series/solve_time_ms``, ``series/km/<field>`` (x, y, z) for the KM terms;
- ``events``: true jumps, detected jumps, the change of mind, grasp / release / success,
  fallbacks;
- ``episode/hand``: the hand track exactly (``psychic.load_trajectory`` reads it back);
- ``episode/summary``: the metrics as JSON and as a Markdown table.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from psychic.reachability import reachability_batch
from psychic.record import SUMMARY_ENTITY, Recording, default_blueprint, summary_json

from .episode import Episode

__all__ = ["REACH_HORIZONS", "SERIES", "episode_summary", "summary_markdown", "write_recording"]

REACH_HORIZONS = (0.5, 1.0, 2.0)
SERIES = ("series/belief", "series/alpha", "series/solve_time_ms", "series/km")
_AXES = ("x", "y", "z")


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary dict as a two-column Markdown table."""
    lines = ["| metric | value |", "|:--|--:|"]
    for key, value in summary.items():
        if isinstance(value, float):
            value = "—" if math.isnan(value) else f"{value:.4g}"
        lines.append(f"| {key} | {value} |")
    return "\n".join(lines)


def episode_summary(episode: Episode) -> dict[str, Any]:
    """What ``psychic review`` prints: identity, metrics and timing (JSON-ready)."""
    m = episode.metrics.to_dict()
    return {
        "scene": episode.scene.name,
        "controller": episode.controller,
        "inference": episode.inference,
        "seed": episode.seed,
        "operator": episode.operator["kind"],
        **m,
        "wall_time": episode.wall_time,
    }


def _reach_sets(episode: Episode, n_sets: int) -> tuple[list[int], dict[float, list[np.ndarray]]]:
    """Credible regions at ``n_sets`` steps spread evenly over the steps with a kept model."""
    scene, rec = episode.scene, episode.record
    goals = scene.known_goals
    steps, sets = [], {h: [] for h in REACH_HORIZONS}
    kept = sorted(rec.models)
    chosen = (
        [kept[i] for i in np.unique(np.linspace(0, len(kept) - 1, n_sets).round().astype(int))]
        if kept
        else []
    )
    models, starts, grids = [], [], []
    for k in chosen:
        x_s = rec.sample[k]
        if not np.all(np.isfinite(x_s)):
            continue
        lo = np.minimum(goals.min(axis=0), x_s) - 0.1
        hi = np.maximum(goals.max(axis=0), x_s) + 0.1
        steps.append(k)
        models.append(rec.models[k])
        starts.append(x_s)
        grids.append([np.linspace(lo[i], hi[i], 16) for i in range(3)])
    # One batch: the sets' density series in one pass, the same values as one call per set.
    for rs in reachability_batch(models, starts, goals, list(REACH_HORIZONS), grids, form="propagated"):
        centres = np.stack(np.meshgrid(*rs.axes, indexing="ij"), axis=-1)
        for h in REACH_HORIZONS:
            sets[h].append(centres[rs.credible(0.9, horizon=h)])
    return steps, sets


def _events(episode: Episode) -> tuple[list[int], list[str], list[str]]:
    rec = episode.record
    out: list[tuple[int, str, str]] = [(k, text, "INFO") for k, text in rec.events]
    for k in np.flatnonzero(rec.jumped.any(axis=1)):
        axes = ",".join(a for a, j in zip(_AXES, rec.jumped[k], strict=True) if j)
        out.append(
            (int(k), f"jump (truth) on {axes}" + (" synchronous" if rec.synchronous[k] else ""), "DEBUG")
        )
    for k in np.flatnonzero(rec.belief_jump.any(axis=1)):
        axes = ",".join(a for a, j in zip(_AXES, rec.belief_jump[k], strict=True) if j)
        out.append((int(k), f"jump detected on {axes}", "INFO"))
    for k in np.flatnonzero(np.diff(rec.goal_index)) + 1:
        out.append((int(k), f"operator's goal -> {int(rec.goal_index[k])} (change of intent)", "WARN"))
    for k, f in enumerate(rec.fallback.tolist()):
        if f:
            out.append((k, f"fallback: {f} ({rec.status[k]})", "WARN"))
    out.sort(key=lambda e: e[0])
    return [e[0] for e in out], [e[1] for e in out], [e[2] for e in out]


def write_recording(episode: Episode, path: str | Path, *, reach: bool = True, reach_sets: int = 4) -> Path:
    """Write ``episode`` to ``path`` (``.rrd``) in bulk and check the file (module docstring).

    ``reach_sets`` reachability sets (16^3 grids, computed in one batch: about 10-20 ms for four)
    are drawn at steps spread over the episode; ``reach=False`` leaves them out.

    Raises :class:`psychic.exceptions.RecordingError` when the file was not written.
    """
    scene, rec = episode.scene, episode.record
    t, steps = rec.t, np.arange(rec.n_steps)
    blueprint = default_blueprint(scene="world", series=SERIES, events="events")
    with Recording(path, recording_id=episode.name, application_id="psychic", blueprint=blueprint) as out:
        names, centres, halves = scene.static_boxes()
        out.boxes("world/table", centres[:1], halves[:1], labels=names[:1], colors=[[140, 115, 90]])
        if len(names) > 1:
            out.boxes("world/pedestals", centres[1:], halves[1:], labels=names[1:], colors=[[150, 150, 150]])
        k = scene.known_goals.shape[0]
        out.points(
            "world/goals/known", scene.known_goals, radii=0.015, labels=[f"g{i}" for i in range(k)],
            colors=[[60, 180, 75]],
        )  # fmt: skip
        if scene.operator_goals.shape[0] > k:
            out.points("world/goals/unlisted", scene.operator_goals[k:], radii=0.015, colors=[[230, 25, 75]])
        out.point_track("world/robot", t, steps, rec.p, radius=0.02, color=[0, 90, 230])
        out.point_track("world/hand", t, steps, rec.hand, radius=0.012, color=[245, 130, 48])
        have = np.all(np.isfinite(rec.sample), axis=1)
        out.point_track("world/hand_sample", t[have], steps[have], rec.sample[have], radius=0.008)
        if rec.object_p is not None:
            half = [scene.object_half] * 3
            out.box_track("world/object", t, steps, rec.object_p, half, color=[230, 130, 25])
        planned = np.all(np.isfinite(rec.plan), axis=(1, 2))
        if planned.any():
            out.strips("world/plan", t[planned], steps[planned], rec.plan[planned], color=[0, 90, 230])
        rolled = np.all(np.isfinite(rec.rollout), axis=(1, 2))
        if rolled.any():
            out.strips("world/rollout", t[rolled], steps[rolled], rec.rollout[rolled], color=[245, 130, 48])
        believed = np.all(np.isfinite(rec.belief_goal), axis=1)
        if believed.any():
            tb, sb = t[believed], steps[believed]
            out.point_track(
                "world/belief/goal", tb, sb, rec.belief_goal[believed], radius=0.025, color=[60, 180, 75]
            )
            out.point_track("world/belief/dynamic_goal", tb, sb, rec.dynamic_goal[believed], radius=0.01)
            names_k = [f"g{i}" for i in range(k)]
            out.series("series/belief/weights", tb, sb, rec.goal_weights[believed], names=names_k)
            out.series("series/belief/settled", tb, sb, rec.settled[believed], names=["settled"])
            for f, values in rec.km.items():
                out.series(f"series/km/{f}", tb, sb, values[believed], names=[f"{f} {a}" for a in _AXES])
        out.series("series/alpha", t, steps, rec.alpha, names=["alpha"])
        out.series("series/solve_time_ms", t, steps, rec.solve_time * 1e3, names=["solve time (ms)"])
        if reach and rec.models:
            r_steps, sets = _reach_sets(episode, reach_sets)
            if r_steps:
                for h, pts in sets.items():
                    out.point_sets(f"world/reach/{h:g}s", t[r_steps], r_steps, pts, radius=0.006)
        ev_steps, texts, levels = _events(episode)
        out.events("events", t[ev_steps], ev_steps, texts, levels=levels)
        out.trajectory(episode.hand_track)
        summary = episode_summary(episode)
        out.values(SUMMARY_ENTITY, json=summary_json(summary))
        out.text(SUMMARY_ENTITY, summary_markdown(summary))
    return out.path
