"""Built CasADi functions kept per process, by a key that determines them.

Building an MPC forms its CasADi functions symbolically (the operator's rollout, the step's
``prepare`` and ``check``, the trust's scorer) and looks their native code up: about 25 ms,
spent again by every episode of an experiment on the same model structure and configuration.
Each function depends only on what its key holds: the operator model's class and
``casadi_structure()`` (equal structures share one parametric function, the coefficients being
an input), the horizon and step, and the :class:`~psychic.control.config.MPCConfig`. A
CasADi function is immutable, and every user evaluates it through a buffer of its own, so a
kept function can be shared.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

__all__ = ["FunctionCache"]


class FunctionCache:
    """The last ``size`` results of ``build()``, by key (least recently used dropped first)."""

    def __init__(self, size: int = 32) -> None:
        self.size = size
        self._kept: OrderedDict[Hashable, Any] = OrderedDict()

    def get(self, key: Hashable | None, build: Callable[[], Any]) -> Any:
        """``build()``'s result for ``key``, built on the first request; a ``key`` of None, or
        one that cannot be hashed, builds every time."""
        kept = self.lookup(key)
        if kept is None:
            kept = build()
            self.store(key, kept)
        return kept

    def lookup(self, key: Hashable | None) -> Any:
        """The kept value for ``key``, or None."""
        if key is None:
            return None
        try:
            kept = self._kept.get(key)
        except TypeError:
            return None
        if kept is not None:
            self._kept.move_to_end(key)
        return kept

    def store(self, key: Hashable | None, value: Any) -> None:
        """Keep ``value`` for ``key`` (nothing for a key of None or one that cannot be hashed)."""
        if key is None:
            return
        try:
            self._kept[key] = value
        except TypeError:
            return
        if len(self._kept) > self.size:
            self._kept.popitem(last=False)

    def clear(self) -> None:
        self._kept.clear()
