"""Schema-versioned JSON for fitted models (never pickle), strict JSON and atomic writes.

A model file is one JSON object::

    {"schema": "psychic.operator", "schema_version": 1, "kind": "sindy" | "nll" | "linear",
     "psychic_version": "...", "units": {...}, "model": {...}}

JSON here is strict both ways: ``NaN`` and ``Infinity`` are neither written (:func:`dumps_strict`
names the offending field) nor read (:func:`loads_strict`). Every file is written atomically
(:func:`atomic_paths`: temporary files beside the targets, then ``os.replace``), so a failed
write leaves the previous file, or none, never half of one.
"""

from __future__ import annotations

import json
import math
import os
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import as_array
from .exceptions import ModelFileError, ValidationError

SCHEMA = "psychic.operator"
SCHEMA_VERSION = 1
UNITS = {
    "x": "m",
    "g": "m",
    "drift": "m/s",
    "diffusion": "m^2/s",
    "jump_rate": "1/s",
    "jump_var": "m^2",
    "jump_mean": "m",
}


def write_model(path: str | os.PathLike[str], kind: str, model: dict[str, Any]) -> Path:
    from . import __version__

    doc = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "kind": kind,
        "psychic_version": __version__,
        "units": UNITS,
        "model": model,
    }
    text = dumps_strict(model, "model", indent=None)  # names a non-finite field before writing
    text = dumps_strict(doc, "model file", indent=1)
    p = Path(path)
    with atomic_paths(p) as (tmp,):
        tmp.write_text(text)
    return p


