"""The operator's hand rolled forward over the MPC horizon, in CasADi.

From an operator model's parametric export ``model.to_casadi(parametric=True)``, a
``casadi.Function("operator_p", [x, g, p], [drift, diffusion, jump_rate, jump_var, jump_mean])``,
:class:`OperatorDynamics` builds one function ``rollout(x0, g, p) -> (mean, var)`` over N steps of
dt, the same recursion as the numpy ``OperatorModel.rollout``: per step and axis, with
``jh = (d mu / d x) dt`` (the diagonal of the drift's CasADi Jacobian; axes are independent),

    mean' = m + (mu + lambda mu_b) dt phi1(jh)
    var'  = exp(2 jh) var + (sigma² + lambda (sigma_b² + mu_b²)) dt phi1(2 jh),
    phi1(z) = (exp(z) - 1) / z,

the exponential integrator of the moment equations ``dm = (mu + lambda mu_b) dt`` and
``dv = (2 mu' v + sigma² + lambda (sigma_b² + mu_b²)) dt`` (jumps enter through their moments).

The function is built once per model *structure*; the coefficients ``p`` are an input, so the
MPC follows the online model (a new ``parameter_vector()`` every sample) without rebuilding.
A model whose ``to_casadi`` takes no ``parametric`` argument is used with its coefficients
baked in (``p`` of size 0).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from psychic.exceptions import ValidationError

from .function_cache import FunctionCache

__all__ = ["OperatorDynamics", "OperatorFunction", "operator_function"]

_OUTPUTS = ("drift", "diffusion", "jump_rate", "jump_var", "jump_mean")


class OperatorFunction(NamedTuple):
    """A model's CasADi terms ``function(x, g, p)``, its coefficients and structure key."""

    function: Any
    parameters: np.ndarray
    structure: Any


def _n_axes(model: Any) -> int:
    d = getattr(model, "n_features_in_", None)
    if not isinstance(d, (int, np.integer)) or d < 1:
        raise ValidationError(
            f"model: expected a fitted operator model (n_features_in_ = number of axes), got "
            f"{type(model).__name__} without it; call fit(...) first"
        )
    return int(d)


def _parameters(model: Any, f: Any) -> np.ndarray:
    """``model.parameter_vector()`` checked against the parametric function ``f``."""
    params = np.asarray(model.parameter_vector(), dtype=float).reshape(-1)
    if params.size != f.numel_in(2) or not np.all(np.isfinite(params)):
        raise ValidationError(
            f"model: parameter_vector() has {params.size} values (finite: "
            f"{bool(np.all(np.isfinite(params)))}), its parametric function takes {f.numel_in(2)}"
        )
    return params


def _cache_key(model: Any, n_steps: int, dt: float) -> tuple | None:
    """What determines a parametric model's rollout: its class, ``casadi_structure()``, N and dt."""
    structure = getattr(model, "casadi_structure", None)
    if not callable(structure):
        return None
    try:
        s = structure()
    except Exception:  # a model that cannot say: built, not kept
        return None
    return None if s is None else (type(model), s, n_steps, dt)


# (class, structure, N, dt) -> (terms, rollout, structure) of parametric models
_ROLLOUTS = FunctionCache()


