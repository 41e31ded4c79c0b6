"""The SINDy drift of :class:`psychic.OnlineInference`, refitted from running sums at O(p²) per step.

Per axis the normal equations of the library ``Θ(x_a, g_a)`` (goal as control input) against
``d_a / dt`` are accumulated (:class:`psychic._ssr.NormalEquations` for degree >= 3, which also
keeps a QR factor) and pysindy's SSR is run on them (:func:`psychic._ssr_batch.ssr_normal_many`;
for degree <= 2 with the default selection rule its scalar path, :mod:`psychic._ssr_scalar`, per axis):
the coefficients equal a pysindy SSR fit on the same prefix (to rounding) without touching
past samples. The same sums weighted by ``dt²`` and split by the jump flags give the residual
power of the current fit on the calm and on the jump steps, from which the stream's diffusion
and jump variance follow.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

try:  # numpy's einsum without its Python wrapper: the same computation (optimize is off)
    from numpy._core.multiarray import c_einsum
except ImportError:  # numpy < 2
    from numpy.core.multiarray import c_einsum

from ._ssr import NormalEquations, polynomial_features, ssr_normal
from ._ssr_batch import ssr_normal_many
from ._ssr_scalar import SMALL_P, ssr_small3, ssr_small_fit
from .sindy import SindyOperator
from .trajectory import default_axes

__all__ = ["StreamingSindy"]


class StreamingSindy:
    """Running SINDy sums of a stream with ``n_axes`` axes and library ``powers`` (p, 2)
    (module docstring); ``coef`` (D, p) the latest coefficients, ``ssr`` the SSR arguments."""

    def __init__(self, n_axes: int, powers: np.ndarray, degree: int, ssr: dict[str, Any]) -> None:
        d, p = n_axes, powers.shape[0]
        self.powers, self.degree, self.ssr = powers, degree, ssr
        # Degree <= 2: the sums of all axes as one batch (ssr_normal_many, or its scalar path
        # per axis, below). Degree >= 3 also
        # keeps each axis's QR factor (NormalEquations), whose unbias step stays as accurate as
        # pysindy's lstsq where the sums alone would lose cond(Θ_S)².
        self._ne = [NormalEquations(p, factor=True) for _ in range(d)] if degree >= 3 else None
        # The sums of every step, [0] plain and, weighted by dt², [1] over the calm steps and [2]
        # over the jump steps (per axis), in one array each so that a step adds its terms to all
        # of them in one numpy operation; the attributes below are views of them.
        self._sums = (np.zeros((3, d, p, p)), np.zeros((3, d, p)), np.zeros((3, d)))
        self._gram, self._rhs, self._yy = (a[0] for a in self._sums)
        self._res_gram, self._res_rhs, self._res_yy = (a[1:] for a in self._sums)
        self._plain_calm = tuple(a[:2] for a in self._sums)
        self._calm_w = np.ones((2, 1))  # a calm step's weights (1, dt²), also seen as (2, 1, 1, 1):
        self._calm_w4 = self._calm_w.reshape(2, 1, 1, 1)  # a view, so one write sets both
        self._n = 0
        self.coef = np.zeros((d, p))
        self._axes = default_axes(d)  # the snapshots' axis names
        # Small libraries with the default selection rule: the scalar SSR per axis straight from
        # the sums as Python floats (what ssr_normal_many runs for them, without its array work).
        opts = {"alpha": 1e-6, "normalize_columns": True, "criteria": "coefficient_value", "max_iter": 20}
        opts.update(ssr)
        scalar = (
            1 < p <= SMALL_P and degree <= 2 and opts["normalize_columns"] and opts.get("kappa") is None
            and opts["criteria"] == "coefficient_value" and opts["alpha"] >= 0 and opts["max_iter"] > 0
        )  # fmt: skip
        self._scalar = None
        if scalar:
            self._scalar = {
                "alpha": opts["alpha"], "max_iter": opts["max_iter"],
                "alias": opts.get("pysindy_history_alias", True), "unbias": opts.get("unbias", True),
            }  # fmt: skip

    def features(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Library rows (D, p) of (x_a, g_a), bit-identical to pysindy's products."""
        if self.degree == 1:  # 1, x, g: the values of the products below (x**1 * g**0 == x)
            theta = np.empty((x.shape[0], 3))  # filled by column: cheaper than from nested lists
            theta[:, 0] = 1.0
            theta[:, 1] = x
            theta[:, 2] = g
            return theta
        if self.degree <= 2:  # pow with exponent <= 2 is exact: x**2 == x*x, x**1 * g**1 == x*g
            return x[:, None] ** self.powers[:, 0] * g[:, None] ** self.powers[:, 1]
        return polynomial_features(x, g, self.powers)

    def add(self, theta: np.ndarray, y: np.ndarray, dt: float, jump: np.ndarray) -> None:
        """Add one step: library rows ``theta`` (D, p) at its start, velocity ``y`` (D,) (m/s)
        over ``dt`` seconds, jump flags ``jump`` (D,)."""
        if self._ne is not None:
            for a, ne in enumerate(self._ne):
                ne.update(theta[a], y[a])
        outer = theta[:, :, None] * theta[:, None, :]
        self._n += 1
        # The plain sums and the same sums weighted by dt², split by the jump flags: the residual
        # power sum(e²) = sum(dt² (y - θ·w)²) of the current fit, in O(p²). The plain sums' weight
        # is 1.0 (1.0 * v is v: the same terms).
        w = dt * dt
        if True not in jump.tolist():  # the jump sums would gain exact zeros: left as they are
            self._calm_w[1] = w
            wts, wts4 = self._calm_w, self._calm_w4  # (2, 1) and (2, 1, 1, 1)
            gram, rhs, yy = self._plain_calm
        else:
            wts = np.ones((3, jump.shape[0]))
            wts[1:] = np.where(np.stack([~jump, jump]), w, 0.0)  # (3, D)
            wts4 = wts[:, :, None, None]
            gram, rhs, yy = self._sums
        wy = wts * y
        gram += wts4 * outer
        rhs += wy[:, :, None] * theta
        yy += wy * y

    def refit(self) -> None:
        """Re-select the coefficients by SSR on the sums (no-op with fewer steps than terms).

        A refit binds ``coef`` to a new array and never writes the old one: a belief's snapshot
        keeps the coefficients of its step without a copy."""
        p = self.powers.shape[0]
        if self._n <= p:
            return  # fewer samples than library terms
        if self._scalar is not None:
            sums = zip(self._gram.tolist(), self._rhs.tolist(), self._yy.tolist(), strict=True)
            rows = self.coef.tolist()
            opts = self._scalar
            three = (opts["alpha"], opts["max_iter"], opts["alias"], opts["unbias"]) if p == 3 else None
            for a, (gram, rhs, yy) in enumerate(sums):
                if all([gram[i][i] > 0 for i in range(p)]):  # an all-zero column waits, as below
                    # ssr_small_fit, its three-term path called directly
                    row = None if three is None else ssr_small3(gram, rhs, yy, *three)
                    rows[a] = ssr_small_fit(gram, rhs, yy, **opts) if row is None else row
            self.coef = np.array(rows, dtype=float)
            return
        # An axis whose library still has an all-zero column (a goal coordinate of exactly 0 so
        # far) waits: column normalisation would divide by zero (pysindy returns NaN there).
        ok = np.all(np.einsum("app->ap", self._gram) > 0, axis=1)
        if not ok.any():
            return
        coef = self.coef.copy()
        if self._ne is not None:
            for a in np.flatnonzero(ok):
                ne = self._ne[a]
                coef[a] = ssr_normal(ne.gram, ne.rhs, ne.yy, ne.n, factor=ne.factor, **self.ssr)
        else:
            coef[ok] = ssr_normal_many(self._gram[ok], self._rhs[ok], self._yy[ok], self._n, **self.ssr)
        self.coef = coef

    def residual_power(self) -> tuple[np.ndarray, np.ndarray]:
        """``sum(e²)`` (D,) (m²) of the current fit over the calm steps and over the jump steps."""
        calm, jumps = self.residual_power_floats()
        return np.array(calm), np.array(jumps)

    def residual_power_floats(self) -> tuple[list[float], list[float]]:
        """:meth:`residual_power` as Python floats: ``max(yy - 2 w·r + wᵀGw, 0)`` of the sums,
        the two contractions numpy's, the rest elementwise (never -0.0: np.maximum's values)."""
        w = self.coef
        fit = c_einsum("ap,kap->ka", w, self._res_rhs).tolist()
        quad = c_einsum("ap,kapq,aq->ka", w, self._res_gram, w).tolist()
        (calm, jumps), (fc, fj), (qc, qj) = self._res_yy.tolist(), fit, quad
        # (enumerate: zip's strict keyword costs more than the arithmetic)
        return (
            [v if (v := y - 2.0 * fc[a] + qc[a]) > 0.0 else 0.0 for a, y in enumerate(calm)],
            [v if (v := y - 2.0 * fj[a] + qj[a]) > 0.0 else 0.0 for a, y in enumerate(jumps)],
        )

    def deferred_fields(
        self, theta: np.ndarray, x: np.ndarray, noise: tuple[Any, ...], horizon: float
    ) -> dict[str, Callable[[], Any]]:
        """A belief's deferred ``model`` (the snapshot of the current coefficients with the
        stream's noise terms ``(sigma², lambda, sigma_b²)``, each (D,) or D floats) and ``prediction`` (the
        MAP position ``horizon`` seconds ahead of ``x`` with library rows ``theta`` (D, p)), from
        this step's values whatever the stream does later."""
        coef = self.coef  # (refits bind coef anew, never write it)
        s2, lam, jv = noise
        # module functions bound by partial, not closures: a belief's pending fields can be
        # pickled (sent to another process) without computing them
        return {
            "model": partial(snapshot_model, self.powers, coef, s2, lam, jv, self._axes, self.degree),
            "prediction": partial(map_prediction, x.copy(), theta, coef, horizon),
        }


def snapshot_model(
    powers: np.ndarray, coef: np.ndarray, s2: Any, lam: Any, jv: Any, axes: Any, degree: int
) -> SindyOperator:
    """The stream's model: a :class:`psychic.SindyOperator` with the coefficients ``coef`` and
    the noise terms ``(sigma², lambda, sigma_b²)``."""
    snapshot = SindyOperator.from_coefficients(powers, coef, s2, lam, jv, axes=axes, degree=degree)
    # Degree 1: the drift c0 + c1 x + c2 g is linear in x, so one exponential-integrator
    # step is exact and the propagated transition takes one instead of 40 (the same
    # moments to rounding).
    snapshot.linear_drift = degree == 1
    return snapshot


def map_prediction(x: np.ndarray, theta: np.ndarray, coef: np.ndarray, horizon: float) -> np.ndarray:
    """The MAP position ``horizon`` seconds ahead of ``x`` with library rows ``theta`` (D, p):
    zero-mean jumps, so the held-drift density's MAP is its mean."""
    return x + c_einsum("ap,ap->a", theta, coef) * horizon
