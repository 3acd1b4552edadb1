"""How the service starts its own processes: one per vehicle and one per planning lane.

A threaded server must never fork itself, and a spawned process imports the project afresh
(about a second of CPU for each vehicle registered, each vehicle process restarted and each
planning process). The service's processes are therefore forked from a *forkserver*: a clean,
single-threaded interpreter, started at the first process the service needs, that imports
:data:`PRELOAD` once; every process after it is a fork of that interpreter, ready in
milliseconds. Each of its processes watches the service's own pid (:func:`process_gone`) and
exits when the service does, even on SIGKILL; the forkserver exits after them (every process it
forked holds the write end of the pipe it watches, so it outlives the service while one runs).
"""

from __future__ import annotations

import multiprocessing
import os
from multiprocessing.context import ForkServerContext
from pathlib import Path

# What a vehicle process and a planning process import before their first job: the vehicle
# process's link and flight orchestration, adaptive replanning, and the planner with the parts of
# scipy it imports on first use (its solver, the patterns' correlation, the windowed fit's solve).
PRELOAD = [
    "gcs.api.fleet.child",
    "gcs.api.flying",
    "gcs.adaptive",
    "gcs.api.planning",
    "planner.planning",
    "planner.replanning",
    "scipy.ndimage",
    "scipy.optimize",
    "scipy.sparse.linalg",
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


def process_gone(pid: int) -> bool:
    """True when ``pid`` no longer runs: no such process, or a zombie waiting to be reaped."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    except OSError:  # no /proc here: ask the kernel whether the pid exists
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")