def operator_function(model: Any) -> OperatorFunction:
    """The parametric CasADi terms of ``model`` (coefficients as input ``p``).

    Raises ValidationError naming ``model`` when it has no ``to_casadi`` or its export does not
    have the inputs x, g (and p) and the outputs drift, diffusion, jump_rate, jump_var of size D.
    A missing ``jump_mean`` output is zero-mean jumps.
    """
    d = _n_axes(model)
    to_casadi = getattr(model, "to_casadi", None)
    if not callable(to_casadi):
        raise ValidationError(
            f"model: {type(model).__name__} has no to_casadi(); the MPC needs an operator model "
            "with a CasADi export (SindyOperator, NLLOperator, LinearOperator)"
        )
    parametric = True
    try:
        f = to_casadi(parametric=True)
    except TypeError:
        parametric = False
        f = to_casadi()
    if not isinstance(f, ca.Function):
        raise ValidationError(f"model: to_casadi() returned {type(f).__name__}, expected a casadi.Function")
    names_out = f.name_out()
    missing = [n for n in _OUTPUTS[:4] if n not in names_out]
    if missing:
        raise ValidationError(f"model: to_casadi() lacks the output(s) {missing}; it has {names_out}")
    n_in = 3 if parametric else 2
    if f.n_in() != n_in or any(f.size1_in(i) != d for i in range(2)):
        raise ValidationError(
            f"model: to_casadi({'parametric=True' if parametric else ''}) expected inputs "
            f"{'(x, g, p)' if parametric else '(x, g)'} with x, g of size {d}, got "
            f"{f.name_in()} of sizes {[f.size1_in(i) for i in range(f.n_in())]}"
        )
    if parametric:
        params = _parameters(model, f)
        structure = model.casadi_structure() if callable(getattr(model, "casadi_structure", None)) else None
    else:
        x, g, p = ca.SX.sym("x", d), ca.SX.sym("g", d), ca.SX.sym("p", 0)
        out = dict(zip(f.name_out(), f.call([x, g]), strict=True))
        f = ca.Function(
            "operator_p",
            [x, g, p],
            [out[n] if n in out else ca.SX.zeros(d) for n in _OUTPUTS],
            ["x", "g", "p"],
            list(_OUTPUTS),
        )
        params, structure = np.zeros(0), None
    for n in _OUTPUTS:
        if n in f.name_out() and f.numel_out(f.index_out(n)) != d:
            raise ValidationError(
                f"model: to_casadi() output {n!r} has size {f.numel_out(f.index_out(n))}, expected {d}"
            )
    return OperatorFunction(f, params, structure)


