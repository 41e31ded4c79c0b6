"""Settings of the shared controller and its baselines: one frozen, validated value.

Every controller in :mod:`psychic.control` is built from one :class:`MPCConfig`: the horizon,
the robot's limits, the MPC weights, the arbitration settings, the operator-command gains the
baselines and fallbacks use, and the solver's tolerances and deadline. Units are metres and
seconds throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from numbers import Real
from typing import Any

import numpy as np

from psychic._validation import as_array, as_choice, as_fraction, as_int, as_positive
from psychic.exceptions import ValidationError

__all__ = ["CONFIDENCE_RULES", "DEFAULT_WORKSPACE_3D", "MPCConfig"]

#: How the goal weights become a confidence: ``"margin"`` = p1 - p2, ``"top"`` = p1.
CONFIDENCE_RULES = ("margin", "top")

#: Table-top box (m) holding the simulated operator's default goals and start with margin.
DEFAULT_WORKSPACE_3D = ((-0.5, -0.5, 0.0), (0.5, 0.5, 0.5))


@dataclass(frozen=True)
class MPCConfig:
    """Horizon, limits, weights, arbitration and solver settings (metres, seconds).

    Parameters
    ----------
    n_axes : int
        D, the Cartesian axes of robot and hand (the operator model's ``n_features_in_``).
    horizon : int
        N, steps of the MPC horizon.
    dt : float
        Control and horizon step (s).
    max_speed, max_accel, max_jerk : float
        Per-axis bounds on the robot's velocity (m/s), acceleration (m/s²) and jerk (m/s³; the
        change of acceleration between steps is at most ``max_jerk * dt``).
    workspace : ((D,), (D,)), optional
        Box ``(lo, hi)`` the robot's position stays in (m). Default: for D = 3 the table-top box
        ``DEFAULT_WORKSPACE_3D``; otherwise ±0.5 m on every axis.
    track_weight : float
        w, weight (1/m²) of the squared distance to the operator's predicted hand per step.
    track_var_scale : float
        s (m²): the tracking weight at step k is ``w s / (s + var_k)`` per axis, ``var_k`` the
        operator rollout's predicted variance: the prediction is trusted less further out.
    goal_weight : float
        Q (1/m²): the goal term is ``alpha Q ||p_k - g*||²``.
    accel_weight, jerk_weight : float
        R and S: ``R ||a_k||²`` and ``S ||a_k - a_{k-1}||²`` ((s²/m)²).
    alpha_max : float
        Upper bound of the arbitration level alpha, in [0, 1]. 0 turns assistance off.
    confidence : {"margin", "top"}
        The goal-confidence input: the margin p1 - p2 of the two largest goal weights, or p1.
    confidence_ramp : (float, float)
        (lo, hi): alpha rises linearly from 0 at confidence lo to its maximum at hi.
    jump_depth, sync_jump_depth : float
        Fraction of alpha removed right after a jump on some axes / a synchronous jump.
    jump_recovery_s : float
        Time constant (s) with which alpha recovers after a jump.
    motion_depth, fast_speed : float
        An unsettled hand moving at ``fast_speed`` (m/s) or faster removes ``motion_depth`` of
        alpha (scaled by unsettledness and speed).
    yield_speed : float
        A hand moving straight away from the assisted goal at this speed (m/s) or faster takes
        alpha to 0 (partial yield below it and at oblique angles).
    disc_settled : float
        A discovered goal (``goal_index == -1``) is assisted toward only when the belief's
        settledness exceeds this; alpha ramps from 0 there to its maximum at 1.
    track_kp, track_kd : float
        Gains of the operator's command, a PD acceleration toward the hand
        ``u = kp (h - p) - kd v`` (1/s², 1/s); the baselines and the ``"operator"`` fallback
        use it. The defaults are critically damped (kd = 2 sqrt(kp)).
    eps_abs, eps_rel, max_iter : OSQP tolerances and iteration cap.
    deadline_s : float
        OSQP ``time_limit`` (s) per solve; an overrun is a fallback. Must be positive: OSQP reads
        0 as "no limit".
    polish : bool
        OSQP's solution polishing (an extra factorisation on the guessed active set: exact
        solutions for ~0.1 ms more per step).
    accept_inaccurate : bool
        Accept OSQP's SOLVED_INACCURATE when the solution passes the gate's checks (counted).
    stale_after_s : float
        A hand sample older than this (s) is no operator input.
    bound_tol : float
        Absolute slack with which a solver's plan must meet the constraints to pass the gate.
    """

    n_axes: int = 3
    horizon: int = 20
    dt: float = 0.05
    max_speed: float = 1.0
    max_accel: float = 4.0
    max_jerk: float = 60.0
    workspace: Any = None
    track_weight: float = 1.0
    track_var_scale: float = 2.5e-4
    goal_weight: float = 4.0
    accel_weight: float = 1e-4
    jerk_weight: float = 1e-4
    alpha_max: float = 0.7
    confidence: str = "margin"
    confidence_ramp: tuple[float, float] = (0.2, 0.6)
    jump_depth: float = 0.5
    sync_jump_depth: float = 1.0
    jump_recovery_s: float = 0.5
    motion_depth: float = 0.3
    fast_speed: float = 0.5
    yield_speed: float = 0.1
    disc_settled: float = 0.5
    track_kp: float = 40.0
    track_kd: float = 12.65
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 4000
    deadline_s: float = 0.01
    polish: bool = False
    accept_inaccurate: bool = True
    stale_after_s: float = 0.25
    bound_tol: float = 1e-3

    def __post_init__(self) -> None:
        def name(f: str) -> str:
            return f"MPCConfig.{f}"

        d = as_int(name("n_axes"), self.n_axes, minimum=1)
        as_int(name("horizon"), self.horizon, minimum=2)
        as_int(name("max_iter"), self.max_iter, minimum=1)
        positive = (
            "dt", "max_speed", "max_accel", "max_jerk", "track_var_scale", "accel_weight",
            "jump_recovery_s", "fast_speed", "yield_speed", "track_kp", "track_kd", "eps_abs",
            "deadline_s", "stale_after_s",
        )  # fmt: skip
        for f in positive:
            object.__setattr__(self, f, as_positive(name(f), getattr(self, f)))
        for f in ("track_weight", "goal_weight", "jerk_weight", "eps_rel", "bound_tol"):
            object.__setattr__(self, f, as_positive(name(f), getattr(self, f), allow_zero=True))
        fractions = ("alpha_max", "jump_depth", "sync_jump_depth", "motion_depth", "disc_settled")
        for f in fractions:
            object.__setattr__(self, f, as_fraction(name(f), getattr(self, f)))
        if self.disc_settled >= 1.0:
            raise ValidationError(f"{name('disc_settled')}: expected a number in [0, 1), got 1")
        as_choice(name("confidence"), self.confidence, CONFIDENCE_RULES)
        if not isinstance(self.polish, bool):
            raise ValidationError(f"{name('polish')}: expected a bool, got {self.polish!r}")
        if not isinstance(self.accept_inaccurate, bool):
            raise ValidationError(
                f"{name('accept_inaccurate')}: expected a bool, got {self.accept_inaccurate!r}"
            )
        ramp = as_array(name("confidence_ramp"), self.confidence_ramp, shape=(2,))
        if not 0.0 <= ramp[0] < ramp[1] <= 1.0:
            raise ValidationError(
                f"{name('confidence_ramp')}: expected (lo, hi) with 0 <= lo < hi <= 1, got {tuple(ramp)}"
            )
        object.__setattr__(self, "confidence_ramp", (float(ramp[0]), float(ramp[1])))
        object.__setattr__(self, "workspace", _check_workspace(self.workspace, d))

    # ---------------------------------------------------------------- derived
    @property
    def workspace_lo(self) -> np.ndarray:
        """(D,) lower corner of the workspace box (m)."""
        return np.array(self.workspace[0])

    @property
    def workspace_hi(self) -> np.ndarray:
        """(D,) upper corner of the workspace box (m)."""
        return np.array(self.workspace[1])

    @property
    def max_accel_change(self) -> float:
        """Largest change of acceleration between two steps (m/s²): ``max_jerk * dt``."""
        return self.max_jerk * self.dt

    def in_workspace(self, x: np.ndarray) -> bool:
        """True when the finite point ``x`` (D,) lies in the workspace box."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_axes,):
            return False
        lo, hi = self.workspace
        return all(a <= xi <= b for xi, a, b in zip(x.tolist(), lo, hi, strict=True))  # NaN fails

    def replace(self, **changes: Any) -> MPCConfig:
        """A copy with ``changes`` applied (validated again)."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValidationError(f"MPCConfig: unknown setting(s) {unknown}; valid: {sorted(known)}")
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return MPCConfig(**values)


def _check_workspace(value: Any, d: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    if value is None:
        if d == 3:
            return DEFAULT_WORKSPACE_3D
        return (tuple([-0.5] * d), tuple([0.5] * d))
    if isinstance(value, Real) or len(value) != 2:
        raise ValidationError(
            f"MPCConfig.workspace: expected a pair (lo, hi) of {d} values each, got {value!r}"
        )
    lo = as_array("MPCConfig.workspace[0]", value[0], shape=(d,))
    hi = as_array("MPCConfig.workspace[1]", value[1], shape=(d,))
    if np.any(lo >= hi):
        k = int(np.argmax(lo >= hi))
        raise ValidationError(
            f"MPCConfig.workspace: expected lo < hi on every axis, got lo={lo[k]!r} >= hi={hi[k]!r} "
            f"on axis {k}"
        )
    return (tuple(float(v) for v in lo), tuple(float(v) for v in hi))
