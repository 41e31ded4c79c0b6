"""Schema-versioned JSON for fitted models (never pickle).

A file is one JSON object::

    {"schema": "psychic.operator", "schema_version": 1, "kind": "sindy" | "nll" | "linear",
     "psychic_version": "...", "units": {...}, "model": {...}}
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .exceptions import ModelFileError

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
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc, indent=1, allow_nan=False))
    return p


def read_model(path: str | os.PathLike[str], kinds: tuple[str, ...]) -> tuple[str, dict[str, Any]]:
    """The ``(kind, model)`` of a saved model, or a :class:`ModelFileError` saying what is wrong."""
    p = Path(path)
    if not p.exists():
        raise ModelFileError(f"path: no such model file {str(p)!r}")
    try:
        doc = json.loads(p.read_text())
    except UnicodeDecodeError:
        raise ModelFileError(f"path: {p.name} is not a text JSON model file") from None
    except json.JSONDecodeError as exc:
        raise ModelFileError(
            f"path: {p.name} is not valid JSON (truncated or not a model file?): {exc}"
        ) from None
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
    if key not in model:
        raise ModelFileError(f"{source}: model field {key!r} is missing (truncated or foreign file?)")
    return model[key]
