"""Per-axis polynomials in ``(x, g)`` and the one seam to pysindy.

:func:`fit_polynomial` runs pysindy's SSR on a polynomial library of ``(x_a, g_a)`` with the goal
as the control input (``SINDy(...).fit(x, t, x_dot=target, u=g)``); :class:`PolynomialTerms`
holds the result as the library's ``powers_`` and the coefficients and evaluates it in numpy
and on CasADi symbols, never by parsing strings.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ._persist import file_numbers, require
from .exceptions import ModelFileError, ValidationError

__all__ = ["PolynomialTerms", "fit_polynomial"]


class PolynomialTerms:
    """A fitted polynomial in ``(x, g)`` of one axis: ``sum_j coef_j x**p_j g**q_j``.

    ``powers`` (J, 2) integer exponents of ``(x, g)`` (pysindy's ``feature_library.powers_``),
    ``coef`` (J,).
    """

    __slots__ = ("coef", "names", "powers")

    def __init__(self, powers: Any, coef: Any, names: tuple[str, str] = ("x", "g")) -> None:
        self.powers = np.asarray(powers, dtype=int).reshape(-1, 2)
        self.coef = np.asarray(coef, dtype=float).reshape(-1)
        if self.coef.shape[0] != self.powers.shape[0] or np.any(self.powers < 0):
            raise ValidationError(
                f"powers, coef: {self.powers.shape[0]} terms but {self.coef.shape[0]} coefficients"
            )
        self.names = names

    @classmethod
    def trusted(cls, powers: np.ndarray, coef: np.ndarray, names: tuple[str, str]) -> PolynomialTerms:
        """Terms from an int (J, 2) ``powers`` and a float (J,) ``coef`` already checked (no copy)."""
        obj = object.__new__(cls)
        obj.powers, obj.coef, obj.names = powers, coef, names
        return obj

    def __call__(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        out = np.zeros(np.broadcast(x, g).shape)
        for (p, q), c in zip(self.powers, self.coef, strict=True):
            if c != 0.0:
                out = out + c * x**p * g**q
        return out

    def derivative_x(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        out = np.zeros(np.broadcast(x, g).shape)
        for (p, q), c in zip(self.powers, self.coef, strict=True):
            if c != 0.0 and p > 0:
                out = out + c * p * x ** (p - 1) * g**q
        return out

    def casadi(self, x: Any, g: Any, coef: Any) -> Any:
        """The polynomial on CasADi ``x``, ``g`` with coefficients ``coef`` (J,), symbolic or numeric."""
        out = 0
        for j, (p, q) in enumerate(self.powers):
            out = out + coef[j] * x ** int(p) * g ** int(q)
        return out

    def term_names(self) -> list[str]:
        out = []
        for p, q in self.powers:
            parts = [f"{n}^{e}" if e > 1 else n for n, e in zip(self.names, (p, q), strict=True) if e > 0]
            out.append(" ".join(parts) if parts else "1")
        return out

    def active(self) -> list[str]:
        return [n for n, c in zip(self.term_names(), self.coef, strict=True) if c != 0.0]

    def format(self, precision: int = 4) -> str:
        items = [
            f"{c:+.{precision}g}" + ("" if n == "1" else f" {n}")
            for n, c in zip(self.term_names(), self.coef, strict=True)
            if c != 0.0
        ]
        text = " ".join(items) if items else "0"
        return text[1:] if text.startswith("+") else text

    def to_dict(self) -> dict[str, Any]:
        return {"powers": self.powers.tolist(), "coef": self.coef.tolist(), "names": list(self.names)}

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str) -> PolynomialTerms:
        """Terms read from a model file, checked: ``powers`` a list of ``[x, g]`` pairs of
        non-negative integers (1.7 is refused, not truncated), ``coef`` one finite number per
        term, ``names`` two strings; else a :class:`ModelFileError` naming ``source``."""
        powers = require(d, "powers", source)
        if not isinstance(powers, list):
            raise ModelFileError(f"{source}: field 'powers' must be a list of [x, g] pairs, got {powers!r}")
        for i, row in enumerate(powers):
            ok = isinstance(row, list) and len(row) == 2
            if not ok or any(isinstance(e, bool) or not isinstance(e, int) or e < 0 for e in row):
                raise ModelFileError(
                    f"{source}: field 'powers[{i}]' must be a pair of non-negative integer exponents, "
                    f"got {row!r}"
                )
        coef = file_numbers(require(d, "coef", source), "coef", source, ndim=1)
        if coef.shape[0] != len(powers):
            raise ModelFileError(
                f"{source}: field 'coef' has {coef.shape[0]} values for {len(powers)} terms in 'powers'"
            )
        names = d.get("names", ["x", "g"])
        if not (isinstance(names, list) and len(names) == 2 and all(isinstance(n, str) for n in names)):
            raise ModelFileError(f"{source}: field 'names' must be two strings, got {names!r}")
        return cls(np.asarray(powers, dtype=int).reshape(-1, 2), coef, (names[0], names[1]))


def fit_polynomial(
    x: np.ndarray,
    t: np.ndarray,
    target: np.ndarray,
    u: np.ndarray,
    degree: int,
    optimizer_kw: dict[str, Any],
    names: tuple[str, str],
) -> PolynomialTerms:
    """The one seam to pysindy: SSR on a polynomial library of (x, u), goal as control input."""
    import pysindy as ps

    library = ps.PolynomialLibrary(degree=degree, include_bias=True)
    if not np.any(target):
        # An axis held still (a zero target): the fit is all zeros, and pysindy's SSR would fail
        # on it (it eliminates from an empty set of non-zero coefficients).
        library.fit(np.column_stack([x.reshape(-1, 1), u.reshape(-1, 1)]))
        powers = np.asarray(library.powers_)
        return PolynomialTerms(powers, np.zeros(powers.shape[0]), names)
    model = ps.SINDy(optimizer=ps.SSR(**optimizer_kw), feature_library=library)
    with warnings.catch_warnings():
        # Discrete goal values make powers of g collinear with the bias; SSR removes them.
        warnings.simplefilter("ignore")
        model.fit(
            x.reshape(-1, 1), t=t, x_dot=target.reshape(-1, 1), u=u.reshape(-1, 1), feature_names=list(names)
        )
    powers = np.asarray(model.feature_library.powers_)
    coef = np.asarray(model.coefficients())[0]
    if powers.shape[0] != coef.shape[0]:  # pragma: no cover - a pysindy change
        raise RuntimeError("pysindy returned coefficients that do not match its library's powers_")
    return PolynomialTerms(powers, coef, names)
