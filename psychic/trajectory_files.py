"""The trajectory file formats as plain fields: CSV (+ JSON sidecar), Parquet and NPZ.

:func:`read_fields` returns what a file holds (times, positions, axis names and the header:
goals, name, metadata) and turns every foreign failure of the readers (undecodable text, an empty
or truncated archive, a corrupt Parquet file, a member of the wrong type, NaN tokens in JSON)
into a :class:`~psychic.exceptions.ValidationError` naming the file and what is wrong with it.
:func:`write_files` writes atomically: the data file and its sidecar both or neither.
:class:`psychic.Trajectory` (``load_trajectory`` / ``save_trajectory``) is built on these.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._persist import atomic_paths, loads_strict
from .exceptions import InsufficientDataError, PsychicError, ValidationError

__all__ = [
    "FORMATS",
    "SIDECAR_SCHEMA",
    "FileFields",
    "file_format",
    "load_npz_arrays",
    "read_fields",
    "sidecar_path",
    "write_files",
]

FORMATS = (".csv", ".parquet", ".npz")
SIDECAR_SCHEMA = "psychic.trajectory-sidecar/1"
_NUMERIC_KINDS = "biuf"
_KIND_NAMES = {
    "U": "text",
    "S": "bytes",
    "O": "objects",
    "c": "complex numbers",
    "M": "dates",
    "V": "records",
}
# What NumPy's zip reader raises on a damaged archive or member.
_NPZ_FAULTS = (ValueError, EOFError, OSError, KeyError, zipfile.BadZipFile, zlib.error)


class FileFields(NamedTuple):
    """What a trajectory file holds: ``t`` (T,), ``x`` (T, D), ``axes`` (or None), the header's
    ``goals``, ``name`` and ``meta``, and ``source``, the file name(s) read (for messages)."""

    t: np.ndarray
    x: np.ndarray
    axes: tuple[str, ...] | None
    goals: Any
    name: str | None
    meta: dict[str, Any]
    source: str


def file_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValidationError(f"path: unsupported file type {suffix!r}; expected one of {', '.join(FORMATS)}")
    return suffix


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """``traj.csv`` -> ``traj.goals.json`` (goals, name and metadata of a CSV trajectory)."""
    p = Path(path)
    return p.with_name(p.stem + ".goals.json")


def _readable(p: Path) -> None:
    if not p.exists():
        raise ValidationError(f"path: no such file {str(p)!r}")
    if p.is_dir():
        raise ValidationError(f"path: {str(p)!r} is a directory; give a trajectory file")


def _header(text: str, source: str) -> dict[str, Any]:
    """A sidecar / metadata header, checked: a JSON object whose ``schema``, ``name``, ``axes``
    and ``meta`` have the types the writer gives them (``goals`` is checked by Trajectory)."""
    header = loads_strict(text, source)
    if not isinstance(header, dict):
        raise ValidationError(f"{source}: expected a JSON object, got {type(header).__name__}")
    schema = header.get("schema")
    if schema is not None and schema != SIDECAR_SCHEMA:
        raise ValidationError(f"{source}: schema {schema!r}, expected {SIDECAR_SCHEMA!r}")
    axes = header.get("axes")
    checks = (
        ("name", header.get("name") is None or isinstance(header.get("name"), str), "a string"),
        ("axes", axes is None or (isinstance(axes, list) and all(isinstance(a, str) for a in axes)),
         "a list of axis names"),
        ("meta", header.get("meta") is None or isinstance(header.get("meta"), dict), "an object"),
    )  # fmt: skip
    for key, ok, need in checks:
        if not ok:
            raise ValidationError(f"{source}: field {key!r} must be {need}, got {header[key]!r}")
    return header


def _fields(t: Any, x: Any, axes: Any, header: dict[str, Any], source: str) -> FileFields:
    return FileFields(
        t,
        x,
        tuple(axes) if axes else None,
        header.get("goals"),
        header.get("name"),
        header.get("meta") or {},
        source,
    )


# ---------------------------------------------------------------------------------- readers
def _read_csv(p: Path) -> FileFields:
    try:
        # Only newlines end a row: splitlines() would also split an axis name at a form feed.
        lines = [ln.rstrip("\r") for ln in p.read_text(encoding="utf-8").split("\n")]
    except UnicodeDecodeError:
        raise ValidationError(f"path: {p.name} is not a text CSV file (not UTF-8: binary data?)") from None
    first = lines[0].strip() if lines else ""
    names = [c.strip() for c in first.split(",")]
    if names[0] != "t" or len(names) < 2:
        raise ValidationError(
            f"path: {p.name} needs a header row starting with 't' and one column per axis "
            f"(e.g. 't,x,y,z'); got {first[:60]!r}"
        )
    rows = [ln for ln in lines[1:] if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise InsufficientDataError(f"path: {p.name} has the header {first[:60]!r} but no data rows")
    try:
        data = np.loadtxt(rows, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise ValidationError(f"path: {p.name} has a malformed row ({exc})") from None
    if data.shape[1] != len(names):
        raise ValidationError(
            f"path: {p.name} has {data.shape[1]} columns per row but {len(names)} header names {names}"
        )
    header: dict[str, Any] = {}
    side = sidecar_path(p)
    if side.exists() and not side.is_file():
        raise ValidationError(f"path: the sidecar {str(side)!r} of {p.name} is not a file")
    if side.exists():
        try:
            header = _header(side.read_text(encoding="utf-8"), f"path: {side.name}")
        except UnicodeDecodeError:
            raise ValidationError(f"path: {side.name} is not a text JSON sidecar (not UTF-8)") from None
    source = p.name + (f" (with {side.name})" if header else "")
    return _fields(data[:, 0], data[:, 1:], names[1:], header, source)


def _read_parquet(p: Path) -> FileFields:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(p)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise ValidationError(f"path: {p.name} is not a readable Parquet file ({exc})") from None
    names = table.column_names
    if not names or names[0] != "t" or len(names) < 2 or len(set(names)) != len(names):
        raise ValidationError(f"path: {p.name} needs distinct columns 't' then one per axis; got {names}")
    for name, col in zip(names, table.columns, strict=True):
        if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
            raise ValidationError(f"path: {p.name} column {name!r} holds {col.type}, expected numbers")
        if col.null_count:
            raise ValidationError(f"path: {p.name} column {name!r} has {col.null_count} missing values")
    cols = [np.asarray(c.to_numpy(), dtype=float) for c in table.columns]
    header: dict[str, Any] = {}
    raw = (table.schema.metadata or {}).get(b"psychic")
    if raw is not None:
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ValidationError(f"path: {p.name} has undecodable 'psychic' metadata") from None
        header = _header(text, f"path: {p.name} metadata")
    return _fields(cols[0], np.column_stack(cols[1:]), names[1:], header, p.name)


def load_npz_arrays(
    path: str | os.PathLike[str], names: Sequence[str], *, optional: Sequence[str] = (), what: str = "path"
) -> dict[str, np.ndarray]:
    """The arrays ``names`` (required) and ``optional`` of an ``.npz`` archive, read without
    pickles; numeric members checked to hold numbers, ``header`` a text scalar. Every failure (an
    empty, truncated or foreign file, a corrupt or object member) is a :class:`ValidationError`
    naming ``what`` (the argument) and the file."""
    p = Path(path)
    _readable(p)
    label = f"{what}: {p.name}"
    if p.stat().st_size == 0:
        raise ValidationError(f"{label} is empty (0 bytes)")
    try:
        archive = np.load(p, allow_pickle=False)
    except zipfile.BadZipFile as exc:
        raise ValidationError(f"{label} is truncated or not an NPZ archive ({exc})") from None
    except _NPZ_FAULTS as exc:
        if "pickle" in str(exc):  # NumPy took it for a pickle, which is never loaded here
            raise ValidationError(f"{label} is not an NPZ archive (a zip of .npy arrays)") from None
        raise ValidationError(f"{label} is not a readable NPZ without pickles ({exc})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValidationError(f"{label} holds a single .npy array, not an NPZ archive of named arrays")
    out = {}
    with archive as z:
        missing = sorted(set(names) - set(z.files))
        if missing:
            raise ValidationError(f"{label} lacks array(s) {missing}; it holds {sorted(z.files)}")
        for name in [*names, *(n for n in optional if n in z.files)]:
            try:
                arr = z[name]
            except _NPZ_FAULTS as exc:
                raise ValidationError(
                    f"{label} array {name!r} is not readable without pickles ({type(exc).__name__}: {exc})"
                ) from None
            want = "U" if name == "header" else _NUMERIC_KINDS
            if arr.dtype.kind not in want or (name == "header" and arr.ndim != 0):
                kind = _KIND_NAMES.get(arr.dtype.kind, str(arr.dtype))
                need = "one text string" if name == "header" else "numbers"
                raise ValidationError(
                    f"{label} array {name!r} holds {kind} (dtype {arr.dtype}, shape {arr.shape}); "
                    f"expected {need}"
                )
            out[name] = arr
    return out


def _read_npz(p: Path) -> FileFields:
    z = load_npz_arrays(p, ("t", "x"), optional=("header", "goals"))
    if "header" in z:
        header = _header(str(z["header"]), f"path: {p.name} header")
    else:
        header = {"goals": z["goals"].tolist()} if "goals" in z else {}
    return _fields(z["t"], z["x"], header.get("axes"), header, p.name)


def read_fields(path: str | os.PathLike[str]) -> FileFields:
    """The fields of a ``.csv``, ``.parquet`` or ``.npz`` trajectory file (module docstring)."""
    p = Path(path)
    fmt = file_format(p)
    _readable(p)
    reader = {".csv": _read_csv, ".parquet": _read_parquet, ".npz": _read_npz}[fmt]
    try:
        return reader(p)
    except PsychicError:
        raise
    except OSError as exc:
        raise ValidationError(f"path: cannot read {str(p)!r} ({exc.strerror or exc})") from None


# ---------------------------------------------------------------------------------- writing
def write_files(
    path: str | os.PathLike[str],
    t: np.ndarray,
    x: np.ndarray,
    goals: np.ndarray | None,
    axes: Sequence[str],
    header_json: str,
) -> Path:
    """Write a trajectory (``header_json``: its strict-JSON header) atomically; returns the path.

    ``.csv`` gets the sidecar ``<stem>.goals.json`` (replaced first, restored if the CSV cannot
    be), ``.parquet`` the header as schema metadata, ``.npz`` as the ``header`` member.
    """
    p = Path(path)
    fmt = file_format(p)
    if fmt == ".csv":
        with atomic_paths(sidecar_path(p), p) as (tmp_side, tmp):
            tmp_side.write_text(header_json)
            data = np.column_stack([t, x])
            np.savetxt(tmp, data, delimiter=",", header=",".join(["t", *axes]), comments="", fmt="%.17g")
    elif fmt == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = {"t": t, **{a: x[:, i] for i, a in enumerate(axes)}}
        table = pa.table(cols).replace_schema_metadata({b"psychic": header_json.encode()})
        with atomic_paths(p) as (tmp,):
            pq.write_table(table, str(tmp))
    else:
        goals = np.zeros((0, x.shape[1])) if goals is None else goals
        with atomic_paths(p) as (tmp,), tmp.open("wb") as fh:  # a handle: np.savez adds no suffix
            np.savez(fh, t=t, x=x, goals=goals, header=np.array(header_json))
    return p
