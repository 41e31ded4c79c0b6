"""Validation at the API boundary: shapes, finiteness, time axes, options, randomness.

Inner code trusts what passes through here.
"""

from __future__ import annotations

from collections.abc import Iterable
from numbers import Integral, Real
from typing import Any

import numpy as np

from .exceptions import InsufficientDataError, NotFittedError, ValidationError

RNGLike = int | np.random.Generator | None


def as_array(
    name: str,
    value: Any,
    *,
    ndim: int | tuple[int, ...] | None = None,
    shape: tuple[int | None, ...] | None = None,
    finite: bool = True,
) -> np.ndarray:
    """Convert ``value`` to a float64 array and check its rank, shape and finiteness."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(
            f"{name}: expected an array of numbers, got {type(value).__name__} ({exc})"
        ) from None
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            want = " or ".join(f"{d}-D" for d in allowed)
            hint = ""
            if arr.ndim == 1 and 2 in allowed:
                hint = " (for a single axis pass x.reshape(-1, 1))"
            raise ValidationError(f"{name}: expected a {want} array, got shape {arr.shape}{hint}")
    if shape is not None:
        if arr.ndim != len(shape) or any(
            s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
        ):
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ValidationError(f"{name}: expected shape {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        first = tuple(int(i) for i in bad[0]) if bad.size else ()
        raise ValidationError(
            f"{name}: contains {len(bad)} non-finite value(s) (NaN or inf), first at index {first}"
        )
    return arr


def as_time(name: str, value: Any, *, min_len: int = 2) -> np.ndarray:
    """A strictly increasing, finite 1-D time axis in seconds."""
    t = as_array(name, value, ndim=1)
    if t.shape[0] < min_len:
        raise InsufficientDataError(f"{name}: needs at least {min_len} samples, got {t.shape[0]}")
    with np.errstate(over="ignore", invalid="ignore"):
        dt = np.diff(t)
    if not np.all(np.isfinite(dt)):
        i = int(np.argmax(~np.isfinite(dt)))
        raise ValidationError(
            f"{name}: the step from index {i} to {i + 1} ({t[i]!r} to {t[i + 1]!r}) overflows; "
            "time stamps must be finite seconds with finite differences"
        )
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        kind = "duplicated" if dt[i] == 0 else "decreasing"
        raise ValidationError(
            f"{name}: must be strictly increasing; {kind} at index {i + 1} ({t[i]!r} then {t[i + 1]!r})"
        )
    return t


def as_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValidationError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    ok = (v >= 0) if allow_zero else (v > 0)
    if not np.isfinite(v) or not ok:
        need = "non-negative" if allow_zero else "positive"
        raise ValidationError(f"{name}: expected a finite {need} number, got {value!r}")
    return v


def as_fraction(name: str, value: Any, *, open_low: bool = False, open_high: bool = False) -> float:
    v = as_positive(name, value, allow_zero=True)
    if (open_low and v <= 0) or (open_high and v >= 1) or v > 1:
        lo = "(" if open_low else "["
        hi = ")" if open_high else "]"
        raise ValidationError(f"{name}: expected a number in {lo}0, 1{hi}, got {value!r}")
    return v


def as_int(name: str, value: Any, *, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValidationError(f"{name}: expected an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValidationError(f"{name}: expected an integer >= {minimum}, got {v}")
    return v


def as_choice(name: str, value: Any, options: Iterable[str]) -> str:
    opts = tuple(options)
    if value not in opts:
        raise ValidationError(f"{name}: expected one of {', '.join(map(repr, opts))}; got {value!r}")
    return value


def as_axis_param(name: str, value: Any, n_axes: int, *, allow_zero: bool = True) -> np.ndarray:
    """A scalar or per-axis (D,) non-negative parameter, broadcast to (D,)."""
    arr = as_array(name, value, ndim=(0, 1))
    if arr.ndim == 1 and arr.shape[0] != n_axes:
        raise ValidationError(
            f"{name}: expected a scalar or {n_axes} values (one per axis), got {arr.shape[0]}"
        )
    if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        need = "non-negative" if allow_zero else "positive"
        raise ValidationError(f"{name}: expected {need} values, got {arr.tolist()}")
    return np.broadcast_to(arr, (n_axes,)).astype(float).copy()


def check_rng(rng: RNGLike) -> np.random.Generator:
    """Normalise ``rng`` once: None (fresh entropy), an int seed, or a Generator."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, Integral) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise ValidationError(f"rng: expected None, an int seed or a numpy Generator, got {type(rng).__name__}")


def check_fitted(estimator: Any, attribute: str) -> None:
    if not hasattr(estimator, attribute):
        raise NotFittedError(f"{type(estimator).__name__} is not fitted yet; call fit(...) before using it")
