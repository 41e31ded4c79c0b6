"""The operator-model protocol shared by :class:`SindyOperator` and :class:`NLLOperator`.

A model gives, per axis and vectorised over rows (``x``, ``g`` of shape (n, D)):
``drift`` (m/s), ``diffusion`` (sigma², m²/s), ``jump_rate`` (1/s), ``jump_var`` (m²) and
``jump_mean`` (m). From those four terms this base class builds everything else:

- ``transition(x_s, g, tau, form)``: the per-axis Poisson–Gaussian mixture of the position after
  ``tau`` seconds. ``form="paper"`` is eq 3: drift, diffusion and jumps held at their values at
  ``x_s``. ``form="propagated"`` integrates the mean and variance along the drift (exponential
  integrator on the local linearisation, exact for a linear drift) and attenuates each jump by
  the flow from its (uniformly distributed) time to ``tau``: a mean-reverting operator does not
  overshoot its goal at long horizons.
- ``logpdf``, ``predict`` (MAP, the mixture's mode), ``sample``, and ``rollout`` (mean and
  variance over a horizon, jumps included in the moments), the input of the MPC.
- ``to_casadi()``: the same terms as a ``casadi.Function`` (the MPC's operator dynamics), from
  each model's symbolic twin of its terms; ``to_casadi(parametric=True)`` takes the coefficients
  as a third input (``parameter_vector()``), so a controller built once follows a model whose
  coefficients change every sample (the online belief's), as long as ``casadi_structure()``
  is the same.

A model writes only ``_terms`` (numpy) and ``_casadi_terms`` (the same formulas on CasADi
symbols with the coefficients as a vector), ``parameter_vector`` and ``casadi_structure``.

Equation numbers are those of the paper this package implements: Bowman and Zhang,
"Human Motion Intent Inferencing in Teleoperation Through a SINDy Paradigm".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ._base import Estimator
from ._validation import (
    DEFAULT_MAX_STEPS,
    MAX_POSITION_M,
    MAX_TIME_S,
    as_array,
    as_choice,
    as_int,
    as_positive,
    check_fitted,
    check_memory,
    check_positions,
    check_rng,
)
from .density import log_mixture, mixture_mode, sample_mixture
from .exceptions import SolverError, ValidationError

__all__ = ["CASADI_OUTPUTS", "FORMS", "OperatorModel", "Rollout", "Terms", "Transition"]

FORMS = ("paper", "propagated")
#: Output names of :meth:`OperatorModel.to_casadi`, in order; each of size D.
CASADI_OUTPUTS = ("drift", "diffusion", "jump_rate", "jump_var", "jump_mean")


class Terms(NamedTuple):
    """The five jump-drift-diffusion terms at rows ``(x, g)``, each (n, D) (or CasADi (D,)).

    ``drift`` mu (m/s), ``diffusion`` sigma² (m²/s), ``jump_rate`` lambda (1/s), ``jump_var``
    sigma_b² (m²), ``jump_mean`` mu_b (m).
    """

    drift: Any
    diffusion: Any
    jump_rate: Any
    jump_var: Any
    jump_mean: Any


class Transition(NamedTuple):
    """Per-axis mixture ``sum_k Pois(k; n_jumps) N(mean + k jump_mean, var + k jump_var)``."""

    mean: np.ndarray
    var: np.ndarray
    n_jumps: np.ndarray
    jump_mean: np.ndarray
    jump_var: np.ndarray


class Rollout(NamedTuple):
    """Forward rollout: ``t`` (N+1,) seconds, ``mean`` and ``var`` (N+1, D) of the hand position."""

    t: np.ndarray
    mean: np.ndarray
    var: np.ndarray


def _phi1(z: np.ndarray) -> np.ndarray:
    """(exp(z) - 1) / z, accurate near 0."""
    small = np.abs(z) < 1e-6
    zs = np.where(small, 1.0, z)
    return np.where(small, 1.0 + z / 2.0 + z**2 / 6.0, np.expm1(zs) / zs)


def _flow(j: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``h phi1(j h) = (exp(j h) - 1) / j``: the integral of the linearised flow over ``h`` seconds,
    formed without ``h`` times a vanishing ``phi1`` (which would lose a mean-reverting operator's
    finite limit ``-1 / j`` at long horizons)."""
    z = j * h
    small = np.abs(z) < 1e-6
    return np.where(small, h * (1.0 + z / 2.0 + z**2 / 6.0), np.expm1(z) / np.where(small, 1.0, j))