def read_model(path: str | os.PathLike[str], kinds: tuple[str, ...]) -> tuple[str, dict[str, Any]]:
    """The ``(kind, model)`` of a saved model, or a :class:`ModelFileError` saying what is wrong."""
    p = Path(path)
    if not p.exists():
        raise ModelFileError(f"path: no such model file {str(p)!r}")
    if p.is_dir():
        raise ModelFileError(f"path: {str(p)!r} is a directory, not a model file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    except UnicodeDecodeError:
        raise ModelFileError(f"path: {p.name} is not a text JSON model file") from None
    except OSError as exc:
        raise ModelFileError(f"path: cannot read {str(p)!r} ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise ModelFileError(
            f"path: {p.name} is not valid JSON (truncated or not a model file?): {exc}"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise ModelFileError(f"path: {p.name} holds {exc}") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ModelFileError(f"path: {p.name} is not a Psychic operator model (schema {SCHEMA!r} expected)")
    version = doc.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ModelFileError(
            f"path: {p.name} has schema_version {version!r}; this Psychic reads version {SCHEMA_VERSION}"
        )
    kind = doc.get("kind")
    if kind not in kinds:
        raise ModelFileError(f"path: {p.name} holds a {kind!r} model; expected one of {', '.join(kinds)}")
    model = doc.get("model")
    if not isinstance(model, dict):
        raise ModelFileError(f"path: {p.name} has no 'model' object")
    return kind, model


def require(model: dict[str, Any], key: str, source: str) -> Any:
    if not isinstance(model, Mapping):
        raise ModelFileError(f"{source}: expected an object holding {key!r}, got {type(model).__name__}")
    if key not in model:
        raise ModelFileError(f"{source}: model field {key!r} is missing (truncated or foreign file?)")
    return model[key]


def _not_numbers(value: Any) -> str | None:
    """What makes ``value`` other than a (nested list of) JSON number(s), or None."""
    if isinstance(value, bool):
        return f"holds the boolean {value!r}"
    if isinstance(value, (int, float)):
        return None
    if isinstance(value, list):
        for v in value:
            bad = _not_numbers(v)
            if bad:
                return bad
        return None
    return f"holds {value!r} ({type(value).__name__})"


def file_numbers(
    value: Any,
    field: str,
    source: str,
    *,
    ndim: int | tuple[int, ...] | None = None,
    shape: tuple[int | None, ...] | None = None,
    non_negative: bool = False,
) -> np.ndarray:
    """A model file's numeric field as a float array: JSON numbers only (no booleans, strings or
    nulls), finite, of the given rank or shape, and non-negative when asked; else a
    :class:`ModelFileError` naming ``source`` and ``field``."""
    bad = _not_numbers(value)
    if bad:
        raise ModelFileError(f"{source}: field {field!r} must hold numbers; it {bad}")
    try:
        arr = as_array(field, value, ndim=ndim, shape=shape)
    except ValidationError as exc:
        raise ModelFileError(f"{source}: field {exc}") from None
    if non_negative and np.any(arr < 0):
        raise ModelFileError(f"{source}: field {field!r} must be non-negative, got {arr.tolist()}")
    return arr


def file_int(value: Any, field: str, source: str, *, minimum: int = 0) -> int:
    """A model file's integer field (a JSON integer, not 1.7 or true) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ModelFileError(f"{source}: field {field!r} must be an integer >= {minimum}, got {value!r}")
    return value


# ------------------------------------------------------------------------------ strict JSON
def _first_bad(obj: Any, where: str) -> str | None:
    """Path of the first value strict JSON cannot hold (NaN, inf, a non-JSON type), or None."""
    if isinstance(obj, float):
        return None if math.isfinite(obj) else f"{where} = {obj!r}"
    if obj is None or isinstance(obj, (str, int, bool)):
        return None
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if not isinstance(k, (str, int, float, bool)) and k is not None:
                return f"{where} has a key of type {type(k).__name__}"
            bad = _first_bad(v, f"{where}.{k}")
            if bad:
                return bad
        return None
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            bad = _first_bad(v, f"{where}[{i}]")
            if bad:
                return bad
        return None
    return f"{where} is a {type(obj).__name__}"


def plain_json(obj: Any, *, nonfinite_as_none: bool = True) -> Any:
    """``obj`` with numpy arrays and scalars as Python lists and numbers, ready for
    :func:`dumps_strict`; with ``nonfinite_as_none`` every NaN or infinity becomes None (JSON null:
    a figure that does not apply, e.g. the yield time of an episode without a change of mind),
    otherwise it stays for :func:`dumps_strict` to refuse."""
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    elif isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) or not nonfinite_as_none else None
    if isinstance(obj, Mapping):
        return {k: plain_json(v, nonfinite_as_none=nonfinite_as_none) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain_json(v, nonfinite_as_none=nonfinite_as_none) for v in obj]
    return obj


def dumps_strict(obj: Any, what: str, *, indent: int | None = 2) -> str:
    """``json.dumps`` refusing NaN, inf and non-JSON objects with a :class:`ValidationError`
    that names the field (``what`` is the root's name, e.g. ``meta``)."""
    try:
        return json.dumps(obj, indent=indent, allow_nan=False)
    except (TypeError, ValueError, RecursionError):
        bad = _first_bad(obj, what) or f"{what} is not JSON-serialisable"
        raise ValidationError(
            f"{what}: cannot be written as strict JSON: {bad} (only finite numbers, strings, "
            "booleans, None, lists and string-keyed mappings)"
        ) from None


def _refuse_constant(token: str) -> Any:
    raise ValueError(f"the non-standard JSON token {token!r} (NaN and Infinity are not JSON)")


def loads_nan_as_null(text: str, source: str) -> Any:
    """``json.loads`` reading NaN and Infinity tokens as None, the null that strict JSON writes for
    a figure that does not apply (for files written before they were strict, e.g. recordings'
    summaries); a :class:`ValidationError` names ``source`` when the text is not JSON."""
    try:
        return json.loads(text, parse_constant=lambda _token: None)
    except (ValueError, RecursionError) as exc:
        raise ValidationError(f"{source}: not valid JSON ({exc})") from None


def loads_strict(text: str, source: str) -> Any:
    """``json.loads`` refusing NaN and Infinity tokens; a :class:`ValidationError` names ``source``."""
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise ValidationError(f"{source}: not valid JSON ({exc})") from None
    except (ValueError, RecursionError) as exc:
        raise ValidationError(f"{source}: holds {exc}") from None


# ---------------------------------------------------------------------------- atomic writes
@contextmanager
def atomic_paths(*paths: str | os.PathLike[str]) -> Iterator[tuple[Path, ...]]:
    """Temporary paths beside ``paths`` to write to; when the block succeeds each replaces its
    target (``os.replace``), otherwise the temporaries are removed and the targets left as they were.

    The targets are replaced in order, the last one last: give companions (a sidecar) first and
    the main file last. Should a later replace fail, the companions already replaced get their
    previous content back (they are small and kept in memory), so the files change together.
    """
    targets = [Path(p) for p in paths]
    for p in targets:
        if p.is_dir():
            raise ValidationError(f"path: {str(p)!r} is a directory; give a file name")
        p.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:12]
    temps = tuple(p.with_name(f".{p.name}.{tag}.tmp") for p in targets)
    try:
        yield temps
        previous = [p.read_bytes() if p.exists() else None for p in targets[:-1]]
        done: list[int] = []
        try:
            for i, (tmp, p) in enumerate(zip(temps, targets, strict=True)):
                os.replace(tmp, p)
                done.append(i)
        except BaseException:
            for i in done:
                if previous[i] is None:
                    targets[i].unlink(missing_ok=True)
                else:
                    targets[i].write_bytes(previous[i])
            raise
    finally:
        for tmp in temps:
            tmp.unlink(missing_ok=True)
