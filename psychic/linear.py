"""A jump-diffusion operator with linear drift toward the goal: ``mu = theta (g - x)``.

Parameters may differ per known goal (``goals`` (K, D) with parameters (K, D)); a row's goal
input selects the parameters of the nearest known goal. This is the generating model of
:func:`psychic.simulate_operator` (``from_truth``) and the law the NLL baseline fits.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ._persist import file_numbers, read_model, require, write_model
from ._validation import as_array, check_positions
from .exceptions import ModelFileError, ValidationError
from .operator import OperatorModel, Terms
from .trajectory import nearest_goal_index

__all__ = ["PARAM_NAMES", "JumpDiffusionParams", "LinearOperator"]

#: The five parameters of the linear-drift law, in the order of :meth:`LinearOperator.parameter_vector`.
PARAM_NAMES = ("theta", "diffusion", "jump_rate", "jump_var", "jump_mean")
_NON_NEGATIVE = ("diffusion", "jump_rate", "jump_var")


@dataclass(frozen=True, eq=False)
class JumpDiffusionParams:
    """``dX = theta (g - X) dt + sqrt(diffusion) dW + beta dP``, ``beta ~ N(jump_mean, jump_var)``.

    Each field is a scalar, (D,) or (K, D) (one row per known goal): ``theta`` drift rate (1/s),
    ``diffusion`` sigma² (m²/s), ``jump_rate`` lambda (1/s), ``jump_var`` sigma_b² (m²),
    ``jump_mean`` mu_b (m).
    """

    theta: Any = 1.0
    diffusion: Any = 1e-4
    jump_rate: Any = 0.0
    jump_var: Any = 0.0
    jump_mean: Any = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _table(params: Any, goals: Any) -> tuple[dict[str, np.ndarray], np.ndarray | None, int]:
    """Validated (K, D) float arrays of every parameter, the goals (K, D) or None, and D."""
    if params is None:
        params = JumpDiffusionParams()
    if isinstance(params, Mapping):
        unknown = sorted(set(params) - set(PARAM_NAMES))
        if unknown:
            raise ValidationError(
                f"params: unknown parameters {unknown}; expected some of {list(PARAM_NAMES)}"
            )
        params = JumpDiffusionParams(**params)
    if not isinstance(params, JumpDiffusionParams):
        raise ValidationError(
            f"params: expected a JumpDiffusionParams or a mapping of {list(PARAM_NAMES)}, "
            f"got {type(params).__name__}"
        )
    arrays = {k: as_array(k, v, ndim=(0, 1, 2)) for k, v in params.as_dict().items()}
    goals = None if goals is None else as_array("goals", goals, ndim=2)
    dims = {a.shape[-1] for a in arrays.values() if a.ndim >= 1}
    if goals is not None:
        dims.add(goals.shape[1])
    if len(dims) > 1:
        raise ValidationError(f"params, goals: inconsistent numbers of axes {sorted(dims)}")
    d = dims.pop() if dims else 1
    k = 1 if goals is None else goals.shape[0]
    table = {}
    for name, a in arrays.items():
        if a.ndim == 2 and a.shape[0] != k:
            raise ValidationError(f"{name}: {a.shape[0]} per-goal rows need goals with {a.shape[0]} rows")
        table[name] = np.broadcast_to(a, (k, d)).astype(float).copy()
    for name in _NON_NEGATIVE:
        if np.any(table[name] < 0):
            raise ValidationError(f"{name}: expected non-negative values, got {table[name].tolist()}")
    return table, goals, d


class LinearOperator(OperatorModel):
    """The linear-drift jump-diffusion operator with given parameters (no fit).

    Parameters
    ----------
    params : JumpDiffusionParams or mapping, optional
        The law's parameters (``JumpDiffusionParams()`` by default: theta 1/s, diffusion 1e-4 m²/s,
        no jumps).
    goals : (K, D), optional
        Known goals the per-goal parameter rows belong to.

    The parameters are validated on first use and whenever ``params`` or ``goals`` is replaced
    (``set_params``), so the model always evaluates what its parameters say.
    """

    linear_drift = True

    def __init__(
        self, params: JumpDiffusionParams | Mapping[str, Any] | None = None, goals: Any = None
    ) -> None:
        self.params = params
        self.goals = goals

    # ------------------------------------------------------------------ state
    def _state(self) -> tuple[dict[str, np.ndarray], np.ndarray | None, int]:
        cache = self.__dict__.get("_cache")
        if cache is None or cache[0] is not self.params or cache[1] is not self.goals:
            cache = (self.params, self.goals, _table(self.params, self.goals))
            self.__dict__["_cache"] = cache
        return cache[2]

    @property
    def n_features_in_(self) -> int:
        return self._state()[2]

    @property
    def table_(self) -> dict[str, np.ndarray]:
        """The validated parameters, (K, D) each (a copy)."""
        return {k: v.copy() for k, v in self._state()[0].items()}

    @property
    def goals_(self) -> np.ndarray | None:
        goals = self._state()[1]
        return None if goals is None else goals.copy()

    @classmethod
    def from_truth(cls, params: Any) -> LinearOperator:
        """The generating model of a :func:`psychic.simulate_operator` run (its ``truth.params``)."""
        get = params.get if isinstance(params, Mapping) else lambda k: getattr(params, k)
        # An OperatorParams' jump_rate counts independent jumps only; each axis also jumps at sync_rate.
        rate = getattr(params, "total_jump_rate", None)
        return cls(
            JumpDiffusionParams(
                theta=get("theta"),
                diffusion=get("diffusion"),
                jump_rate=get("jump_rate") if rate is None else rate,
                jump_var=get("jump_var"),
            )
        )

    def goal_index(self, g: np.ndarray) -> np.ndarray:
        """Index (n,) of the known goal nearest to each row of ``g`` (0 without goals)."""
        goals = self._state()[1]
        if goals is None:
            return np.zeros(g.shape[0], dtype=int)
        return nearest_goal_index(g, goals)

    def _terms(self, x: np.ndarray, g: np.ndarray) -> Terms:
        idx = self.goal_index(g)
        t = self._state()[0]
        return Terms(
            t["theta"][idx] * (g - x),
            t["diffusion"][idx],
            t["jump_rate"][idx],
            t["jump_var"][idx],
            t["jump_mean"][idx],
        )

    def _drift_slope(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        return -self._state()[0]["theta"][self.goal_index(g)]

    # ------------------------------------------------------------------ CasADi
    def parameter_vector(self) -> np.ndarray:
        """``theta, diffusion, jump_rate, jump_var, jump_mean``, each (K, D) row-major, concatenated."""
        t = self._state()[0]
        return np.concatenate([t[n].ravel() for n in PARAM_NAMES])

    def casadi_structure(self) -> tuple:
        _, goals, d = self._state()
        return ("linear", d, None if goals is None else goals.tobytes())

    def _casadi_terms(self, x: Any, g: Any, p: Any) -> Terms:
        import casadi as ca

        _, goals, d = self._state()
        k = 1 if goals is None else goals.shape[0]
        size = k * d
        rows = [ca.reshape(p[i * size : (i + 1) * size], d, k).T for i in range(len(PARAM_NAMES))]
        if goals is None:
            chosen = [r[0, :].T for r in rows]
        else:
            # The nearest known goal's row (ties to the lower index, as nearest_goal_index does).
            dist = [ca.sumsqr(g - ca.DM(goals[j])) for j in range(k)]
            chosen = [r[k - 1, :].T for r in rows]
            for j in reversed(range(k - 1)):
                nearer = ca.SX(1)
                for i in range(k):
                    if i != j:
                        nearer = nearer * (dist[j] <= dist[i] if i > j else dist[j] < dist[i])
                chosen = [ca.if_else(nearer, r[j, :].T, c) for r, c in zip(rows, chosen, strict=True)]
        theta, s2, lam, jv, jm = chosen
        return Terms(theta * (g - x), s2, lam, jv, jm)

    # ------------------------------------------------------------------ text
    def equations(self) -> list[str]:
        table, goals, d = self._state()
        lines = []
        names = ("x", "y", "z")
        for k in range(table["theta"].shape[0]):
            head = "" if goals is None else f"goal {k} {np.round(goals[k], 4).tolist()}: "
            for a in range(d):
                ax = names[a] if d <= 3 else f"x{a}"
                t = {n: table[n][k, a] for n in PARAM_NAMES}
                lines.append(
                    f"{head}d{ax} = {t['theta']:.4g} (g_{ax} - {ax}) dt + sqrt({t['diffusion']:.4g}) dW"
                    f" + N({t['jump_mean']:.3g}, {t['jump_var']:.4g}) dP[{t['jump_rate']:.4g}/s]"
                )
        return lines

    # ------------------------------------------------------------ persistence
    def _model_dict(self) -> dict[str, Any]:
        table, goals, _ = self._state()
        return {
            **{n: table[n].tolist() for n in PARAM_NAMES},
            "goals": None if goals is None else goals.tolist(),
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        return write_model(path, "linear", self._model_dict())

    @classmethod
    def _from_model_dict(cls, model: dict[str, Any], source: str) -> LinearOperator:
        """The model of a file's ``model`` object, checked: goals null or (K, D) distinct finite
        positions in the domain, each parameter (K, D) of finite JSON numbers (K = 1 without
        goals), diffusion, jump rate and jump variance non-negative; else :class:`ModelFileError`."""
        raw = require(model, "goals", source)
        goals = None if raw is None else file_numbers(raw, "goals", source, ndim=2)
        table = {n: file_numbers(require(model, n, source), n, source, ndim=2) for n in PARAM_NAMES}
        shape = table["theta"].shape
        want = (1 if goals is None else goals.shape[0], shape[1])
        for n, a in table.items():
            if a.shape != want or (goals is not None and goals.shape[1] != want[1]):
                raise ModelFileError(
                    f"{source}: field {n!r} has shape {a.shape}; expected {want} (one row per known "
                    f"goal, one column per axis; goals {None if goals is None else goals.shape})"
                )
        try:
            if goals is not None:
                check_positions("goals", goals)
                same = np.all(goals[:, None] == goals[None], axis=2) & ~np.eye(goals.shape[0], dtype=bool)
                if np.any(same):
                    raise ValidationError(f"goals: rows {np.argwhere(same)[0].tolist()} coincide")
            obj = cls(JumpDiffusionParams(**table), goals=goals)
            obj._state()
        except ValidationError as exc:
            raise ModelFileError(f"{source}: field {exc}") from None
        return obj

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LinearOperator:
        _, model = read_model(path, ("linear",))
        return cls._from_model_dict(model, Path(path).name)
