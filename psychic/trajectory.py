"""The :class:`Trajectory` value type and its file formats (CSV + JSON sidecar, Parquet, NPZ)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._persist import dumps_strict
from ._validation import as_array, as_time, check_domain
from .exceptions import InsufficientDataError, PsychicError, RecordingError, ValidationError
from .trajectory_files import SIDECAR_SCHEMA, FileFields, file_format, read_fields, sidecar_path, write_files

__all__ = [
    "Trajectory",
    "check_trajectory",
    "default_axes",
    "load_trajectory",
    "nearest_goal_index",
    "save_trajectory",
    "sidecar_path",
]

_DEFAULT_AXES = ("x", "y", "z")


def default_axes(n_axes: int) -> tuple[str, ...]:
    """Axis names of a record without names: x, y, z for up to three axes, else x0, x1, ..."""
    return _DEFAULT_AXES[:n_axes] if n_axes <= 3 else tuple(f"x{i}" for i in range(n_axes))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled hand trajectory.

    Parameters
    ----------
    t : array (T,)
        Sample times in seconds, strictly increasing. Sampling may be irregular.
    x : array (T, D)
        Hand position in metres, one column per Cartesian axis.
    goals : array (K, D), optional
        Known candidate goals in metres.
    name : str
        Free-form identifier.
    meta : mapping
        JSON-serialisable metadata (operator id, units, source).
    axes : sequence of str, optional
        Axis names; defaults to ``x, y, z`` (or ``x0, x1, ...`` beyond three axes).
    """

    t: np.ndarray
    x: np.ndarray
    goals: np.ndarray | None = None
    name: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)
    axes: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        t = as_time("t", self.t)
        x = as_array("x", self.x, ndim=2)
        if x.shape[0] != t.shape[0]:
            raise ValidationError(f"x: expected {t.shape[0]} rows (one per sample of t), got {x.shape[0]}")
        if x.shape[1] < 1:
            raise ValidationError("x: expected at least one axis (column), got 0")
        d = x.shape[1]
        goals = None
        if self.goals is not None:
            goals = as_array("goals", self.goals, ndim=(1, 2))
            if goals.ndim == 1:
                goals = goals.reshape(1, -1)
            if goals.shape[1] != d:
                raise ValidationError(
                    f"goals: expected shape (K, {d}) to match x's {d} axes, got {goals.shape}"
                )
            if goals.shape[0] == 0:
                goals = None
        if self.axes is None:
            axes = default_axes(d)
        else:
            axes = tuple(str(a) for a in self.axes)
            if len(axes) != d or len(set(axes)) != d:
                raise ValidationError(f"axes: expected {d} distinct names, got {list(axes)}")
            for a in axes:
                # Names become CSV header fields and Parquet columns: keep them plain.
                if not a or a != a.strip() or any(c in a for c in ',\n\r"') or a == "t":
                    raise ValidationError(
                        f"axes: {a!r} is not a usable axis name (non-empty, no commas, quotes or "
                        "line breaks, no surrounding spaces, not 't')"
                    )
        if not isinstance(self.name, str):
            raise ValidationError(f"name: expected a str, got {type(self.name).__name__}")
        if not isinstance(self.meta, Mapping):
            raise ValidationError(f"meta: expected a mapping, got {type(self.meta).__name__}")
        object.__setattr__(self, "t", _frozen(t))
        object.__setattr__(self, "x", _frozen(x))
        object.__setattr__(self, "goals", None if goals is None else _frozen(goals))
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "meta", dict(self.meta))

    # ------------------------------------------------------------------ views
    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_axes(self) -> int:
        return int(self.x.shape[1])

    @property
    def dt(self) -> np.ndarray:
        """Per-step sampling interval (T-1,) in seconds."""
        return np.diff(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def increments(self) -> np.ndarray:
        """Per-step displacement ``x[i+1] - x[i]`` (T-1, D) in metres."""
        return np.diff(self.x, axis=0)

    def __len__(self) -> int:
        return self.n_samples

    def __repr__(self) -> str:
        k = 0 if self.goals is None else self.goals.shape[0]
        return (
            f"Trajectory(name={self.name!r}, T={self.n_samples}, D={self.n_axes}, "
            f"duration={self.duration:.3g} s, goals={k})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Trajectory):
            return NotImplemented
        same_goals = (self.goals is None and other.goals is None) or (
            self.goals is not None and other.goals is not None and np.array_equal(self.goals, other.goals)
        )
        return (
            np.array_equal(self.t, other.t)
            and np.array_equal(self.x, other.x)
            and same_goals
            and self.name == other.name
            and self.axes == other.axes
            and dict(self.meta) == dict(other.meta)
        )

    __hash__ = None  # type: ignore[assignment]

    def slice(self, start: int | None = None, stop: int | None = None) -> Trajectory:
        """The samples ``start:stop`` as a new trajectory (goals and metadata kept)."""
        return Trajectory(self.t[start:stop], self.x[start:stop], self.goals, self.name, self.meta, self.axes)

    def with_goals(self, goals: Any) -> Trajectory:
        return Trajectory(self.t, self.x, goals, self.name, self.meta, self.axes)


def nearest_goal_index(points: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Index (n,) of the goal (K, D) nearest to each point (n, D), Euclidean."""
    return np.argmin(((points[:, None, :] - goals[None]) ** 2).sum(axis=2), axis=1)


# ---------------------------------------------------------------------- I/O
def _header_json(traj: Trajectory) -> str:
    """The strict-JSON header (sidecar, Parquet metadata, NPZ member); names a bad ``meta`` value."""
    meta = dumps_strict(_jsonable(traj.meta), "meta", indent=None)
    header = {
        "schema": SIDECAR_SCHEMA,
        "name": traj.name,
        "axes": list(traj.axes or ()),
        "goals": None if traj.goals is None else traj.goals.tolist(),
        "meta": json.loads(meta),
    }
    return dumps_strict(header, "header")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {(k if isinstance(k, str) else str(k)): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def save_trajectory(traj: Trajectory, path: str | os.PathLike[str]) -> Path:
    """Write ``traj`` to ``.csv`` (+ ``<stem>.goals.json`` sidecar), ``.parquet`` or ``.npz``.

    The header (name, axes, goals, ``meta``) must be strict JSON (``meta`` with NaN, inf or a
    non-JSON object is a :class:`ValidationError` naming the key, raised before anything is
    written); the files are written atomically, a CSV and its sidecar both or neither.
    """
    if not isinstance(traj, Trajectory):
        raise ValidationError(f"traj: expected a Trajectory, got {type(traj).__name__}")
    p = Path(path)
    file_format(p)
    return write_files(p, traj.t, traj.x, traj.goals, list(traj.axes or ()), _header_json(traj))


def load_trajectory(
    path: str | os.PathLike[str], *, goals: Sequence[Sequence[float]] | np.ndarray | None = None
) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory` or by hand.

    A CSV needs a header ``t,<axis>,<axis>...``; goals come from the sidecar ``<stem>.goals.json``
    when it exists, or from ``goals`` (which takes precedence). A Rerun recording (``.rrd``)
    gives back the trajectory embedded in it (:func:`psychic.record.read_trajectory_fields`).

    A file that cannot be read, or whose content is not a valid trajectory, raises a
    :class:`ValidationError` naming the file and what is wrong (a :class:`RecordingError` for a
    damaged ``.rrd``).
    """
    p = Path(path)
    if p.suffix.lower() == ".rrd":
        f = _read_rrd(p)
    else:
        f = read_fields(p)
    try:
        traj = Trajectory(
            f.t, f.x, goals=f.goals if goals is None else None, name=p.stem if f.name is None else f.name,
            meta=f.meta, axes=f.axes,
        )  # fmt: skip
    except ValidationError as exc:
        raise ValidationError(f"path: {f.source}: {exc}") from None
    return traj if goals is None else traj.with_goals(goals)


def _read_rrd(p: Path) -> FileFields:
    from .record import read_trajectory_fields  # imports rerun, so only for .rrd files

    if not p.exists():
        raise ValidationError(f"path: no such file {str(p)!r}")
    if p.is_dir():
        raise ValidationError(f"path: {str(p)!r} is a directory; give a recording file")
    try:
        f = read_trajectory_fields(p)
    except PsychicError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise RecordingError(
            f"path: cannot read the trajectory in {str(p)!r} ({type(exc).__name__}: {exc})"
        ) from None
    return FileFields(f.t, f.x, f.axes, f.goals, f.name, f.meta, p.name)


def check_trajectory(traj: object, *, min_samples: int, name: str = "traj") -> Trajectory:
    """``traj`` itself when it is a :class:`Trajectory` of at least ``min_samples`` samples inside
    the estimators' domain: |x| and |goals| <= 1e6 m, |t| <= 1e12 s, steps >= 1e-6 s (there every
    moment the estimators form, up to increments to the sixth power per second, is finite)."""
    if not isinstance(traj, Trajectory):
        raise ValidationError(
            f"{name}: expected a psychic.Trajectory, got {type(traj).__name__} "
            "(build one with Trajectory(t, x))"
        )
    if traj.n_samples < min_samples:
        raise InsufficientDataError(
            f"{name}: needs at least {min_samples} samples for this estimate, got {traj.n_samples}"
        )
    check_domain(name, traj.t, traj.x, traj.goals)
    return traj
