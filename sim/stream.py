"""The operator's side of an episode, optionally one control period ahead in a second process.

Per control period the simulated operator moves its hand looking at the end-effector where
the period started, and a fresh sample updates the online inference. Neither needs the
period's command or physics, so with ``ahead=True`` a forked process computes the next
period's operator step and belief while the caller runs the controller and the physics: on
two cores the loop's wall time drops by the operator's and the inference's share. The values
are the same bit for bit (the same code on the same inputs, pickled exactly); the caller's
``operator`` object stays at its reset (the child steps its copy).

The two processes hand over through shared memory: the caller writes the robot position and a
request number, the child answers with the pickled ``(OperatorStep, belief parts, seconds)``
and the same number. Each side polls (spins on) the other's number: waking a sleeping process
costs tens of microseconds here, a poll well under one; either side gives up when the other
has died. The belief is sent with its deferred fields pending (:meth:`psychic.Belief.parts`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import time
from typing import Any

import numpy as np

from psychic import Belief
from psychic.exceptions import SimulationError

__all__ = ["OperatorStream", "can_run_ahead"]

_BUFFER_BYTES = 1 << 22  # one period's pickled answer (a few kB with a handful of goals)
_POLLS = 1 << 14  # polls between checks that the other process is alive
_STOP = -1


def can_run_ahead() -> bool:
    """Whether ``ahead=True`` can work here: the fork start method and at least two cores."""
    return (
        "fork" in mp.get_all_start_methods()
        and (os.cpu_count() or 1) >= 2
        and not mp.current_process().daemon  # (a daemonic process may not start one)
    )


class OperatorStream:
    """The simulated operator's steps and the online inference's beliefs of one episode.

    Parameters
    ----------
    operator : SimulatedOperator, reset for the episode; ``op`` its first step.
    inference : psychic.OnlineInference or None
    dt : control period (s).
    ahead : run in a forked process (:func:`can_run_ahead` must hold).

    ``receive()`` returns ``(op, belief, operator_s, inference_s)`` for the current period
    (the belief None when no fresh sample updated it); ``request(p)`` starts the next period
    from the robot position ``p`` (m); ``close()`` ends the child.
    """

    def __init__(self, operator: Any, op: Any, inference: Any, dt: float, ahead: bool) -> None:
        self._operator, self._inference, self._dt = operator, inference, dt
        self._op, self._p, self._k = op, None, 0
        self._proc = None
        if not ahead:
            return
        if not can_run_ahead():
            raise SimulationError("overlap: needs the fork start method and two cores")
        ctx = mp.get_context("fork")
        self._seq = np.frombuffer(ctx.RawArray("q", 3), dtype=np.int64)  # request, answer, size
        self._seq[1] = -2  # no answer yet
        self._pos = np.frombuffer(ctx.RawArray("d", len(op.hand)), dtype=np.float64)
        self._buf = memoryview(ctx.RawArray("B", _BUFFER_BYTES)).cast("B")
        self._proc = ctx.Process(target=self._serve, args=(os.getpid(),), daemon=True)
        self._proc.start()

    # ------------------------------------------------------------ the caller
    def request(self, p: np.ndarray) -> None:
        """Start the next period: the operator steps looking at ``p``."""
        self._k += 1
        if self._proc is None:
            self._p = p
            return
        self._pos[:] = p
        self._seq[0] = self._k  # after the position (x86 keeps stores in order)

    def receive(self) -> tuple[Any, Belief | None, float, float]:
        """The current period's operator step, belief (None: unchanged) and their seconds."""
        if self._proc is None:
            return self._compute(self._p)
        seq, k, polls = self._seq, self._k, 0
        while seq[1] != k:
            polls += 1
            if polls == _POLLS:
                polls = 0
                if not self._proc.is_alive():
                    raise SimulationError(
                        f"overlap: the operator process died (exit code {self._proc.exitcode})"
                    )
        kind, value = pickle.loads(self._buf[: int(seq[2])])
        if kind == "error":
            raise value
        op, parts, op_s, inf_s = value
        return op, (None if parts is None else Belief.deferred(*parts)), op_s, inf_s

    def close(self) -> None:
        """End the child process (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        self._seq[0] = _STOP
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.kill()
            proc.join()

    def __enter__(self) -> OperatorStream:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------- both sides
    def _compute(self, p: np.ndarray | None) -> tuple[Any, Belief | None, float, float]:
        c0 = time.perf_counter()
        op = self._op if p is None else self._operator.step(self._dt, p)
        c1 = time.perf_counter()
        belief = None
        if op.fresh and self._inference is not None:
            belief = self._inference.update(op.sample_t, op.sample)
        self._op = op
        return op, belief, c1 - c0, time.perf_counter() - c1

    # ------------------------------------------------------------- the child
    def _serve(self, parent: int) -> None:
        seq, k = self._seq, 0
        p = None
        while True:
            try:
                op, belief, op_s, inf_s = self._compute(p)
                answer = ("ok", (op, None if belief is None else belief.parts(), op_s, inf_s))
                data = pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
            except Exception as exc:  # handed to the caller, which raises it
                data = _pickled_error(exc)
            if len(data) > _BUFFER_BYTES:
                data = _pickled_error(SimulationError(f"overlap: an answer of {len(data)} bytes"))
            self._buf[: len(data)] = data
            seq[2] = len(data)
            seq[1] = k  # after the data
            polls = 0
            while seq[0] == k:
                polls += 1
                if polls == _POLLS:
                    polls = 0
                    if os.getppid() != parent:
                        return
            if seq[0] == _STOP:
                return
            k += 1
            p = self._pos.copy()


def _pickled_error(exc: Exception) -> bytes:
    try:
        return pickle.dumps(("error", exc), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:
        return pickle.dumps(("error", SimulationError(f"overlap: {type(exc).__name__}: {exc}")))
