"""Validation at the API boundary: shapes, finiteness, time axes, options, randomness, the
estimators' domain and the memory guard.

Inner code trusts what passes through here.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from numbers import Integral, Real
from typing import Any

import numpy as np

from .exceptions import InsufficientDataError, NotFittedError, ValidationError

RNGLike = int | np.random.Generator | None

#: The domain every estimator and model evaluation accepts. Inside it, every moment the
#: estimators form (increments to the sixth power per second, their squares and ratios) is a
#: finite float64; outside it they would overflow, so records beyond it are refused.
MAX_POSITION_M = 1e6  #: largest |position| or |goal| in metres
#: smallest non-zero |position| of a record in metres: below it a value is rounding residue, and
#: its powers (a SINDy library's features, their squares) underflow
MIN_POSITION_M = 1e-30
MAX_TIME_S = 1e12  #: largest |time stamp| in seconds (nanosecond stamps are refused)
MIN_STEP_S = 1e-6  #: shortest time step in seconds
#: The default memory limit of the large allocations (reachability grids, rollouts): 2 GiB.
DEFAULT_MAX_MEMORY_BYTES = 2 * 1024**3
#: Environment variable that replaces the default limit (read at each call, never at import).
MEMORY_ENV = "PSYCHIC_MAX_MEMORY_BYTES"
#: The longest rollout accepted by default (1.4 h at 20 Hz); ``max_steps=`` raises it.
DEFAULT_MAX_STEPS = 100_000

_TEXT_KINDS = {"U": "text", "S": "bytes", "M": "dates", "m": "time deltas", "V": "raw records"}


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
        raw = value if isinstance(value, np.ndarray) else np.asarray(value)
        kind = raw.dtype.kind
        if kind == "c":
            raise ValidationError(
                f"{name}: expected real numbers, got complex values (dtype {raw.dtype}); "
                "pass the real coordinates (e.g. x.real) if the imaginary part is zero"
            )
        if kind in _TEXT_KINDS:
            raise ValidationError(
                f"{name}: expected an array of numbers, got {_TEXT_KINDS[kind]} (dtype {raw.dtype})"
            )
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValidationError):
            raise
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
    # A plain float in range (the per-step case, e.g. a step length) returns before the numbers.Real
    # ABC check and numpy's isfinite, which cost more than the rest; anything else takes the full path.
    if type(value) is float and (value >= 0.0 if allow_zero else value > 0.0) and value != math.inf:
        return value
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValidationError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    ok = (v >= 0) if allow_zero else (v > 0)
    if not np.isfinite(v) or not ok:
        need = "non-negative" if allow_zero else "positive"
        raise ValidationError(f"{name}: expected a finite {need} number, got {value!r}")
    return v


def as_fraction(name: str, value: Any, *, open_low: bool = False, open_high: bool = False) -> float:
    ok = not isinstance(value, bool) and isinstance(value, Real) and math.isfinite(float(value))
    v = float(value) if ok else math.nan
    if not ok or v < 0 or v > 1 or (open_low and v <= 0) or (open_high and v >= 1):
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
    """Normalise ``rng`` once: None (fresh entropy), a non-negative int seed, or a Generator."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, Integral) and not isinstance(rng, bool)):
        if rng is not None and rng < 0:
            raise ValidationError(f"rng: expected a non-negative int seed, got {rng}")
        return np.random.default_rng(rng)
    raise ValidationError(f"rng: expected None, an int seed or a numpy Generator, got {type(rng).__name__}")


def check_fitted(estimator: Any, attribute: str) -> None:
    if not hasattr(estimator, attribute):
        raise NotFittedError(f"{type(estimator).__name__} is not fitted yet; call fit(...) before using it")


# ------------------------------------------------------------------ the estimators' domain
def check_positions(name: str, arr: np.ndarray, *, record: bool = False) -> np.ndarray:
    """``arr`` (finite, any shape) itself when every |value| is within :data:`MAX_POSITION_M` metres
    (and, for a ``record``, is 0 or at least :data:`MIN_POSITION_M`)."""
    if arr.size:
        peak = np.abs(arr)
        i = int(np.argmax(peak))
        if peak.flat[i] > MAX_POSITION_M:
            where = tuple(int(j) for j in np.unravel_index(i, arr.shape))
            raise ValidationError(
                f"{name}: |value| {float(peak.flat[i]):.7g} at index {where} is beyond the domain of "
                f"{MAX_POSITION_M:g} m (positions and goals are metres; is the record in other units?)"
            )
        tiny = (peak < MIN_POSITION_M) & (peak > 0) if record else None
        if tiny is not None and tiny.any():
            i = int(np.argmax(tiny))
            where = tuple(int(j) for j in np.unravel_index(i, arr.shape))
            raise ValidationError(
                f"{name}: |value| {float(peak.flat[i]):.3g} at index {where} is below the resolution of "
                f"{MIN_POSITION_M:g} m (round such residue to 0)"
            )
    return arr


