"""A minimal estimator base: parameters from ``__init__``'s signature, scikit-learn style."""

from __future__ import annotations

import inspect
from typing import Any, Protocol, runtime_checkable


class Estimator:
    """``get_params`` / ``set_params`` / ``clone`` from the ``__init__`` signature."""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values() if p.name != "self" and p.kind != p.VAR_KEYWORD]

    def get_params(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> Estimator:
        valid = set(self._param_names())
        for key, value in params.items():
            if key not in valid:
                from .exceptions import ValidationError

                raise ValidationError(
                    f"{key}: not a parameter of {type(self).__name__}; valid: {', '.join(sorted(valid))}"
                )
            setattr(self, key, value)
        return self

    def clone(self) -> Estimator:
        """A new, unfitted estimator with the same parameters."""
        return type(self)(**self.get_params())

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


@runtime_checkable
class Streaming(Protocol):
    """The streaming protocol: ``reset()`` forgets the stream, ``update(t, x)`` takes one sample
    ``x`` (D,) (m) at time ``t`` (s) and returns the estimate after it.

    :class:`psychic.OnlineInference`, :class:`psychic.BayesianGoalFilter` and
    :class:`psychic.goals.SettledScore` follow it.
    """

    def reset(self) -> None: ...

    def update(self, t: float, x: Any) -> Any: ...
