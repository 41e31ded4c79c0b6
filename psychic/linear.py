"""A jump-diffusion operator with linear drift toward the goal: ``mu = theta (g - x)``.

Parameters may differ per known goal (``goals`` (K, D) with parameters (K, D)); a row's goal
input selects the parameters of the nearest known goal. This is the generating model of
:func:`psychic.simulate_operator` (``from_truth``) and the form the NLL baseline fits.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ._persist import read_model, require, write_model
from ._validation import as_array
from .exceptions import ModelFileError, ValidationError
from .operator import OperatorModel
from .trajectory import nearest_goal_index

__all__ = ["LinearOperator"]

_PARAMS = ("theta", "sigma2", "lam", "sigma_b2", "mu_b")


class LinearOperator(OperatorModel):
    linear_drift = True

    """``dX = theta (g - X) dt + sigma dW + beta dP`` per axis, ``beta ~ N(jump_mean, jump_var)``.

    Parameters
    ----------
    theta, sigma2, lam, sigma_b2, mu_b : float, (D,) or (K, D)
        Drift rate (1/s), diffusion sigma² (m²/s), jump rate lambda (1/s), jump variance
        sigma_b² (m²) and jump mean mu_b (m): the paper's symbols, so that they do not collide
        with the protocol's ``diffusion(x, g)`` etc.
    goals : (K, D), optional
        Known goals the per-goal parameter rows belong to.
    """

    def __init__(
        self,
        theta: Any = 1.0,
        sigma2: Any = 1e-4,
        lam: Any = 0.0,
        sigma_b2: Any = 0.0,
        mu_b: Any = 0.0,
        goals: Any = None,
    ) -> None:
        self.theta = theta
        self.sigma2 = sigma2
        self.lam = lam
        self.sigma_b2 = sigma_b2
        self.mu_b = mu_b
        self.goals = goals
        self._setup()

    def _setup(self) -> None:
        params = self.get_params()
        arrays = {k: as_array(k, params[k], ndim=(0, 1, 2)) for k in _PARAMS}
        goals = None if params["goals"] is None else as_array("goals", params["goals"], ndim=2)
        dims = {a.shape[-1] for a in arrays.values() if a.ndim >= 1}
        if goals is not None:
            dims.add(goals.shape[1])
        if len(dims) > 1:
            raise ValidationError(f"theta, ..., goals: inconsistent numbers of axes {sorted(dims)}")
        d = dims.pop() if dims else 1
        k = 1 if goals is None else goals.shape[0]
        table = {}
        for name, a in arrays.items():
            if a.ndim == 2 and a.shape[0] != k:
                raise ValidationError(f"{name}: {a.shape[0]} per-goal rows need goals with {a.shape[0]} rows")
            table[name] = np.broadcast_to(a, (k, d)).astype(float).copy()
        for name in ("sigma2", "lam", "sigma_b2"):
            if np.any(table[name] < 0):
                raise ValidationError(f"{name}: expected non-negative values, got {table[name].tolist()}")
        self._table = table
        self._goals = goals
        self.n_features_in_ = d

    @classmethod
    def from_truth(cls, params: dict[str, Any]) -> LinearOperator:
        """The generating model of a :func:`psychic.simulate_operator` run (its ``truth.params``)."""
        return cls(
            theta=params["theta"],
            sigma2=params["diffusion"],
            lam=params["jump_rate"],
            sigma_b2=params["jump_var"],
            mu_b=0.0,
        )

    def goal_index(self, g: np.ndarray) -> np.ndarray:
        """Index (n,) of the known goal nearest to each row of ``g`` (0 without goals)."""
        if self._goals is None:
            return np.zeros(g.shape[0], dtype=int)
        return nearest_goal_index(g, self._goals)

    def _terms(self, x: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, ...]:
        idx = self.goal_index(g)
        t = self._table
        return (
            t["theta"][idx] * (g - x),
            t["sigma2"][idx],
            t["lam"][idx],
            t["sigma_b2"][idx],
            t["mu_b"][idx],
        )

    def _drift_slope(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        return -self._table["theta"][self.goal_index(g)]

    def equations(self) -> list[str]:
        lines = []
        names = ("x", "y", "z")
        for k in range(self._table["theta"].shape[0]):
            head = "" if self._goals is None else f"goal {k} {np.round(self._goals[k], 4).tolist()}: "
            for a in range(self.n_features_in_):
                ax = names[a] if self.n_features_in_ <= 3 else f"x{a}"
                t = {n: self._table[n][k, a] for n in _PARAMS}
                lines.append(
                    f"{head}d{ax} = {t['theta']:.4g} (g_{ax} - {ax}) dt + sqrt({t['sigma2']:.4g}) dW"
                    f" + N({t['mu_b']:.3g}, {t['sigma_b2']:.4g}) dP[{t['lam']:.4g}/s]"
                )
        return lines

    # ------------------------------------------------------------ persistence
    def _model_dict(self) -> dict[str, Any]:
        return {
            **{n: self._table[n].tolist() for n in _PARAMS},
            "goals": None if self._goals is None else self._goals.tolist(),
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        return write_model(path, "linear", self._model_dict())

    @classmethod
    def _from_model_dict(cls, model: dict[str, Any], source: str) -> LinearOperator:
        try:
            return cls(**{n: require(model, n, source) for n in _PARAMS}, goals=model.get("goals"))
        except ValidationError as exc:
            raise ModelFileError(f"{source}: invalid model parameters ({exc})") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LinearOperator:
        _, model = read_model(path, ("linear",))
        return cls._from_model_dict(model, Path(path).name)
