"""How the service starts its own processes: one per vehicle and one per planning lane.

A threaded server must never fork itself, and a spawned process imports the project afresh
(about a second of CPU for each vehicle registered, each vehicle process restarted and each
planning process). The service's processes are therefore forked from a *forkserver*: a clean,
single-threaded interpreter, started at the first process the service needs, that imports
:data:`PRELOAD` once; every process after it is a fork of that interpreter, ready in
milliseconds. The forkserver exits when the service does (even on SIGKILL), and so, by the
parent watch each of them keeps, do its processes.
"""

from __future__ import annotations

import multiprocessing
from multiprocessing.context import ForkServerContext

# What a vehicle process and a planning process import before their first job: the vehicle
# process's link and flight orchestration, adaptive replanning, and the planner.
PRELOAD = [
    "gcs.api.fleet.child",
    "gcs.api.flying",
    "gcs.adaptive",
    "gcs.api.planning",
    "planner.planning",
    "planner.replanning",
]

_ctx: ForkServerContext | None = None


def context() -> ForkServerContext:
    """The multiprocessing context of the service's own processes (forkserver, preloaded); the
    preload is set when it is first asked for, not at import."""
    global _ctx
    if _ctx is None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        _ctx = ctx
    return _ctx
