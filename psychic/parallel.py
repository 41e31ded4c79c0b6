"""One parallel map for batch runs (studies, experiments): joblib processes locally, Dask on a cluster.

Per-record work in this project is independent, so a batch is a map. Locally it runs on joblib's
loky processes; given a Dask scheduler address (``tcp://host:8786``) the same call runs on that
cluster through joblib's Dask backend. The function and the items are pickled to the workers, so
anything that does not pickle (an OSQP solver, a MuJoCo model) must be built inside ``fn``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from ._validation import as_int
from .exceptions import ValidationError

__all__ = ["map_records"]

T = TypeVar("T")
R = TypeVar("R")


def map_records(
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    n_jobs: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
    desc: str = "",
) -> list[R]:
    """``[fn(item) for item in items]``, in order, on parallel workers.

    Parameters
    ----------
    fn : callable
        Applied to each item; a module-level function (or a ``functools.partial`` of one) so that
        it pickles. Build solvers and simulators inside it: they do not pickle.
    items : iterable
        The records.
    n_jobs : int
        Local joblib worker processes (loky); 1 runs in this process, -1 uses every core.
        Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler (e.g. ``"tcp://127.0.0.1:8786"``) to run on instead.
    progress : bool
        Show a progress bar on stderr.
    desc : str
        The progress bar's label.

    Returns
    -------
    list
        The results, in the order of ``items``.

    Raises
    ------
    ValidationError
        Bad arguments, dask.distributed missing, or the scheduler unreachable.
    """
    from joblib import Parallel, delayed, parallel_config
    from tqdm.auto import tqdm

    if not callable(fn):
        raise ValidationError(f"fn: expected a callable, got {type(fn).__name__}")
    n_jobs = as_int("n_jobs", n_jobs)
    if n_jobs == 0:
        raise ValidationError("n_jobs: expected a positive number of workers (or -1 for every core), got 0")
    if scheduler is not None and not isinstance(scheduler, str):
        raise ValidationError(
            f"scheduler: expected a Dask scheduler address such as 'tcp://host:8786', got {scheduler!r}"
        )
    records = list(items)
    tasks = (delayed(fn)(item) for item in records)
    bar = tqdm(total=len(records), desc=desc, unit="record", disable=not progress, file=sys.stderr)
    out: list[R] = []
    try:
        if scheduler is not None:
            client = _dask_client(scheduler)
            with client, parallel_config(backend="dask", wait_for_workers_timeout=60):
                for res in Parallel(return_as="generator")(tasks):
                    out.append(res)
                    bar.update()
        else:
            for res in Parallel(n_jobs=n_jobs, return_as="generator", batch_size=1)(tasks):
                out.append(res)
                bar.update()
    finally:
        bar.close()
    return out


def _dask_client(scheduler: str) -> Any:
    try:
        from dask.distributed import Client
    except ImportError:  # pragma: no cover - dask is in the test and distributed extras
        raise ValidationError(
            "scheduler: running on a Dask cluster needs dask.distributed "
            "(pip install 'psychic-teleop[distributed]')"
        ) from None
    try:
        return Client(scheduler)
    except OSError as exc:
        raise ValidationError(
            f"scheduler: cannot reach the Dask scheduler at {scheduler!r} ({exc})"
        ) from None
