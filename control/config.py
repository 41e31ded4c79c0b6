"""Settings of the shared controller and its baselines: one frozen, validated value.

Every controller in :mod:`psychic.control` is built from one :class:`MPCConfig`: the horizon,
the robot's limits, the MPC weights, the arbitration settings, the operator-command gains the
baselines and fallbacks use, and the solver's tolerances and deadline. Units are metres and
seconds throughout.
"""

from __future__ import annotations

import math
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

    The defaults of the MPC's reference and arbitration (``goal_weight``, ``assist_radius``,
    ``assist_snap``, ``accel_weight``, ``jerk_weight``, ``confidence_ramp``, the jump and motion
    settings, ``yield_speed``, ``disc_settled``) were chosen on validation episodes only: the
    MuJoCo loop's ``run_experiment(seed=1000)`` (20 episodes per scenario, a random and a local
    search) and confirmed on ``seed=2000`` (30 per scenario). Their episode seeds
    (``episode_seed``) are disjoint from those of ``psychic experiment`` (seed 0) and from the
    tests' seeds. The choice: the fastest time to goal whose operator-robot disagreement stays
    about that of policy blending, with the yield after a change of mind under 0.5 s.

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
        s (m²): the trust in the predicted hand at step k is ``s / (s + max(var_k, mse_k))`` per
        axis, ``var_k`` the rollout's predicted variance and ``mse_k`` the mean squared error its
        past k-step predictions made (:class:`~psychic.control.trust.RolloutTrust`); where the
        prediction is not trusted the latest hand sample is tracked instead.
    trust_prior_var : float
        mse_k (m²) before any prediction has been scored: the model earns trust by predicting.
    trust_memory_s : float
        Time constant (s) of the exponentially weighted prediction errors.
    goal_weight : float
        Q (1/m²): the goal term is ``alpha Q ||p_k - g_k||²``, g_k the assist point.
    assist_radius : float
        r (m): the assist point of step k is the goal g* when it lies within r of the operator's
        (trusted, predicted) hand, else the point r from the hand toward g*: far from the goal
        the pull is bounded (as a Huber cost-to-go's gradient), so the robot strays at most r
        from the operator on the goal's account. ``inf`` pulls toward g* itself.
    assist_speed : float
        v (m/s): the radius grows along the horizon, ``r + v k dt`` at step k, so the assist
        points move toward the goal at v (a velocity the assistance adds, as hindsight
        optimisation's does) while the first step stays within about r of the operator.
    assist_snap : float
        s (m): a goal within s of the operator's hand pulls all the way to itself; the pull
        tapers linearly from s (at distance s) to r (at ``2 s - r``) beyond
        (:func:`~psychic.control.qp.assist_points`). 0: the radius alone.
    fixed_hessian : bool
        True: the MPC tracks the one arbitrated reference ``c_k`` with the fixed weight ``w``
        (``track_weight``), so the QP's ``P`` never changes and OSQP never refactorises; False:
        the weight is ``w + alpha Q``, the goal and tracking terms exactly as written (``P``
        changes with alpha). Both have the same minimiser up to the scale of the position
        terms against R and S (:func:`~psychic.control.qp.arbitrated_reference`).
    native_code : bool
        True runs the step's main function (rollout to QP vectors, with ``fixed_hessian``) and the
        trust's scoring of regular samples as C that CasADi generates, built once by the
        machine's C compiler and cached (:mod:`psychic.control.native`; the same bits, about
        3.5x faster than CasADi's virtual machine for the main function), when a compiler is
        found; False, or no compiler, evaluates them on the VM and in numpy.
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
    trust_prior_var: float = 0.01
    trust_memory_s: float = 0.5
    goal_weight: float = 60.0
    assist_radius: float = 0.04
    assist_speed: float = 0.0
    assist_snap: float = 0.15
    fixed_hessian: bool = True
    native_code: bool = True
    accel_weight: float = 3e-4
    jerk_weight: float = 3e-4
    alpha_max: float = 0.7
    confidence: str = "margin"
    confidence_ramp: tuple[float, float] = (0.1, 0.4)
    jump_depth: float = 0.2
    sync_jump_depth: float = 0.6
    jump_recovery_s: float = 0.3
    motion_depth: float = 0.15
    fast_speed: float = 0.5
    yield_speed: float = 0.12
    disc_settled: float = 0.85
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
            "dt", "max_speed", "max_accel", "max_jerk", "track_var_scale", "trust_prior_var",
            "trust_memory_s", "accel_weight",
            "jump_recovery_s", "fast_speed", "yield_speed", "track_kp", "track_kd", "eps_abs",
            "deadline_s", "stale_after_s",
        )  # fmt: skip
        for f in positive:
            object.__setattr__(self, f, as_positive(name(f), getattr(self, f)))
        zero_ok = (
            "track_weight", "goal_weight", "assist_speed", "assist_snap", "jerk_weight", "eps_rel",
            "bound_tol",
        )  # fmt: skip
        for f in zero_ok:
            object.__setattr__(self, f, as_positive(name(f), getattr(self, f), allow_zero=True))
        radius = self.assist_radius
        if not (isinstance(radius, Real) and not isinstance(radius, bool) and float(radius) == math.inf):
            radius = as_positive(name("assist_radius"), radius)
        object.__setattr__(self, "assist_radius", float(radius))
        fractions = ("alpha_max", "jump_depth", "sync_jump_depth", "motion_depth", "disc_settled")
        for f in fractions:
            object.__setattr__(self, f, as_fraction(name(f), getattr(self, f)))
        if self.disc_settled >= 1.0:
            raise ValidationError(f"{name('disc_settled')}: expected a number in [0, 1), got 1")
        as_choice(name("confidence"), self.confidence, CONFIDENCE_RULES)
        for f in ("polish", "fixed_hessian", "native_code"):
            if not isinstance(getattr(self, f), bool):
                raise ValidationError(f"{name(f)}: expected a bool, got {getattr(self, f)!r}")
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
