"""The operator's side of an episode, optionally one control period ahead in a second process.

Per control period the simulated operator moves its hand looking at the end-effector where
the period started, a fresh sample updates the online inference, and the operator's own
command (what direct teleoperation would apply, for the disagreement) follows from the
period's robot state and sample. None of them needs the period's command or physics, so with
``ahead=True`` a forked process computes them while the caller runs the controller and the
physics: on two cores the loop's wall time drops by their share. The values are the same bit
for bit (the same code on the same inputs, pickled exactly); the caller's ``operator`` and
``reference`` objects stay at their reset (the child steps its copies).

The two processes hand over through shared memory: the caller writes the robot state, the
time and a request number, the child answers with the pickled :class:`Ahead` and the same
number. Each side polls (spins on) the other's number: waking a sleeping process costs tens
of microseconds here, a poll well under one. Every thousand polls it yields its core (on a
loaded machine the other process may be waiting for it), and it gives up when the other has
died.
The belief is sent with its deferred fields pending (:meth:`psychic.Belief.parts`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import platform
import signal
import time
import traceback
import weakref
from typing import Any, NamedTuple

import numpy as np

from psychic import Belief
from psychic.exceptions import SimulationError

__all__ = ["Ahead", "OperatorStream", "can_run_ahead", "why_not_ahead"]

# one period's pickled answer: a few kB with a handful of goals (4 MB took 3 ms to allocate)
_BUFFER_BYTES = 1 << 20
_POLLS = 1 << 14  # polls between checks that the other process is alive
_YIELD = 1 << 10  # polls between giving the core away (a loaded machine: the other may need it)
_STOP = -1
# protocol 4: numpy rebuilds each array in C (5 calls a Python function per array); the
# caller unpickles 15 % faster on an answer with a dozen small arrays
_PROTOCOL = 4


def can_run_ahead() -> bool:
    """Whether ``ahead=True`` can work here (:func:`why_not_ahead` says why not)."""
    return not why_not_ahead()


def why_not_ahead() -> str:
    """What keeps ``ahead=True`` from working here ("" when nothing does): it needs the fork
    start method, two cores this process may run on, an x86 processor (whose stores reach the
    other core in program order, which the hand-over relies on: it has no memory barriers) and
    a process that is not daemonic (which may not start one)."""
    reasons = []
    if "fork" not in mp.get_all_start_methods():
        reasons.append(f"no fork start method (only {mp.get_all_start_methods()})")
    if (cores := _usable_cores()) < 2:
        reasons.append(f"{cores} usable core")
    if (machine := platform.machine()).lower() not in ("x86_64", "amd64", "i386", "i686"):
        reasons.append(f"machine {machine!r}, not x86")
    if mp.current_process().daemon:
        reasons.append("a daemonic process")
    return "; ".join(reasons)


def _usable_cores() -> int:
    """The cores this process may run on (its affinity; the machine's count without it): with
    one, the polling processes would take turns on it a time slice at a time."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        return os.cpu_count() or 1


class Ahead(NamedTuple):
    """One answer: the period's operator step ``op`` and ``belief`` (None: no fresh sample
    updated it), the previous request's reference command ``u_ref`` (D,) (NaN without a valid
    hand; None before the first request or without a reference controller), and the seconds
    each took."""

    op: Any
    belief: Belief | None
    u_ref: np.ndarray | None
    operator_s: float
    inference_s: float
    reference_s: float


class OperatorStream:
    """The simulated operator's steps, the online inference's beliefs and the operator's own
    commands of one episode.

    Parameters
    ----------
    operator : SimulatedOperator, reset for the episode; ``op`` its first step.
    inference : psychic.OnlineInference or None
    dt : control period (s).
    ahead : run in a forked process (:func:`can_run_ahead` must hold).
    reference : controller or None
        Gives the operator's own command: ``reference.step(state, op.sample, None, t,
        hand_t=op.sample_t)``, its ``u`` where the hand was valid.

    ``receive()`` returns the current period's :class:`Ahead`; ``request(state, t, more)``
    starts the reference command of the period (robot ``state`` ``[p, v]`` at time ``t``) and,
    with ``more``, the next period's operator step looking at ``p``; after the last period's
    request (``more=False``) one more ``receive()`` gives its reference command. ``close()``
    ends the child.
    """

    def __init__(
        self, operator: Any, op: Any, inference: Any, dt: float, ahead: bool, reference: Any = None
    ) -> None:
        self._operator, self._inference, self._dt, self._reference = operator, inference, dt, reference
        self._op, self._k = op, 0
        self._asked: tuple[np.ndarray, float, bool] | None = None
        self._got, self._answer = -1, None  # the last request received and its answer
        self._proc, self._closed = None, False
        if not ahead:
            return
        if why := why_not_ahead():
            raise SimulationError(f"overlap: not possible here ({why})")
        ctx = mp.get_context("fork")
        # request, answer, answer size, more (1) or a reference command only (0)
        self._seq = np.frombuffer(ctx.RawArray("q", 4), dtype=np.int64)
        self._seq[1] = -2  # no answer yet
        self._state = np.frombuffer(ctx.RawArray("d", 2 * len(op.hand) + 1), dtype=np.float64)
        self._buf = memoryview(ctx.RawArray("B", _BUFFER_BYTES)).cast("B")
        self._proc = ctx.Process(target=self._serve, args=(os.getpid(),), daemon=True)
        self._proc.start()
        # a stream dropped without close() must not leave its child polling a core
        self._end = weakref.finalize(self, _end_child, self._seq, self._proc)

    # ------------------------------------------------------------ the caller
    def request(self, state: np.ndarray, t: float, more: bool = True) -> None:
        """The reference command at robot ``state`` ``[p, v]`` and time ``t`` (s), and with
        ``more`` the next period: the operator steps looking at ``p``."""
        if self._got != self._k or self._closed:
            raise SimulationError("overlap: a request before the last answer was received, or after close")
        self._k += 1
        if self._proc is None:  # a copy, as the child's is: a controller may write into its input
            self._asked = (state.copy(), t, more)
            return
        self._state[:-1] = state
        self._state[-1] = t
        self._seq[3] = int(more)
        self._seq[0] = self._k  # after the data (x86 keeps stores in order)

    def receive(self) -> Ahead:
        """The answer to the last request (at the start: the first period's)."""
        if self._got == self._k:
            return self._answer
        if self._closed:
            raise SimulationError("overlap: the stream is closed")
        if self._proc is None:
            self._answer = self._compute(self._asked)
            self._got = self._k
            return self._answer
        seq, k, polls = self._seq, self._k, 0
        while seq[1] != k:
            polls += 1
            if not polls % _YIELD:
                os.sched_yield()
            if polls == _POLLS:
                polls = 0
                if not self._proc.is_alive():
                    raise SimulationError(
                        f"overlap: the operator process died (exit code {self._proc.exitcode})"
                    )
        kind, value = pickle.loads(self._buf[: int(seq[2])])
        if kind == "error":
            exc, where = value
            raise exc from _ChildTraceback(where)
        op, parts, read_only, u_ref, op_s, inf_s, ref_s = value
        belief = None
        if parts is not None:
            for name in read_only:  # (pickle makes every array writeable)
                parts[1][name].flags.writeable = False
            belief = Belief.deferred(*parts)
        self._answer = Ahead(op, belief, u_ref, op_s, inf_s, ref_s)
        self._got = k
        return self._answer

    def close(self) -> None:
        """End the child process (idempotent); the stream answers nothing new after it."""
        self._closed = True
        if self._proc is not None:
            self._proc = None
            self._end()

    def __enter__(self) -> OperatorStream:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------- both sides
    def _compute(self, asked: tuple[np.ndarray, float, bool] | None) -> Ahead:
        op, u_ref, ref_s = self._op, None, 0.0
        if asked is not None:
            state, t, more = asked
            if self._reference is not None:
                c0 = time.perf_counter()
                ref = self._reference.step(state, op.sample, None, t, hand_t=op.sample_t)
                u_ref = ref.u if ref.hand_valid else np.full(ref.u.shape, np.nan)
                ref_s = time.perf_counter() - c0
            if not more:
                return Ahead(op, None, u_ref, 0.0, 0.0, ref_s)
        c1 = time.perf_counter()
        if asked is not None:
            op = self._op = self._operator.step(self._dt, asked[0][: len(op.hand)])
        c2 = time.perf_counter()
        belief = None
        if op.fresh and self._inference is not None:
            belief = self._inference.update(op.sample_t, op.sample)
        return Ahead(op, belief, u_ref, c2 - c1, time.perf_counter() - c2, ref_s)

    # ------------------------------------------------------------- the child
    def _serve(self, parent: int) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the caller's, which ends this
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the caller's handler
        seq, k = self._seq, 0
        asked = None
        while True:
            try:
                a = self._compute(asked)
                parts, read_only = None, ()
                if a.belief is not None:
                    parts = a.belief.parts()
                    read_only = [
                        name
                        for name, v in parts[1].items()
                        if type(v) is np.ndarray and not v.flags.writeable
                    ]
                answer = ("ok", (a.op, parts, read_only, a.u_ref, a.operator_s, a.inference_s, a.reference_s))
                data = pickle.dumps(answer, protocol=_PROTOCOL)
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
                if not polls % _YIELD:
                    os.sched_yield()
                if polls == _POLLS:
                    polls = 0
                    if os.getppid() != parent:
                        return
            if seq[0] == _STOP:
                return
            k += 1
            values = self._state.copy()
            asked = (values[:-1], float(values[-1]), bool(seq[3]))


class _ChildTraceback(Exception):
    """Where an error of the operator process was raised (its traceback, as text)."""


def _pickled_error(exc: Exception) -> bytes:
    """``("error", (exc, its traceback))`` pickled, or a :class:`SimulationError` naming it
    when ``exc`` does not survive the round trip (a constructor taking other arguments)."""
    where = traceback.format_exc()
    try:
        data = pickle.dumps(("error", (exc, where)), protocol=_PROTOCOL)
        pickle.loads(data)
        return data
    except Exception:
        error = SimulationError(f"overlap: {type(exc).__name__}: {exc}")
        return pickle.dumps(("error", (error, where)), protocol=_PROTOCOL)


def _end_child(seq: np.ndarray, proc: Any) -> None:
    """Tell the child to stop, and kill it if it has not within 5 s."""
    seq[0] = _STOP
    proc.join(timeout=5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
