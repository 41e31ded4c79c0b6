"""Reading a :class:`~psychic.sindy.SindyOperator` model file, every field checked."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ._persist import dumps_strict, file_int, read_model, require
from .exceptions import ModelFileError, ValidationError
from .polynomial import PolynomialTerms

__all__ = ["read_sindy"]


def read_sindy(cls: type, path: str | os.PathLike[str]) -> Any:
    """A ``cls`` (SindyOperator) model from the file at ``path`` written by its ``save``: types,
    finiteness, signs, integer powers within the library degree and one polynomial per axis
    checked; a bad file raises :class:`ModelFileError` naming the field."""
    _, model = read_model(path, ("sindy",))
    src = Path(path).name
    params = require(model, "params", src)
    if not isinstance(params, dict):
        raise ModelFileError(f"{src}: field 'params' must be an object, got {params!r}")
    try:
        obj = cls(**params)
    except TypeError as exc:
        raise ModelFileError(f"{src}: unknown model parameters ({exc})") from None
    degree = file_int(obj.degree, "params.degree", src, minimum=1)
    moment_degree = file_int(obj.moment_degree, "params.moment_degree", src, minimum=0)
    file_int(obj.min_samples, "params.min_samples", src, minimum=5)
    try:
        dumps_strict(params, "params")
    except ValidationError as exc:
        raise ModelFileError(f"{src}: {exc}") from None
    ssr_ok = obj.ssr is None or isinstance(obj.ssr, dict)
    if obj.jump_method not in ("mixture", "moments") or not ssr_ok:
        raise ModelFileError(f"{src}: field 'params' has jump_method {obj.jump_method!r} (mixture or "
                             f"moments) and ssr {obj.ssr!r} (null or an object)")  # fmt: skip
    library = model.get("library", {"type": "polynomial", "variables": ["x", "g"], "degree": degree})
    if library != {"type": "polynomial", "variables": ["x", "g"], "degree": degree}:
        raise ModelFileError(f"{src}: field 'library' {library!r} disagrees with degree {degree}")
    axes = require(model, "axes", src)
    if not (isinstance(axes, list) and axes and all(isinstance(a, str) and a for a in axes)
            and len(set(axes)) == len(axes)):  # fmt: skip
        raise ModelFileError(f"{src}: field 'axes' must list distinct axis names, got {axes!r}")
    mixture = obj.jump_method == "mixture"

    def load_terms(key: str, max_degree: int, present: bool, constant: bool = False) -> Any:
        raw = require(model, key, src)
        if not present:
            if raw is not None:
                raise ModelFileError(f"{src}: field {key!r} must be null ({obj.jump_method!r} jumps)")
            return None
        if not isinstance(raw, list) or len(raw) != len(axes):
            n = len(raw) if isinstance(raw, list) else repr(raw)
            raise ModelFileError(f"{src}: field {key!r} must hold one polynomial per axis "
                                 f"({len(axes)} for {axes}), got {n}")  # fmt: skip
        terms = [PolynomialTerms.from_dict(r, f"{src} {key}[{k}]") for k, r in enumerate(raw)]
        for k, t in enumerate(terms):
            top = int(t.powers.sum(axis=1).max()) if t.powers.size else 0
            if top > max_degree or (constant and np.any(t.coef < 0)):
                raise ModelFileError(
                    f"{src}: field '{key}[{k}]' must be a polynomial of degree <= {max_degree}"
                    + (" with non-negative coefficients" if constant else "")
                    + f", got powers {t.powers.tolist()} and coef {t.coef.tolist()}"
                )
        return terms

    obj.drift_ = load_terms("drift", degree, True)
    obj.diffusion_terms_, obj.jump_rate_terms_, obj.jump_var_terms_ = (
        load_terms(k, 0, mixture, constant=True) for k in ("diffusion", "jump_rate", "jump_var")
    )
    obj.k2_terms_, obj.k4_terms_, obj.k6_terms_ = (
        load_terms(k, moment_degree, not mixture) for k in ("k2", "k4", "k6")
    )
    obj.axes_ = tuple(axes)
    obj.n_features_in_ = len(axes)
    return obj