def check_times(name: str, t: np.ndarray) -> np.ndarray:
    """A validated time axis ``t`` (strictly increasing) itself when it lies in the domain:
    |t| <= :data:`MAX_TIME_S` and every step >= :data:`MIN_STEP_S` seconds."""
    if t.size and max(abs(float(t[0])), abs(float(t[-1]))) > MAX_TIME_S:
        raise ValidationError(
            f"{name}: time stamps reach {max(abs(float(t[0])), abs(float(t[-1]))):.3g} s, beyond the "
            f"domain of {MAX_TIME_S:g} s (times are seconds; are these nanoseconds?)"
        )
    if t.size > 1:
        dt = np.diff(t)
        i = int(np.argmin(dt))
        if dt[i] < MIN_STEP_S:
            raise ValidationError(
                f"{name}: the step from index {i} to {i + 1} is {float(dt[i]):.3g} s; the estimators "
                f"need steps of at least {MIN_STEP_S:g} s"
            )
    return t


def check_domain(name: str, t: np.ndarray, x: np.ndarray, goals: np.ndarray | None = None) -> None:
    """Refuse a record (validated ``t`` (T,), ``x`` (T, D), ``goals`` (K, D)) outside the domain."""
    check_times(f"{name}.t", t)
    check_positions(f"{name}.x", x, record=True)
    if goals is not None:
        check_positions(f"{name}.goals", goals, record=True)


def check_sample(name: str, x: Any, t: float, t_prev: float | None) -> np.ndarray:
    """One streamed position (D,) in the domain, at a time ``t`` (finite, checked by the caller)
    at least :data:`MIN_STEP_S` after ``t_prev`` (None for the first sample)."""
    x = check_positions(name, as_array(name, x, ndim=1), record=True)
    if abs(t) > MAX_TIME_S:
        raise ValidationError(f"t: {t:.3g} s is beyond the domain of {MAX_TIME_S:g} s")
    if t_prev is not None and t - t_prev < MIN_STEP_S:
        if t - t_prev > 0:
            raise ValidationError(
                f"t: {t!r} comes {t - t_prev:.3g} s after {t_prev!r}; steps must be at least {MIN_STEP_S:g} s"
            )
        raise ValidationError(f"t: expected times to increase, got {t} after {t_prev}")
    return x


# ------------------------------------------------------------------------ the memory guard
def max_memory_bytes(limit: Any = None) -> int:
    """The memory limit in bytes: ``limit`` if given, else the :data:`MEMORY_ENV` environment
    variable if set, else :data:`DEFAULT_MAX_MEMORY_BYTES`."""
    source = "max_memory_bytes"
    if limit is None:
        env = os.environ.get(MEMORY_ENV)
        if env is None:
            return DEFAULT_MAX_MEMORY_BYTES
        source = MEMORY_ENV
        try:
            limit = int(float(env))
        except ValueError:
            raise ValidationError(f"{MEMORY_ENV}: expected a number of bytes, got {env!r}") from None
    if isinstance(limit, bool) or not isinstance(limit, Real) or not limit > 0 or not math.isfinite(limit):
        raise ValidationError(f"{source}: expected a positive number of bytes, got {limit!r}")
    return int(limit)


def check_memory(n_bytes: float, what: str, limit: Any = None) -> None:
    """Refuse, before allocating, a request that needs more than the memory limit."""
    cap = max_memory_bytes(limit)
    if n_bytes > cap:
        raise ValidationError(
            f"{what}: needs about {n_bytes / 2**30:.3g} GiB, above the memory limit of "
            f"{cap / 2**30:.3g} GiB; ask for less, or raise the limit with max_memory_bytes= "
            f"(or the {MEMORY_ENV} environment variable)"
        )
