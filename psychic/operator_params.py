"""The parameters of a simulated operator, one value in the estimators' vocabulary.

Each axis of the hand follows the jump-drift-diffusion model of Bowman & Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm",

    dX = theta (g - X) dt + sigma dW + beta dP,

toward the operator's currently intended goal ``g``, with ``diffusion = sigma**2`` and jumps
``beta`` of variance ``jump_var``; around it, the intent's timing (hesitations, dwells, onsets).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._validation import as_array, as_axis_param, as_choice, as_fraction, as_int, as_positive
from .exceptions import ValidationError

__all__ = ["JUMP_DISTS", "OperatorParams", "draw_cohort_operator"]

JUMP_DISTS = ("normal", "fixed")
_PER_AXIS = ("theta", "diffusion", "jump_rate", "jump_var")


@dataclass(frozen=True, eq=False)
class OperatorParams:
    """The parameters of a simulated operator, one vocabulary with the estimators.

    Per-axis fields are (D,) arrays; a scalar given to the constructor is broadcast to the
    number of axes the other per-axis fields imply (1 if all are scalars). Use
    :meth:`make` to choose the number of axes explicitly.

    Attributes
    ----------
    theta : (D,) drift rate toward the goal (1/s).
    diffusion : (D,) sigma**2, the Wiener noise intensity (m**2/s).
    jump_rate : (D,) rate of independent per-axis jumps (1/s).
    sync_rate : rate of synchronous jumps that hit every axis at once (1/s), e.g. sudden starts.
        An axis therefore jumps at :attr:`total_jump_rate` = ``jump_rate + sync_rate``.
    jump_var : (D,) jump variance sigma_b**2 = E[beta**2] (m**2).
    jump_dist : ``"normal"``, beta ~ N(0, jump_var) (the form eq 8-9 assume), or ``"fixed"``,
        beta = ±sqrt(jump_var) (detection at a known jump size).
    hesitation_rate : rate (1/s) at which a reach pauses (the drift switches off).
    hesitation_s : length of a hesitation (s).
    onset_s : time constant (s) of the critically damped filter through which the drift gain
        rises after a new goal or a hesitation and falls at a hesitation's start (reaches start
        with zero acceleration, as human ones do); 0 switches the drift abruptly.
    dwell_s : time the operator settles at a reached goal before the next one (s).
    reach_tol : distance to the goal (m) at which a reach counts as done.
    switch_fraction : in (0, 1), the share of the first reach after which a change of mind happens.
    """

    theta: Any = 2.5
    diffusion: Any = 4e-4
    jump_rate: Any = 0.3
    sync_rate: float = 0.1
    jump_var: Any = 9e-4
    jump_dist: str = "normal"
    hesitation_rate: float = 0.2
    hesitation_s: float = 0.4
    onset_s: float = 0.2
    dwell_s: float = 1.0
    reach_tol: float = 0.03
    switch_fraction: float = 0.5

    def __post_init__(self) -> None:
        sizes = set()
        for name in _PER_AXIS:
            arr = as_array(name, getattr(self, name), ndim=(0, 1))
            if arr.ndim == 1:
                sizes.add(arr.shape[0])
        if len(sizes) > 1:
            raise ValidationError(
                f"theta, diffusion, jump_rate, jump_var: inconsistent numbers of axes {sorted(sizes)}"
            )
        d = sizes.pop() if sizes else 1
        if d < 1:
            raise ValidationError("theta, diffusion, jump_rate, jump_var: expected at least one axis, got 0")
        for name in _PER_AXIS:
            value = as_axis_param(name, getattr(self, name), d)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        set_ = object.__setattr__
        set_(self, "sync_rate", as_positive("sync_rate", self.sync_rate, allow_zero=True))
        set_(self, "jump_dist", as_choice("jump_dist", self.jump_dist, JUMP_DISTS))
        set_(self, "hesitation_rate", as_positive("hesitation_rate", self.hesitation_rate, allow_zero=True))
        set_(self, "hesitation_s", as_positive("hesitation_s", self.hesitation_s, allow_zero=True))
        set_(self, "onset_s", as_positive("onset_s", self.onset_s, allow_zero=True))
        set_(self, "dwell_s", as_positive("dwell_s", self.dwell_s, allow_zero=True))
        set_(self, "reach_tol", as_positive("reach_tol", self.reach_tol))
        set_(
            self,
            "switch_fraction",
            as_fraction("switch_fraction", self.switch_fraction, open_low=True, open_high=True),
        )

    @classmethod
    def make(cls, n_axes: int = 3, **overrides: Any) -> OperatorParams:
        """Validated parameters for ``n_axes`` axes, per-axis scalars broadcast to (n_axes,)."""
        d = as_int("n_axes", n_axes, minimum=1)
        unknown = sorted(set(overrides) - {f.name for f in fields(cls)})
        if unknown:
            valid = ", ".join(f.name for f in fields(cls))
            raise ValidationError(f"{', '.join(unknown)}: not an operator parameter; expected one of {valid}")
        values = {f.name: overrides.get(f.name, f.default) for f in fields(cls)}
        for name in _PER_AXIS:
            values[name] = as_axis_param(name, values[name], d)
        return cls(**values)

    @property
    def n_axes(self) -> int:
        """Number of Cartesian axes D."""
        return int(self.theta.shape[0])

    @property
    def total_jump_rate(self) -> np.ndarray:
        """(D,) rate (1/s) at which each axis jumps, independent and synchronous jumps together.

        This is the per-axis ``jump_rate`` a Kramers-Moyal estimate of one axis recovers (eq 9).
        """
        return self.jump_rate + self.sync_rate

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (per-axis fields as lists)."""
        return {
            f.name: (v.tolist() if isinstance(v := getattr(self, f.name), np.ndarray) else v)
            for f in fields(self)
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OperatorParams):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]  # holds arrays


def draw_cohort_operator(gen: np.random.Generator) -> dict[str, float]:
    """One operator's scalar parameters as :func:`psychic.make_cohort` draws them: drift rate
    theta lognormal about 2 /s, diffusion sigma about 0.02 m/sqrt(s), per-axis jump rate about
    0.3 /s and size about 3 cm, hesitation rate, reach onset and dwell uniform; for
    :meth:`OperatorParams.make` or :func:`psychic.simulate_operator`."""
    return {
        "theta": float(2.0 * np.exp(0.25 * gen.normal())),
        "diffusion": float(0.02 * np.exp(0.25 * gen.normal())) ** 2,
        "jump_rate": float(0.3 * np.exp(0.35 * gen.normal())),
        "jump_var": float(0.03 * np.exp(0.25 * gen.normal())) ** 2,
        "hesitation_rate": float(gen.uniform(0.1, 0.3)),
        "onset_s": float(gen.uniform(0.15, 0.3)),
        "dwell_s": float(gen.uniform(0.8, 1.5)),
    }
