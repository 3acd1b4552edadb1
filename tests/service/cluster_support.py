"""A real Dask cluster for the tests: a LocalCluster of worker processes on 127.0.0.1."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import dask


@contextmanager
def local_cluster(workers: int = 2) -> Iterator[Any]:
    """``workers`` single-threaded worker processes (with nannies) and an in-process scheduler,
    all on 127.0.0.1, the scheduler's HTTP server on a free port (with ``None`` it takes 8787, and a
    second cluster on the machine, another xdist worker's, warns "Port 8787 is already in use",
    an error under pytest's warning filter); a task whose worker dies is retried once
    (``allowed-failures`` 1, as docs/deployment.md asks of a production scheduler)."""
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address="127.0.0.1:0", worker_dashboard_address=None,
    ) as cluster:
        yield cluster


@contextmanager
def bridge_to(address: str) -> Iterator[Any]:
    """The service's kind of Dask client (:class:`gcs.cluster.DaskBridge`), on an event loop of
    its own thread, as the lifespan's loop would be; closed at the end."""
    import asyncio
    import threading

    from gcs.cluster import DaskBridge

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="bridge-loop", daemon=True)
    thread.start()
    bridge = asyncio.run_coroutine_threadsafe(DaskBridge.connect(address), loop).result(30)
    try:
        yield bridge
    finally:
        asyncio.run_coroutine_threadsafe(bridge.close(), loop).result(30)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout=10)
        loop.close()


@contextmanager
def cluster_client(cluster: Any) -> Iterator[Any]:
    """A synchronous client of ``cluster`` (to look at its workers)."""
    from distributed import Client

    with Client(cluster) as client:
        yield client
