"""map_records: the batch map behind studies and experiments, locally (loky) and on Dask."""

import math

import pytest

from psychic import PsychicError
from psychic.parallel import map_records

# Work of very different sizes, so that parallel workers finish out of order.
ITEMS = [3000, 5, 2500, 10, 2000, 1, 1500, 0, 1000, 7]
EXPECTED = [math.factorial(n) % 1_000_003 for n in ITEMS]


def digest(n: int) -> int:
    return math.factorial(n) % 1_000_003


@pytest.mark.parametrize("n_jobs", [1, 2, -1])
def test_local_results_in_order(n_jobs):
    # math.factorial pickles by reference; the result is reduced here so it stays small
    out = map_records(math.factorial, ITEMS, n_jobs=n_jobs)
    assert [v % 1_000_003 for v in out] == EXPECTED
    assert map_records(math.factorial, iter([]), n_jobs=n_jobs) == []


def test_in_process_run_takes_any_callable():
    assert map_records(digest, ITEMS) == EXPECTED  # n_jobs=1 runs here: nothing is pickled
    assert map_records(lambda n: -n, range(4), progress=True, desc="negate") == [0, -1, -2, -3]


def test_dask_local_cluster_gives_the_local_results():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        out = map_records(math.factorial, ITEMS, scheduler=cluster.scheduler_address)
    assert [v % 1_000_003 for v in out] == EXPECTED


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fn": 3}, "fn: expected a callable, got int"),
        ({"n_jobs": 0}, "n_jobs: expected a positive number of workers"),
        ({"n_jobs": 1.5}, "n_jobs: expected an integer"),
        ({"scheduler": 8786}, "scheduler: expected a Dask scheduler address"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"fn": abs, **kwargs}
    with pytest.raises(PsychicError, match=match):
        map_records(args.pop("fn"), [1, 2], **args)