class OperatorDynamics:
    """Mean and variance of the hand over ``n_steps`` steps of ``dt`` s, one CasADi function.

    Parameters
    ----------
    model : OperatorModel
        Fitted; its ``to_casadi(parametric=True)`` defines the structure. Its
        ``parameter_vector()`` is the default ``p``.
    n_steps : int
        N, the horizon.
    dt : float
        Step (s).

    Attributes
    ----------
    function : ``casadi.Function("operator_rollout", [x0, g, p], [mean, var])``, mean and var
        (D, N+1), column 0 the start (variance 0).
    parameters : (P,) the model's coefficients.
    structure : the model's ``casadi_structure()`` (None when it has none).
    """

    def __init__(self, model: Any, n_steps: int, dt: float) -> None:
        self.n_axes = d = _n_axes(model)
        self.n_steps = int(n_steps)
        self.dt = float(dt)
        # a parametric model's functions are built once per structure, horizon and step
        self.key = _cache_key(model, self.n_steps, self.dt)
        kept = _ROLLOUTS.lookup(self.key)
        if kept is not None and np.size(model.parameter_vector()) != kept[0].numel_in(2):
            kept = None  # a structure key that does not determine the function: built afresh
        if kept is not None:
            self.terms, self.function, self.structure = kept
            self.parameters = _parameters(model, self.terms)
        else:
            op = operator_function(model)
            self.parameters, self.structure, self.terms = op.parameters, op.structure, op.function
            self.function = self._rollout_function(op.function, d)
            if op.structure is None:  # coefficients built in: nothing to share
                self.key = None
            _ROLLOUTS.store(self.key, (self.terms, self.function, self.structure))
        self._buffer = None
        self._last_model: Any = None  # parameters_for's last model and whether its structure matched
        self._last_match = False
        self._matched: Any = self.structure  # a structure object found equal to ours (snapshots share one)

    def _rollout_function(self, f: Any, d: int) -> Any:
        x0, g = ca.SX.sym("x0", d), ca.SX.sym("g", d)
        p = ca.SX.sym("p", f.numel_in(2))
        # one step as its own function: the drift's Jacobian is formed once, symbolically
        m, v = ca.SX.sym("m", d), ca.SX.sym("v", d)
        out = dict(zip(f.name_out(), f.call([m, g, p]), strict=True))
        mu, s2, lam, jv = out["drift"], out["diffusion"], out["jump_rate"], out["jump_var"]
        jm = out["jump_mean"] if "jump_mean" in out else ca.SX.zeros(d)
        jh = ca.diag(ca.jacobian(mu, m)) * self.dt
        m_next = m + (mu + lam * jm) * self.dt * _phi1(jh)
        v_next = ca.exp(2 * jh) * v + (s2 + lam * (jv + jm**2)) * self.dt * _phi1(2 * jh)
        step = ca.Function("operator_step", [m, v, g, p], [m_next, v_next])
        means, variances = [x0], [ca.SX.zeros(d)]
        for _ in range(self.n_steps):
            mk, vk = step(means[-1], variances[-1], g, p)
            means.append(mk)
            variances.append(vk)
        return ca.Function(
            "operator_rollout",
            [x0, g, p],
            [ca.horzcat(*means), ca.horzcat(*variances)],
            ["x0", "g", "p"],
            ["mean", "var"],
        )

    def parameters_for(self, model: Any) -> np.ndarray | None:
        """``model.parameter_vector()`` when ``model`` shares the built structure, else None.

        Whether the structure matches is kept for the last model object asked about (a
        belief held over several control steps is not compared again); its coefficients
        are read on every call.
        """
        if model is None or self.structure is None or self.parameters.size == 0:
            return None
        try:
            if model is not self._last_model:
                structure = model.casadi_structure()
                # the snapshots of one stream share one structure object: compared once
                self._last_match = structure is not None and (
                    structure is self._matched or bool(structure == self.structure)
                )
                if self._last_match:
                    self._matched = structure
                self._last_model = model
            if not self._last_match:
                return None
            p = model.parameter_vector()
            if type(p) is not np.ndarray or p.dtype != np.float64 or p.ndim != 1:
                p = np.asarray(p, dtype=float).reshape(-1)
        except Exception:  # a snapshot that cannot report its coefficients is not followed
            return None
        # finite (the sum of squares of a NaN or inf, or of values beyond 1e154, is not)
        if p.shape != self.parameters.shape or not math.isfinite(np.vdot(p, p)):
            return None
        return p

    def rollout(
        self, x0: np.ndarray, g: np.ndarray, p: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(mean, var), each (N+1, D), from ``x0`` (D,) toward ``g`` (D,) with coefficients ``p``.

        Evaluated through a CasADi function buffer (inputs and outputs written in place, a few
        microseconds); the returned arrays are fresh copies.
        """
        if self._buffer is None:
            self._bind()
        self._x0[:] = x0
        self._g[:] = g
        self._p[:] = self.parameters if p is None else p
        self._eval()
        return self._mean.copy(), self._var.copy()

    def _bind(self) -> None:
        d, n = self.n_axes, self.n_steps
        self._x0, self._g = np.zeros(d), np.zeros(d)
        self._p = np.zeros(self.parameters.size)
        # CasADi is column-major: a (D, N+1) output is a C-ordered (N+1, D) array
        self._mean, self._var = np.zeros((n + 1, d)), np.zeros((n + 1, d))
        self._buffer, self._eval = self.function.buffer()
        for i, arr in enumerate((self._x0, self._g, self._p)):
            self._buffer.set_arg(i, memoryview(arr))
        self._buffer.set_res(0, memoryview(self._mean))
        self._buffer.set_res(1, memoryview(self._var))


def _phi1(z: Any) -> Any:
    """(exp(z) - 1) / z, with its Taylor series near 0 (as the numpy rollout)."""
    small = ca.fabs(z) < 1e-6
    zs = ca.if_else(small, 1.0, z)
    return ca.if_else(small, 1.0 + z / 2.0 + z**2 / 6.0, ca.expm1(zs) / zs)
