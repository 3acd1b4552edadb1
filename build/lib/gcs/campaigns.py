"""Where a campaign's tasks run: this process, a local process pool, or a Dask cluster.

Each function here builds a :class:`planner` campaign ``Mapper`` (``fn``, a list of
argument tuples -> ``(index, result)`` as each task finishes). The tasks are the same
plain functions everywhere (``planner.evaluation.campaign``), seeded per task from the
spec alone, so a campaign's result does not depend on which mapper ran it.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gcs.cluster import DaskBridge

Mapper = Callable[[Callable[..., Any], Sequence[tuple[Any, ...]]], Iterator[tuple[int, Any]]]
TASK_RETRIES = 1  # a campaign task is pure: rerunning it after a worker died gives the same counts
_POLL_S = 0.05


def _pin_blas() -> None:
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"


class ProcessMapper:
    """``workers`` local processes (spawned once, BLAS pinned to one thread each), used as a
    context manager; ``stop()`` (polled) abandons the remaining tasks."""

    def __init__(self, workers: int, *, stop: Callable[[], bool] | None = None) -> None:
        import multiprocessing

        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_pin_blas)
        self._stop = stop

    def __call__(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        pending = {self._pool.submit(fn, *args): i for i, args in enumerate(calls)}
        try:
            while pending:
                if self._stop is not None and self._stop():
                    raise CampaignStopped("the campaign was stopped")
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield pending.pop(fut), fut.result()
        finally:
            for fut in pending:
                fut.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> ProcessMapper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CampaignStopped(RuntimeError):
    """A campaign stopped on request (cancel, or the service shutting down)."""


def _shared(calls: Sequence[tuple[Any, ...]]) -> list[Any]:
    """The container arguments that several calls pass as the same object (a cell's mission and
    plan): sent to the cluster once each, not with every task."""
    seen: dict[int, Any] = {}
    counts: dict[int, int] = {}
    for args in calls:
        for arg in args:
            if isinstance(arg, dict | list):
                seen[id(arg)] = arg
                counts[id(arg)] = counts.get(id(arg), 0) + 1
    return [seen[k] for k, n in counts.items() if n > 1]


def _substituted(calls: Sequence[tuple[Any, ...]], futures: dict[int, Any]) -> list[tuple[Any, ...]]:
    return [tuple(futures.get(id(a), a) if isinstance(a, dict | list) else a for a in args) for args in calls]


def dask_client_mapper(client: Any) -> Mapper:
    """A synchronous ``distributed.Client`` (the CLI): every task submitted at once, collected as they end."""
    def mapper(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        shared = _shared(calls)
        scattered = client.scatter(shared, hash=False) if shared else []
        sent = _substituted(calls, {id(obj): fut for obj, fut in zip(shared, scattered, strict=True)})
        futures = [client.submit(fn, *args, key=f"gcs-campaign-{fn.__name__}-{tag}-{i}", pure=False,
                                 retries=TASK_RETRIES) for i, args in enumerate(sent)]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                yield index[fut.key], fut.result()
        finally:
            client.cancel(futures + list(scattered))
    return mapper


def bridge_mapper(bridge: DaskBridge, *, stop: Callable[[], bool] | None = None) -> Mapper:
    """The service's one asynchronous client, used from a campaign's thread."""
    def mapper(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        tag = uuid.uuid4().hex[:8]

        shared = _shared(calls)

        async def submit() -> tuple[list[Any], list[Any]]:
            scattered = list(await bridge.client.scatter(shared, hash=False)) if shared else []
            sent = _substituted(calls, {id(obj): fut for obj, fut in zip(shared, scattered, strict=True)})
            return [bridge.client.submit(fn, *args, key=f"gcs-campaign-{fn.__name__}-{tag}-{i}", pure=False,
                                         retries=TASK_RETRIES) for i, args in enumerate(sent)], scattered

        futures, scattered = bridge.call(submit)
        pending = dict(enumerate(futures))
        try:
            while pending:
                if stop is not None and stop():
                    raise CampaignStopped("the campaign was stopped")
                ready = [i for i, f in pending.items() if f.done()]
                if not ready:
                    time.sleep(_POLL_S)
                    continue
                for i in ready:
                    fut = pending.pop(i)

                    async def result(f: Any = fut) -> Any:
                        return await f

                    yield i, bridge.call(result)
        finally:
            async def cancel() -> None:
                await bridge.client.cancel(futures + scattered)

            try:
                bridge.call(cancel, timeout_s=10.0)
            except Exception:  # noqa: BLE001 - the cluster may be gone: nothing left to cancel
                pass
    return mapper


def run_on_cluster(address: str, fn: Callable[[Mapper], Any]) -> Any:
    """``fn(mapper)`` with a synchronous client of the scheduler at ``address`` (closed after)."""
    from distributed import Client

    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise RuntimeError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc
    try:
        return fn(dask_client_mapper(client))
    finally:
        client.close()
