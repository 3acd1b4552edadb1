"""A replan worker: :func:`planner.replanning.receding.replan` in a process of its own, beside a flight.

The vehicle's process streams setpoints from a Python thread; a replan computed on another
thread of that process would hold its interpreter lock for tens of milliseconds at a time
(and, at a lower priority on a loaded machine, hold it while not even running), delaying
ticks. :class:`ReplanWorker` runs the replans in a child process instead (``python -m
gcs.adaptive.worker``, at nice +10): the calling thread only waits on a pipe.

Protocol: pickles on the child's stdin and stdout (self-delimiting). First
``("init", mission_dict)``, then per replan ``("replan", kwargs)`` answered by ``("ok",
Replan)`` or ``("error", message)``. The child exits when its stdin closes, so it never
outlives the vehicle's process.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import threading
from typing import Any, BinaryIO

from planner import Replan, ReplanError

WORKER_NICE = 10


class ReplanWorker:
    """One worker process for the replans of one flight; :meth:`replan` is called from one thread at a time."""

    def __init__(self, mission: dict[str, Any]) -> None:
        self._proc = subprocess.Popen([sys.executable, "-m", "gcs.adaptive.worker"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE)
        self._lock = threading.Lock()
        self._send(("init", mission))

    def _send(self, message: tuple) -> None:
        assert self._proc.stdin is not None
        pickle.dump(message, self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self._proc.stdin.flush()

    def replan(self, **kwargs: Any) -> Replan:
        """:func:`planner.replanning.receding.replan` without ``ctx`` (the worker's own); ReplanError when it fails."""
        with self._lock:
            try:
                self._send(("replan", kwargs))
                kind, value = pickle.load(self._proc.stdout)  # type: ignore[arg-type]
            except (OSError, ValueError, EOFError, pickle.UnpicklingError) as exc:
                raise ReplanError(f"the replan worker is gone ({type(exc).__name__}: {exc}; "
                                  f"exit code {self._proc.poll()})") from None
        if kind != "ok":
            raise ReplanError(str(value))
        return value

    def close(self, timeout_s: float = 5.0) -> None:
        """Close its stdin (it exits), kill it if it does not within ``timeout_s``."""
        try:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
            self._proc.wait(timeout=timeout_s)
        except (OSError, subprocess.TimeoutExpired):
            self._proc.kill()
            self._proc.wait(timeout=timeout_s)
        finally:
            if self._proc.stdout is not None:
                self._proc.stdout.close()


def serve(inp: BinaryIO, out: BinaryIO) -> None:
    """The worker's loop: build the mission's context once, answer replans until ``inp`` ends."""
    from planner import build_context, parse_mission, replan

    try:
        kind, mission = pickle.load(inp)
    except EOFError:
        return
    ctx = build_context(parse_mission(mission))
    while True:
        try:
            kind, kwargs = pickle.load(inp)
        except EOFError:
            return
        try:
            answer: tuple = ("ok", replan(ctx, **kwargs))
        except Exception as exc:  # noqa: BLE001 - answered: the flight records it and flies on
            answer = ("error", f"{type(exc).__name__}: {exc}")
        pickle.dump(answer, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


def main() -> None:
    # as the vehicle's process: Ctrl-C reaches the whole process group, and the flight (which
    # holds the vehicle on shutdown) decides when this worker ends, by closing its stdin
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(WORKER_NICE)
    except OSError:
        pass
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    sys.stdout = sys.stderr  # nothing printed may corrupt the answers
    serve(sys.stdin.buffer, out)


if __name__ == "__main__":
    main()