class OperatorModel(Estimator):
    """Base class: subclasses implement ``_terms``, ``_casadi_terms``, ``parameter_vector`` and
    ``casadi_structure``, and have ``n_features_in_`` once fitted (or given)."""

    #: Variance floor (m²) for the zero-horizon limit and degenerate fits.
    var_floor = 1e-14
    #: True when the drift is linear in x: one exponential-integrator step is then exact.
    linear_drift = False

    # ---------------------------------------------------------------- the terms
    def _terms(self, x: np.ndarray, g: np.ndarray) -> Terms:  # pragma: no cover - abstract
        """The five terms at validated rows ``x``, ``g`` (n, D), each (n, D)."""
        raise NotImplementedError

    def _casadi_terms(self, x: Any, g: Any, p: Any) -> Terms:  # pragma: no cover - abstract
        """The symbolic twin of :meth:`_terms`: CasADi ``x``, ``g`` (D,) and coefficients ``p`` (P,)."""
        raise NotImplementedError

    def parameter_vector(self) -> np.ndarray:  # pragma: no cover - abstract
        """The model's coefficients (P,), the third input of ``to_casadi(parametric=True)``."""
        raise NotImplementedError

    def casadi_structure(self) -> tuple:  # pragma: no cover - abstract
        """A hashable key: models with equal keys share one parametric CasADi function."""
        raise NotImplementedError

    def _check_xg(self, x: Any, g: Any, xname: str = "x") -> tuple[np.ndarray, np.ndarray]:
        check_fitted(self, "n_features_in_")
        d = self.n_features_in_
        # Positions and goals within the domain (1e6 m): the terms are then finite for any sane model.
        x = check_positions(xname, as_array(xname, x, ndim=(1, 2)))
        g = check_positions("g", as_array("g", g, ndim=(1, 2)))
        x = x.reshape(1, -1) if x.ndim == 1 else x
        g = g.reshape(1, -1) if g.ndim == 1 else g
        if x.shape[1] != d:
            raise ValidationError(f"{xname}: expected {d} columns (one per axis), got shape {x.shape}")
        if g.shape[1] != d:
            raise ValidationError(f"g: expected {d} columns (one per axis), got shape {g.shape}")
        if g.shape[0] == 1 and x.shape[0] > 1:
            g = np.broadcast_to(g, x.shape)
        if x.shape[0] == 1 and g.shape[0] > 1:
            x = np.broadcast_to(x, g.shape)
        if x.shape[0] != g.shape[0]:
            raise ValidationError(f"g: expected {x.shape[0]} rows to match {xname}, got {g.shape[0]}")
        return x, g

    def terms(self, x: Any, g: Any) -> Terms:
        """All five terms at rows ``x``, ``g`` (n, D), each (n, D)."""
        x, g = self._check_xg(x, g)
        return Terms(*(np.broadcast_to(v, x.shape) for v in self._terms(x, g)))

    def drift(self, x: Any, g: Any) -> np.ndarray:
        """Drift mu(x, g) in m/s, (n, D)."""
        return self._terms(*self._check_xg(x, g)).drift

    def diffusion(self, x: Any, g: Any) -> np.ndarray:
        """Diffusion sigma²(x, g) in m²/s, (n, D)."""
        return self._terms(*self._check_xg(x, g)).diffusion

    def jump_rate(self, x: Any, g: Any) -> np.ndarray:
        """Jump rate lambda(x, g) in 1/s, (n, D)."""
        return self._terms(*self._check_xg(x, g)).jump_rate

    def jump_var(self, x: Any, g: Any) -> np.ndarray:
        """Jump variance sigma_b²(x, g) in m², (n, D)."""
        return self._terms(*self._check_xg(x, g)).jump_var

    def jump_mean(self, x: Any, g: Any) -> np.ndarray:
        """Jump mean mu_b(x, g) in m, (n, D)."""
        return self._terms(*self._check_xg(x, g)).jump_mean

    # ------------------------------------------------------------------ CasADi
    def to_casadi(self, *, parametric: bool = False) -> Any:
        """The terms as ``casadi.Function("operator", [x, g], [drift, diffusion, jump_rate,
        jump_var, jump_mean])``, x, g and every output of size D.

        With ``parametric=True``: ``casadi.Function("operator_p", [x, g, p], ...)`` where ``p``
        holds the coefficients (``parameter_vector()``), so one function serves every model of
        the same ``casadi_structure()``. Built from the model's own symbolic twin of its terms,
        never by parsing its equations.
        """
        self._check_casadi()
        import casadi as ca

        d = self.n_features_in_
        x, g = ca.SX.sym("x", d), ca.SX.sym("g", d)
        pvec = self.parameter_vector()
        if parametric:
            p = ca.SX.sym("p", pvec.size)
            inputs, names, fname = [x, g, p], ["x", "g", "p"], "operator_p"
        else:
            p = ca.DM(pvec)
            inputs, names, fname = [x, g], ["x", "g"], "operator"
        # `+ 0 * x` gives every output x's sparsity (constant terms would otherwise be structural).
        terms = [ca.vec(ca.SX(t)) + 0 * x for t in self._casadi_terms(x, g, p)]
        return ca.Function(fname, inputs, terms, names, list(CASADI_OUTPUTS))

    def _check_casadi(self) -> None:
        check_fitted(self, "n_features_in_")

    def save_casadi(self, path: Any, *, parametric: bool = False, c_code: bool = False) -> Any:
        """Save :meth:`to_casadi` as a ``.casadi`` file (and, with ``c_code``, ``<stem>.c``).

        A ``.casadi`` file can hold generated native code when loaded: treat it as trusted input only.
        """
        import os
        from pathlib import Path

        f = self.to_casadi(parametric=parametric)
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        f.save(str(p))
        if c_code:
            import casadi as ca

            gen = ca.CodeGenerator(p.stem + ".c")
            gen.add(f)
            gen.generate(str(p.parent) + os.sep)
        return p

    def _drift_slope(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """d mu_k / d x_k per axis (axes are independent), by central differences."""
        h = 1e-6 * (1.0 + np.abs(x))
        out = np.empty_like(x)
        for k in range(x.shape[1]):
            xp, xm = x.copy(), x.copy()
            xp[:, k] += h[:, k]
            xm[:, k] -= h[:, k]
            out[:, k] = (self._terms(xp, g).drift[:, k] - self._terms(xm, g).drift[:, k]) / (2 * h[:, k])
        return out

    # ------------------------------------------------------------ transitions
    def transition(self, x_s: Any, g: Any, tau: Any, form: str = "paper", *, n_sub: int = 40) -> Transition:
        """Per-axis transition mixture from ``x_s`` over ``tau`` seconds (scalar or (n,))."""
        form = as_choice("form", form, FORMS)
        x_s, g = self._check_xg(x_s, g, "x_s")
        tau = as_array("tau", tau, ndim=(0, 1))
        if np.any(tau <= 0) or np.any(tau > MAX_TIME_S):
            raise ValidationError(
                f"tau: expected positive horizons of at most {MAX_TIME_S:g} s, got {float(tau.min())} "
                f"to {float(tau.max())}"
            )
        if tau.ndim == 1 and tau.shape[0] not in (1, x_s.shape[0]):
            raise ValidationError(
                f"tau: expected a scalar or one horizon per row ({x_s.shape[0]}), got {tau.shape[0]} values"
            )
        tau = np.broadcast_to(tau.reshape(-1, 1) if tau.ndim == 1 else tau, (x_s.shape[0], 1)).astype(float)
        # Overflow is detected once, at the end (_checked), for both forms: never a silent inf.
        with np.errstate(over="ignore", invalid="ignore"):
            mu, s2, lam, jv, jm = self._terms(x_s, g)
            n_jumps = lam * tau
            if form == "paper":
                tr = Transition(x_s + mu * tau, np.maximum(s2 * tau, self.var_floor), n_jumps, jm, jv)
                return self._checked(tr, tau, "paper")
        n_sub = 1 if self.linear_drift else as_int("n_sub", n_sub, minimum=1)
        h = tau / n_sub
        m = x_s.copy()
        v = np.zeros_like(x_s)
        lengths = []  # log flow of each sub-step, carried backwards below for the jumps
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(n_sub):
                mu_j, s2_j = self._terms(m, g)[:2]
                j = self._drift_slope(m, g)
                jh = j * h
                v = np.exp(2 * jh) * v + s2_j * _flow(2 * j, h)
                m = m + mu_j * _flow(j, h)
                lengths.append(jh)
            # Jumps arrive uniformly in [0, tau]: a jump in step j is carried by the flow of the
            # remaining steps. a1 = mean flow, a2 = mean squared flow.
            a1 = np.zeros_like(x_s)
            a2 = np.zeros_like(x_s)
            after = np.zeros_like(x_s)  # log flow from the end of step j to tau
            for j in reversed(range(n_sub)):
                jh = lengths[j]
                a1 += np.exp(after) * _phi1(jh)
                a2 += np.exp(2 * after) * _phi1(2 * jh)
                after = after + jh
            a1 /= n_sub
            a2 /= n_sub
            jump_var = np.maximum((jv + jm**2) * a2 - jm**2 * a1**2, 0.0)
            tr = Transition(m, np.maximum(v, self.var_floor), n_jumps, jm * a1, jump_var)
        return self._checked(tr, tau, "propagated")

    @staticmethod
    def _checked(tr: Transition, tau: np.ndarray, form: str) -> Transition:
        """``tr`` when every moment is finite and its mean stays within ten times the domain of
        positions (beyond, log densities overflow); else the :class:`SolverError` that says why."""
        if all(np.all(np.isfinite(v)) for v in tr):
            with np.errstate(over="ignore", invalid="ignore"):
                reach = float(np.max(np.abs(tr.mean + tr.n_jumps * tr.jump_mean)))
            if reach <= 10 * MAX_POSITION_M:
                return tr
            raise SolverError(
                f"tau: over {float(np.max(tau)):g} s the model carries the hand {reach:.3g} m away, beyond "
                f"the domain of positions ({MAX_POSITION_M:g} m): its drift or jump mean is absurd"
            )
        if form == "propagated":
            raise SolverError(
                f"tau: the model's drift diverges within {float(np.max(tau)):g} s (a locally repelling "
                "fit); the propagated moments overflow. Use form='paper', a shorter horizon, or a "
                "lower-degree drift library"
            )
        raise SolverError(
            f"tau: over {float(np.max(tau)):g} s the held drift, diffusion or jump rate of eq 3 overflow "
            "(the transition's mean, variance or expected jumps are not finite); use a shorter horizon"
        )

    def logpdf_axes(self, x_t: Any, x_s: Any, g: Any, tau: Any, form: str = "paper") -> np.ndarray:
        """Per-axis log density of ``x_t`` (n, D)."""
        tr = self.transition(x_s, g, tau, form)
        x_t = check_positions("x_t", as_array("x_t", x_t, ndim=(1, 2)))
        x_t = x_t.reshape(1, -1) if x_t.ndim == 1 else x_t
        if x_t.shape[1] != tr.mean.shape[1]:
            raise ValidationError(f"x_t: expected {tr.mean.shape[1]} columns, got shape {x_t.shape}")
        return log_mixture(x_t, *tr)

    def logpdf(self, x_t: Any, x_s: Any, g: Any, tau: Any, form: str = "paper") -> np.ndarray:
        """Log density (n,) of ``x_t`` after ``tau`` s from ``x_s`` toward ``g`` (eq 3; axes independent)."""
        return self.logpdf_axes(x_t, x_s, g, tau, form).sum(axis=1)

    def predict(self, x_s: Any, g: Any, tau: Any, form: str = "paper") -> np.ndarray:
        """MAP prediction (n, D): the transition density's mode."""
        return mixture_mode(*self.transition(x_s, g, tau, form))

    def sample(self, x_s: Any, g: Any, tau: Any, *, rng: Any = None, form: str = "paper") -> np.ndarray:
        """One draw (n, D) from the transition density."""
        return sample_mixture(check_rng(rng), *self.transition(x_s, g, tau, form))

    def rollout(
        self,
        x0: Any,
        g: Any,
        n_steps: int,
        dt: float,
        *,
        max_steps: int | None = None,
        max_memory_bytes: int | None = None,
    ) -> Rollout:
        """Mean and variance of the hand position over ``n_steps`` steps of ``dt`` seconds.

        ``g`` is one goal (D,) or a goal per step (n_steps, D). The moments include the jumps:
        ``dm = (mu + lambda mu_b) dt``, ``dv = (2 mu' v + sigma² + lambda (sigma_b² + mu_b²)) dt``,
        integrated exactly for a locally linear drift.

        The rollout is a loop over steps: more than ``max_steps`` (default 100,000, 1.4 h at
        20 Hz) or more memory than ``max_memory_bytes`` (default 2 GiB, or the
        ``PSYCHIC_MAX_MEMORY_BYTES`` environment variable) is refused before it starts, and so
        is a horizon ``n_steps * dt`` beyond 1e12 s.
        """
        check_fitted(self, "n_features_in_")
        d = self.n_features_in_
        n_steps = as_int("n_steps", n_steps, minimum=1)
        cap = DEFAULT_MAX_STEPS if max_steps is None else as_int("max_steps", max_steps, minimum=1)
        if n_steps > cap:
            raise ValidationError(
                f"n_steps: {n_steps} steps is above the limit of {cap} (one model evaluation each); "
                "pass max_steps= to allow more"
            )
        check_memory(8.0 * (n_steps + 1) * d * 4, f"rollout of {n_steps} steps", max_memory_bytes)
        dt = as_positive("dt", dt)
        if n_steps * dt > MAX_TIME_S:
            horizon = n_steps * dt
            raise ValidationError(f"dt: the horizon n_steps * dt = {horizon:g} s is over {MAX_TIME_S:g} s")
        x0 = check_positions("x0", as_array("x0", x0, shape=(d,)))
        g = check_positions("g", as_array("g", g, ndim=(1, 2)))
        goals = np.broadcast_to(g, (n_steps, d)) if g.ndim == 1 else g
        if goals.shape != (n_steps, d):
            raise ValidationError(f"g: expected shape ({d},) or ({n_steps}, {d}), got {g.shape}")
        mean = np.empty((n_steps + 1, d))
        var = np.empty((n_steps + 1, d))
        mean[0], var[0] = x0, 0.0
        for i in range(n_steps):
            m, gi = mean[i : i + 1], goals[i : i + 1]
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported after the loop
                mu, s2, lam, jv, jm = self._terms(m, gi)
                jh = self._drift_slope(m, gi) * dt
                mean[i + 1] = (m + (mu + lam * jm) * dt * _phi1(jh))[0]
                var[i + 1] = (
                    np.exp(2 * jh) * var[i : i + 1] + (s2 + lam * (jv + jm**2)) * dt * _phi1(2 * jh)
                )[0]
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))):
            raise SolverError(
                f"n_steps: the model's drift diverges within {n_steps * dt:g} s; the rollout overflows"
            )
        return Rollout(np.arange(n_steps + 1) * dt, mean, var)
