"""Argument types, input checks and error reporting of the ``psychic`` command.

Values are checked where they enter (argparse types, :func:`output_path` before any work is
done), and :func:`error_message` turns what the commands raise on bad input (a
:class:`~psychic.exceptions.PsychicError`, an ``OSError`` from the file system, a
``MemoryError``) into the one line ``psychic CMD: error: ...`` printed with exit status 2.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from ._persist import atomic_paths, dumps_strict, loads_strict
from ._validation import as_array
from .exceptions import PsychicError, ValidationError

__all__ = [
    "OneLineParser",
    "UsageError",
    "error_message",
    "finite_float",
    "fraction",
    "int_at_least",
    "non_negative_float",
    "output_path",
    "parse_goals",
    "positive_float",
    "print_json",
    "read_goal_track",
    "write_arrays",
]


class UsageError(ValidationError):
    """A command line argparse refused; ``psychic``'s ``main`` prints it as one line, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors raise :class:`UsageError` (one line, no usage block)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message} (see '{self.prog} --help')")


def _typed(convert: Callable[[str], Any], ok: Callable[[Any], bool], need: str) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {need}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {need}, got {text!r}")
        return value

    parse.__name__ = need  # argparse names the type in some messages
    return parse


finite_float = _typed(float, math.isfinite, "a finite number")
positive_float = _typed(float, lambda v: math.isfinite(v) and v > 0, "a finite positive number")
non_negative_float = _typed(float, lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")
fraction = _typed(float, lambda v: 0 < v < 1, "a number in (0, 1)")


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer of at least ``minimum``."""
    return _typed(int, lambda v: v >= minimum, f"at least {minimum} (an integer)")


def error_message(exc: BaseException) -> str:
    """The one-line message for an error on bad input."""
    if isinstance(exc, MemoryError):
        text = "not enough memory for this request; ask for less (fewer points, samples or episodes)"
    elif isinstance(exc, OSError) and not isinstance(exc, PsychicError):
        where = f": {exc.filename!r}" if exc.filename is not None else ""
        text = (
            f"{exc.strerror or type(exc).__name__}{where}" if exc.strerror else str(exc) or type(exc).__name__
        )
    else:
        text = str(exc)
    return " ".join(text.split())


def output_path(
    text: str, option: str, *, suffixes: Sequence[str] | None = None, directory: bool = False
) -> Path:
    """``text`` as a path this command can write, checked before any work is done: not a
    directory (or, with ``directory``, not a file), the right suffix, and below a writable directory."""
    p = Path(text)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise ValidationError(f"{option}: expected a file name ending in {', '.join(suffixes)}, got {text!r}")
    if directory and p.exists() and not p.is_dir():
        raise ValidationError(f"{option}: {text!r} exists and is not a directory")
    if not directory and p.is_dir():
        raise ValidationError(f"{option}: {text!r} is a directory; give a file name")
    base = p if directory else p.parent
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise ValidationError(f"{option}: cannot write {text!r}: {str(base)!r} is not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ValidationError(f"{option}: cannot write {text!r}: {str(base)!r} is not writable")
    return p


def parse_goals(text: str | None) -> np.ndarray | None:
    """``--goals``: JSON (``[[0.3, 0.2, 0.05], ...]``) or a JSON file holding the list or
    ``{"goals": [...]}``; (K, D) finite metres."""
    if text is None:
        return None
    try:
        goals = loads_strict(text, "--goals")
    except ValidationError as not_json:
        p = Path(text)
        if text.lstrip().startswith(("[", "{")):
            raise  # meant as JSON: say what is wrong with it
        if not p.is_file():
            raise ValidationError(
                f"--goals: neither JSON (e.g. '[[0.3,0.2,0.05]]') nor a file: {text!r} ({not_json})"
            ) from None
        try:
            goals = loads_strict(p.read_text(encoding="utf-8"), f"--goals {p.name}")
        except UnicodeDecodeError:
            raise ValidationError(f"--goals: {p.name} is not a text JSON file") from None
        if isinstance(goals, dict):
            goals = goals.get("goals")
    if isinstance(goals, bool) or not isinstance(goals, list):
        raise ValidationError(f"--goals: expected a list of goals like [[0.3, 0.2, 0.05]], got {goals!r}")
    arr = as_array("--goals", goals, ndim=(1, 2))
    return arr.reshape(1, -1) if arr.ndim == 1 else arr


def read_goal_track(path: str, shape: tuple[int, ...]) -> np.ndarray:
    """The intended goal track (T, D) of a ground-truth ``.npz`` (``psychic simulate --truth``)."""
    from .trajectory_files import load_npz_arrays

    goal = as_array("--truth goal", load_npz_arrays(path, ("goal",), what="--truth")["goal"])
    if goal.shape != shape:
        raise ValidationError(f"--truth: the goal track has shape {goal.shape}, the trajectory {shape}")
    return goal


def write_arrays(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` as an ``.npz`` exactly at ``path`` (atomically; NumPy adds no suffix)."""
    with atomic_paths(path) as (tmp,), tmp.open("wb") as fh:
        np.savez(fh, **arrays)
    return path


def print_json(obj: Any) -> None:
    """Print ``obj`` as strict JSON (a NaN or inf in it is an error naming the field)."""
    sys.stdout.write(dumps_strict(obj, "--json output") + "\n")
