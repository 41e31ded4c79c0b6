"""Rerun recordings: the one module that talks to rerun-sdk (0.41), for writing and reading ``.rrd``.

Rerun's Python API changes between versions, so everything Psychic records or reads goes
through here; ``import psychic`` does not import rerun (this module imports it in functions).

Writing: :class:`Recording` opens one ``RecordingStream`` per file with an explicit
``recording_id`` and saves it with a default blueprint (:func:`default_blueprint`: a 3-D
scene, time series, an event log). Time-varying data is sent in bulk with ``send_columns`` on
two timelines, ``step`` (a sequence: the control step) and ``sim_time`` (a duration, seconds).
Closing checks that the file exists, is not empty and starts with Rerun's ``RRF2`` magic:
``RERUN=off`` in the environment (or any sink failure) makes Rerun skip the file silently, and
a recording that was not written is an error (:class:`psychic.exceptions.RecordingError`).

A :class:`psychic.Trajectory` embedded with :meth:`Recording.trajectory` is stored exactly
(float64 columns, not the float32 of ``Points3D``) on ``TRAJECTORY_ENTITY`` with its goals,
name, axes and metadata, so ``psychic.load_trajectory("x.rrd")`` (on
:func:`read_trajectory_fields`) gives it back bit for bit.

Reading uses ``rerun.chunk.RrdReader``: :func:`read_recording` gathers each entity's chunks
into one pandas table (temporal rows) and its static row.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._persist import dumps_strict, loads_nan_as_null, plain_json
from .exceptions import RecordingError, ValidationError

__all__ = [
    "MAGIC",
    "SUMMARY_ENTITY",
    "TRAJECTORY_ENTITY",
    "Recording",
    "RecordingContents",
    "TrajectoryFields",
    "default_blueprint",
    "read_recording",
    "read_summary",
    "read_trajectory_fields",
    "summary_json",
    "verify_recording",
]

MAGIC = b"RRF2"
TRAJECTORY_ENTITY = "episode/hand"
SUMMARY_ENTITY = "episode/summary"
_HEADER_SCHEMA = "psychic.rrd-trajectory/1"


def default_blueprint(
    *, scene: str = "world", series: Sequence[str] = ("series",), events: str = "events"
) -> Any:
    """A layout with the 3-D ``scene`` view on the left, one time-series view per ``series``
    origin and the ``events`` log on the right."""
    import rerun.blueprint as rrb

    right = [rrb.TimeSeriesView(origin=f"/{s}", name=s.split("/")[-1]) for s in series]
    right.append(rrb.TextLogView(origin=f"/{events}", name="events"))
    view = rrb.Spatial3DView(origin=f"/{scene}", name="scene")
    return rrb.Blueprint(
        rrb.Horizontal(view, rrb.Vertical(*right), column_shares=[3, 2]), collapse_panels=True
    )


class Recording:
    """One ``.rrd`` file, written through Rerun's bulk column API.

    Parameters
    ----------
    path : str or Path
        Output file (parent directories are created).
    recording_id : str
        Explicit id of the recording (e.g. the episode's name and seed).
    application_id : str
        Rerun application id.
    blueprint : optional
        A ``rerun.blueprint.Blueprint`` saved as the default layout; :func:`default_blueprint`
        if None.
    """

    def __init__(
        self, path: Any, *, recording_id: str, application_id: str = "psychic", blueprint: Any = None
    ):
        import rerun as rr

        if not isinstance(recording_id, str) or not recording_id:
            raise ValidationError(f"recording_id: expected a non-empty str, got {recording_id!r}")
        self.path = Path(path)
        if self.path.suffix != ".rrd":
            raise ValidationError(f"path: a recording is written to a .rrd file, got {str(self.path)!r}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self.path.unlink()  # a stale file must not pass the existence check on close
        self._rr = rr
        self.recording_id = recording_id
        self.application_id = application_id
        self._stream = rr.RecordingStream(application_id, recording_id=recording_id)
        self._stream.save(
            self.path, default_blueprint=default_blueprint() if blueprint is None else blueprint
        )
        self._closed = False

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- helpers
    def _index(self, t: Any, steps: Any) -> list[Any]:
        t = np.asarray(t, dtype=float)
        steps = np.asarray(steps, dtype=np.int64)
        if t.ndim != 1 or steps.shape != t.shape:
            raise ValidationError(f"t, steps: expected two (n,) arrays, got {t.shape} and {steps.shape}")
        return [self._rr.TimeColumn("step", sequence=steps), self._rr.TimeColumn("sim_time", duration=t)]

    def _send(self, entity: str, t: Any, steps: Any, columns: Any) -> None:
        self._stream.send_columns(entity, indexes=self._index(t, steps), columns=columns, strict=True)

    def _log_static(self, entity: str, *archetypes: Any) -> None:
        self._stream.log(entity, *archetypes, static=True, strict=True)

    # ------------------------------------------------------------ static data
    def boxes(
        self, entity: str, centers: Any, half_sizes: Any, *, labels: Any = None, colors: Any = None
    ) -> None:
        """Fixed boxes (m), e.g. a table."""
        self._log_static(
            entity, self._rr.Boxes3D(centers=centers, half_sizes=half_sizes, labels=labels, colors=colors)
        )

    def points(
        self, entity: str, positions: Any, *, radii: Any = None, labels: Any = None, colors: Any = None
    ) -> None:
        """Fixed points (m), e.g. the known goals."""
        self._log_static(
            entity, self._rr.Points3D(positions=positions, radii=radii, labels=labels, colors=colors)
        )

    def text(self, entity: str, markdown: str) -> None:
        """A static Markdown document (e.g. the episode summary)."""
        rr = self._rr
        self._log_static(entity, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))

    def values(self, entity: str, **values: Any) -> None:
        """Static named values (``AnyValues``): strings or float64 arrays, stored as given."""
        self._log_static(entity, self._rr.AnyValues(**values))

    # ---------------------------------------------------------- time series
    def series(
        self, entity: str, t: Any, steps: Any, values: Any, *, names: Any = None, colors: Any = None
    ) -> None:
        """Scalar series: ``values`` (n,) or (n, k), one line per column, in one bulk send."""
        v = np.asarray(values, dtype=float)
        v2 = v.reshape(v.shape[0], -1)
        cols = self._rr.Scalars.columns(scalars=v2.ravel()).partition(np.full(v2.shape[0], v2.shape[1]))
        self._send(entity, t, steps, cols)
        if names is not None or colors is not None:
            self._log_static(entity, self._rr.SeriesLines(names=names, colors=colors))

    def point_track(
        self, entity: str, t: Any, steps: Any, positions: Any, *, radius: float = 0.01, color: Any = None
    ) -> None:
        """One moving point (n, 3) m: one per row, the columns' default partition (no loop over rows)."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        self._send(entity, t, steps, self._rr.Points3D.columns(positions=pos))
        self._log_static(entity, self._rr.Points3D.from_fields(radii=radius, colors=color))

    def point_sets(
        self,
        entity: str,
        t: Any,
        steps: Any,
        sets: Sequence[Any],
        *,
        radius: float = 0.005,
        color: Any = None,
    ) -> None:
        """A set of points per row (each (m_i, 3) m), e.g. a credible region at a few steps."""
        arrays = [np.asarray(s, dtype=float).reshape(-1, 3) for s in sets]
        flat = np.concatenate(arrays) if arrays else np.zeros((0, 3))
        cols = self._rr.Points3D.columns(positions=flat).partition([a.shape[0] for a in arrays])
        self._send(entity, t, steps, cols)
        self._log_static(entity, self._rr.Points3D.from_fields(radii=radius, colors=color))

    def box_track(
        self, entity: str, t: Any, steps: Any, centers: Any, half_size: Any, *, color: Any = None
    ) -> None:
        """One moving box: centres (n, 3) m, a fixed half size (3,) m."""
        c = np.asarray(centers, dtype=float).reshape(-1, 3)
        self._send(entity, t, steps, self._rr.Boxes3D.columns(centers=c))
        self._log_static(entity, self._rr.Boxes3D.from_fields(half_sizes=[half_size], colors=color))

    def strips(self, entity: str, t: Any, steps: Any, strips: Any, *, color: Any = None) -> None:
        """One line strip per row: ``strips`` (n, m, 3) m, e.g. a plan over the horizon at each step."""
        s = np.asarray(strips, dtype=float)
        cols = self._rr.LineStrips3D.columns(strips=s).partition(np.ones(s.shape[0], dtype=int))
        self._send(entity, t, steps, cols)
        if color is not None:
            self._log_static(entity, self._rr.LineStrips3D.from_fields(colors=color))

    def events(
        self, entity: str, t: Any, steps: Any, texts: Sequence[str], *, levels: Sequence[str] | None = None
    ) -> None:
        """Text events at their times (levels ``"INFO"``, ``"WARN"``, ...)."""
        if len(texts) == 0:
            return
        lv = ["INFO"] * len(texts) if levels is None else list(levels)
        self._send(entity, t, steps, self._rr.TextLog.columns(text=list(texts), level=lv))

    def columns(self, entity: str, t: Any, steps: Any, /, **columns: Any) -> None:
        """Exact named float64 columns (``AnyValues``), one value per row."""
        import pyarrow as pa

        cols: dict[str, Any] = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
        for k, v in cols.items():  # a 1-D column as the list<double> (one value per row) AnyValues
            if v.ndim == 1:  # builds from it, without its Python loop over the elements
                cols[k] = pa.ListArray.from_arrays(np.arange(v.size + 1, dtype=np.int32), pa.array(v))
        self._send(entity, t, steps, self._rr.AnyValues.columns(**cols))

    def trajectory(self, traj: Any, steps: Any = None, *, entity: str = TRAJECTORY_ENTITY) -> None:
        """Embed a :class:`psychic.Trajectory` exactly (t, one float64 column per axis; goals,
        name, axes and meta static)."""
        if not all(hasattr(traj, a) for a in ("t", "x", "axes", "goals", "name", "meta", "n_samples")):
            raise ValidationError(f"traj: expected a Trajectory, got {type(traj).__name__}")
        steps = np.arange(traj.n_samples) if steps is None else steps
        self.columns(entity, traj.t, steps, t=traj.t, **{a: traj.x[:, i] for i, a in enumerate(traj.axes)})
        header = {
            "schema": _HEADER_SCHEMA,
            "name": traj.name,
            "axes": list(traj.axes),
            "goals": None if traj.goals is None else traj.goals.tolist(),
            "meta": traj.meta,
        }
        header = plain_json(header, nonfinite_as_none=False)  # NaN in meta is refused, not written
        self.values(entity, header=dumps_strict(header, "header", indent=None))

    # ----------------------------------------------------------------- close
    def close(self) -> Path:
        """Flush and close the file; raise :class:`RecordingError` if it was not written."""
        if self._closed:
            return self.path
        self._closed = True
        self._stream.flush()
        self._stream.disconnect()
        check_file(self.path)
        return self.path


def summary_json(summary: Mapping[str, Any]) -> str:
    """``summary`` as strict JSON for :meth:`Recording.values` (read back by :func:`read_summary`):
    numpy values as plain numbers, a figure that does not apply (NaN, infinity) as null."""
    return dumps_strict(plain_json(summary), "summary", indent=None)


def check_file(path: str | os.PathLike[str]) -> None:
    """Raise :class:`RecordingError` unless ``path`` exists, is non-empty and starts with ``RRF2``."""
    p = Path(path)
    hint = " (RERUN=off in the environment disables writing recordings)" if os.environ.get("RERUN") else ""
    if not p.exists():
        raise RecordingError(f"path: the recording {str(p)!r} was not written{hint}")
    with p.open("rb") as fh:
        head = fh.read(len(MAGIC))
    if not head:
        raise RecordingError(f"path: the recording {str(p)!r} is empty{hint}")
    if head != MAGIC:
        raise RecordingError(
            f"path: {str(p)!r} is not a Rerun recording (starts with {head!r}, not {MAGIC!r})"
        )


def verify_recording(path: str | os.PathLike[str]) -> None:
    """Check the magic, then run ``rerun rrd verify`` (shipped with rerun-sdk) on the file.

    ``rerun rrd verify`` alone accepts a non-``.rrd`` file ("0 files verified"), hence both.
    """
    check_file(path)
    exe = shutil.which("rerun")
    if exe is None:
        raise RecordingError("rerun: the 'rerun' command of rerun-sdk is not on PATH; cannot verify the file")
    res = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    out = res.stdout + res.stderr
    if res.returncode != 0 or "1 file verified without error" not in out:
        raise RecordingError(
            f"path: 'rerun rrd verify {path}' failed (exit {res.returncode}): {out.strip()[-400:]}"
        )


# ---------------------------------------------------------------------- reading
class RecordingContents(NamedTuple):
    """What :func:`read_recording` found: ids, per-entity temporal tables and static rows.

    ``temporal[entity]`` is a pandas DataFrame with the ``step`` and ``sim_time`` columns (and
    ``log_time`` for rows logged one at a time) and one column per component, sorted by
    ``step``; ``static[entity]`` maps component names to the static value.
    """

    application_id: str
    recording_id: str
    temporal: Mapping[str, Any]
    static: Mapping[str, Mapping[str, Any]]


def read_recording(path: str | os.PathLike[str]) -> RecordingContents:
    """Read an ``.rrd`` file back with ``rerun.chunk.RrdReader`` (no parser of our own)."""
    import pandas as pd
    from rerun.chunk import RrdReader

    check_file(path)
    try:
        reader = RrdReader(str(path))
        stores = reader.recordings()
        if not stores:
            raise RecordingError(f"path: {str(path)!r} holds no recording store")
        chunks = reader.stream(store=stores[0]).to_chunks()
    except RecordingError:
        raise
    except Exception as exc:  # rerun raises its own types for corrupt files
        raise RecordingError(f"path: cannot read the recording {str(path)!r} ({exc})") from None
    temporal: dict[str, list[Any]] = {}
    static: dict[str, dict[str, Any]] = {}
    for ch in chunks:
        entity = ch.entity_path.lstrip("/")
        df = ch.to_record_batch().to_pandas()
        df = df[[c for c in df.columns if not c.startswith("rerun.")]]
        if ch.is_static:
            row = static.setdefault(entity, {})
            for c in df.columns:
                row[c] = df[c].iloc[-1]
        else:
            temporal.setdefault(entity, []).append(df)
    tables = {}
    for entity, parts in temporal.items():
        df = pd.concat(parts, ignore_index=True)
        tables[entity] = df.sort_values("step", kind="stable").reset_index(drop=True) if "step" in df else df
    return RecordingContents(stores[0].application_id, stores[0].recording_id, tables, static)


def unwrap(cell: Any) -> Any:
    """One logged value from a table cell (Rerun stores each row's component as a list)."""
    arr = np.asarray(cell)
    return arr[0] if arr.shape == (1,) else arr


def column(table: Any, name: str) -> np.ndarray:
    """A float column of single values as an (n,) float64 array."""
    return np.array([np.asarray(c, dtype=float)[0] for c in table[name]], dtype=float)


class TrajectoryFields(NamedTuple):
    """The constructor arguments of the trajectory embedded in a recording."""

    t: np.ndarray
    x: np.ndarray
    goals: Any
    name: str
    meta: dict[str, Any]
    axes: tuple[str, ...]


def read_trajectory_fields(
    path: str | os.PathLike[str], *, entity: str = TRAJECTORY_ENTITY
) -> TrajectoryFields:
    """The trajectory embedded by :meth:`Recording.trajectory`, exactly as written
    (``psychic.load_trajectory`` builds the :class:`psychic.Trajectory` from it)."""
    contents = read_recording(path)
    if entity not in contents.temporal or "header" not in contents.static.get(entity, {}):
        raise RecordingError(
            f"path: {str(path)!r} holds no trajectory at entity {entity!r}; entities are "
            f"{sorted(set(contents.temporal) | set(contents.static))}"
        )
    header = loads_nan_as_null(str(unwrap(contents.static[entity]["header"])), f"{path}: {entity} header")
    if header.get("schema") != _HEADER_SCHEMA:
        raise RecordingError(
            f"path: trajectory header schema {header.get('schema')!r}, expected {_HEADER_SCHEMA!r}"
        )
    table = contents.temporal[entity]
    axes = tuple(header["axes"])
    x = np.column_stack([column(table, a) for a in axes])
    return TrajectoryFields(
        column(table, "t"), x, header.get("goals"), header.get("name", ""), header.get("meta") or {}, axes
    )


def read_summary(path: str | os.PathLike[str], *, entity: str = SUMMARY_ENTITY) -> dict[str, Any]:
    """The JSON summary stored as static ``json`` at ``entity`` (see :meth:`Recording.values`)."""
    contents = read_recording(path)
    row = contents.static.get(entity, {})
    if "json" not in row:
        raise RecordingError(f"path: {str(path)!r} holds no summary at entity {entity!r}")
    return loads_nan_as_null(str(unwrap(row["json"])), f"{path}: {entity} summary")
