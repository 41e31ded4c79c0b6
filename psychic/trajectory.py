"""The :class:`Trajectory` value type and its file formats (CSV + JSON sidecar, Parquet, NPZ)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import as_array, as_time
from .exceptions import InsufficientDataError, ValidationError

__all__ = [
    "Trajectory",
    "check_trajectory",
    "default_axes",
    "load_trajectory",
    "nearest_goal_index",
    "save_trajectory",
]

_DEFAULT_AXES = ("x", "y", "z")
_SIDECAR_SCHEMA = "psychic.trajectory-sidecar/1"
_FORMATS = (".csv", ".parquet", ".npz")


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
def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in _FORMATS:
        raise ValidationError(
            f"path: unsupported file type {suffix!r}; expected one of {', '.join(_FORMATS)}"
        )
    return suffix


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """``traj.csv`` -> ``traj.goals.json`` (goals, name and metadata of a CSV trajectory)."""
    p = Path(path)
    return p.with_name(p.stem + ".goals.json")


def _header_json(traj: Trajectory) -> dict[str, Any]:
    return {
        "schema": _SIDECAR_SCHEMA,
        "name": traj.name,
        "axes": list(traj.axes or ()),
        "goals": None if traj.goals is None else traj.goals.tolist(),
        "meta": _jsonable(traj.meta),
    }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _read_header(text: str, source: str) -> dict[str, Any]:
    try:
        header = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValidationError(f"{source}: not valid JSON ({exc})") from None
    if not isinstance(header, dict):
        raise ValidationError(f"{source}: expected a JSON object, got {type(header).__name__}")
    return header


def save_trajectory(traj: Trajectory, path: str | os.PathLike[str]) -> Path:
    """Write ``traj`` to ``.csv`` (+ ``<stem>.goals.json`` sidecar), ``.parquet`` or ``.npz``."""
    if not isinstance(traj, Trajectory):
        raise ValidationError(f"traj: expected a Trajectory, got {type(traj).__name__}")
    p = Path(path)
    fmt = _format(p)
    p.parent.mkdir(parents=True, exist_ok=True)
    axes = list(traj.axes or ())
    if fmt == ".csv":
        data = np.column_stack([traj.t, traj.x])
        np.savetxt(p, data, delimiter=",", header=",".join(["t", *axes]), comments="", fmt="%.17g")
        sidecar_path(p).write_text(json.dumps(_header_json(traj), indent=2))
    elif fmt == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = {"t": traj.t, **{a: traj.x[:, i] for i, a in enumerate(axes)}}
        table = pa.table(cols).replace_schema_metadata({b"psychic": json.dumps(_header_json(traj)).encode()})
        pq.write_table(table, p)
    else:
        goals = np.zeros((0, traj.n_axes)) if traj.goals is None else traj.goals
        np.savez(p, t=traj.t, x=traj.x, goals=goals, header=np.array(json.dumps(_header_json(traj))))
    return p


def load_trajectory(
    path: str | os.PathLike[str], *, goals: Sequence[Sequence[float]] | np.ndarray | None = None
) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory` or by hand.

    A CSV needs a header ``t,<axis>,<axis>...``; goals come from the sidecar ``<stem>.goals.json``
    when it exists, or from ``goals`` (which takes precedence). A Rerun recording (``.rrd``)
    gives back the trajectory embedded in it (:func:`psychic.record.read_trajectory_fields`).
    """
    p = Path(path)
    if p.suffix.lower() == ".rrd":
        from .record import read_trajectory_fields  # imports rerun, so only for .rrd files

        if not p.exists():
            raise ValidationError(f"path: no such file {str(p)!r}")
        f = read_trajectory_fields(p)
        return Trajectory(f.t, f.x, f.goals if goals is None else goals, f.name, f.meta, f.axes)
    fmt = _format(p)
    if not p.exists():
        raise ValidationError(f"path: no such file {str(p)!r}")
    header: dict[str, Any] = {}
    if fmt == ".csv":
        with p.open() as fh:
            first = fh.readline().strip()
        names = [c.strip() for c in first.split(",")]
        if not names or names[0] != "t" or len(names) < 2:
            raise ValidationError(
                f"path: {p.name} needs a header row starting with 't' and one column per axis "
                f"(e.g. 't,x,y,z'); got {first[:60]!r}"
            )
        try:
            data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as exc:
            raise ValidationError(f"path: {p.name} has a malformed row ({exc})") from None
        if data.shape[1] != len(names):
            raise ValidationError(f"path: {p.name} has {data.shape[1]} columns but {len(names)} header names")
        t, x, axes = data[:, 0], data[:, 1:], names[1:]
        side = sidecar_path(p)
        if side.exists():
            header = _read_header(side.read_text(), side.name)
    elif fmt == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(p)
        names = table.column_names
        if not names or names[0] != "t" or len(names) < 2:
            raise ValidationError(f"path: {p.name} needs columns 't' then one per axis; got {names}")
        t = table.column("t").to_numpy()
        axes = names[1:]
        x = np.column_stack([table.column(a).to_numpy() for a in axes])
        raw = (table.schema.metadata or {}).get(b"psychic")
        if raw is not None:
            header = _read_header(raw.decode(), f"{p.name} metadata")
    else:
        try:
            with np.load(p, allow_pickle=False) as z:
                missing = {"t", "x"} - set(z.files)
                if missing:
                    raise ValidationError(f"path: {p.name} lacks array(s) {sorted(missing)}")
                t, x = z["t"], z["x"]
                if "header" in z.files:
                    header = _read_header(str(z["header"]), f"{p.name} header")
                elif "goals" in z.files:
                    header = {"goals": z["goals"].tolist()}
        except ValueError as exc:
            if isinstance(exc, ValidationError):
                raise
            raise ValidationError(f"path: {p.name} is not a readable NPZ without pickles ({exc})") from None
        axes = header.get("axes") or None
    g = goals if goals is not None else header.get("goals")
    return Trajectory(
        t,
        x,
        goals=g,
        name=str(header.get("name", p.stem)),
        meta=header.get("meta") or {},
        axes=tuple(axes) if axes else None,
    )


def check_trajectory(traj: object, *, min_samples: int, name: str = "traj") -> Trajectory:
    """``traj`` itself when it is a :class:`Trajectory` of at least ``min_samples`` samples."""
    if not isinstance(traj, Trajectory):
        raise ValidationError(
            f"{name}: expected a psychic.Trajectory, got {type(traj).__name__} "
            "(build one with Trajectory(t, x))"
        )
    if traj.n_samples < min_samples:
        raise InsufficientDataError(
            f"{name}: needs at least {min_samples} samples for this estimate, got {traj.n_samples}"
        )
    return traj
