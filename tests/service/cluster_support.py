"""A real Dask cluster for the tests: a LocalCluster of worker processes on 127.0.0.1."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import dask


@contextmanager
def local_cluster(workers: int = 2) -> Iterator[Any]:
    """``workers`` single-threaded worker processes (with nannies) and an in-process scheduler,
    all on 127.0.0.1, no dashboard; a task whose worker dies is retried once
    (``allowed-failures`` 1, as docs/deployment.md asks of a production scheduler)."""
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, worker_dashboard_address=None,
    ) as cluster:
        yield cluster
