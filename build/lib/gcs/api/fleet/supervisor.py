"""The parent's side of one vehicle process: start it, talk to it, restart it when it dies.

:class:`VehicleProcess` starts :func:`gcs.api.fleet.child.main` in a process of the service's
forkserver (:mod:`gcs.api.processes`)
with a fresh pair of queues for each incarnation. A reader thread takes the child's
messages: the status snapshot is cached here (HTTP reads it, never waits on the vehicle),
replies complete the matching :meth:`request`, and flight messages go to the ``on_message``
callback. When the process exits (a crash, ``kill -9``) the reader calls ``on_exit`` with
a description of the exit, fails the pending requests, and starts the process again.
"""

from __future__ import annotations

import itertools
import logging
import queue
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs.api import processes
from gcs.api.errors import Conflict, InvalidInput, Unavailable
from gcs.api.fleet import child

log = logging.getLogger(__name__)

OPEN_TIMEOUT_S = 20.0  # spawning a Python process and opening its link (a TCP connect waits 5 s)
STATUS_STALE_S = 1.0  # a snapshot older than this means the process is not answering
RESTART_DELAY_S = 0.5

_ctx = processes.context()  # never fork a threaded server: fork the preloaded forkserver


def describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name} (exit code {code})"
        except ValueError:
            return f"killed by signal {-code} (exit code {code})"
    return f"exited with code {code}"


class _Pending:
    def __init__(self) -> None:
        self.done = threading.Event()
        self.reply: dict[str, Any] | None = None


class VehicleProcess:
    """One vehicle's process; thread-safe."""

    def __init__(self, config: dict[str, Any], *, on_message: Callable[[int, dict[str, Any]], None],
                 on_exit: Callable[[int, str], None]) -> None:
        self.vehicle_id = int(config["vehicle_id"])
        self.url = str(config["url"])
        self._config = config
        self._on_message = on_message
        self._on_exit = on_exit
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._pending: dict[int, _Pending] = {}
        self._status: dict[str, Any] | None = None
        self._status_at = 0.0
        self._closing = False
        self._proc: Any = None
        self._requests: Any = None
        self.restarts = 0
        self.last_exit: str | None = None

    # lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Start the process and wait until its link is open; ValueError with the reason otherwise."""
        opened = self._spawn()
        if opened is not None:
            raise ValueError(opened)

    def _spawn(self) -> str | None:
        requests, events = _ctx.Queue(), _ctx.Queue()
        config = dict(self._config)
        if self.restarts and config.get("tlog_path"):  # keep the log of the process that died
            path = Path(config["tlog_path"])
            config["tlog_path"] = str(path.with_name(f"{path.stem}-restart-{self.restarts}{path.suffix}"))
        proc = _ctx.Process(target=child.main, args=(config, requests, events),
                            name=f"gcs-vehicle-{self.vehicle_id}", daemon=True)
        proc.start()
        deadline = time.monotonic() + OPEN_TIMEOUT_S
        first: dict[str, Any] | None = None
        while time.monotonic() < deadline and proc.is_alive():
            try:
                first = events.get(timeout=0.1)
                break
            except queue.Empty:
                continue
        if first is None or first["kind"] != "opened":
            reason = first["error"] if first is not None and first["kind"] == "open_failed" else (
                f"the vehicle process did not open its link within {OPEN_TIMEOUT_S:.0f} s "
                f"({describe_exit(proc.exitcode)})")
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)
            return reason
        with self._lock:
            self._proc, self._requests = proc, requests
        threading.Thread(target=self._read, args=(proc, events), name=f"vehicle-{self.vehicle_id}-reader",
                         daemon=True).start()
        return None

    def close(self, *, timeout_s: float = 8.0) -> None:
        """Ask the process to stop (its flight aborts under its policy), then wait for it."""
        with self._lock:
            self._closing = True
            proc = self._proc
        if proc is None:
            return
        if proc.is_alive():
            try:
                self.request("shutdown", timeout_s=timeout_s)
            except (Unavailable, Conflict, InvalidInput):
                pass
            proc.join(timeout=timeout_s)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=2.0)

    @property
    def pid(self) -> int | None:
        with self._lock:
            return None if self._proc is None else self._proc.pid

    @property
    def alive(self) -> bool:
        with self._lock:
            return self._proc is not None and self._proc.is_alive()

    # talking to it ------------------------------------------------------------------
    def status(self) -> dict[str, Any] | None:
        """The latest snapshot (``state``, ``flight``) with ``age_s``; None before the first, after an exit."""
        with self._lock:
            if self._status is None:
                return None
            return {**self._status, "age_s": time.monotonic() - self._status_at}

    def state(self) -> dict[str, Any] | None:
        """The cached telemetry, ``connected`` false when the snapshot is stale."""
        snap = self.status()
        if snap is None:
            return None
        state = dict(snap["state"])
        if snap["age_s"] > STATUS_STALE_S:
            state["connected"] = False
        if state.get("heartbeat_age_s") is not None:
            state["heartbeat_age_s"] = state["heartbeat_age_s"] + snap["age_s"]
        return state

    def notify(self, op: str, **args: Any) -> bool:
        """Send ``op`` without waiting (no reply comes); False when the process is not running."""
        with self._lock:
            requests = self._requests
            if requests is None or self._proc is None or not self._proc.is_alive():
                return False
        try:
            requests.put({"id": None, "op": op, "args": args})
        except (ValueError, OSError):  # closed meanwhile
            return False
        return True

    def request(self, op: str, *, timeout_s: float, **args: Any) -> Any:
        """Send ``op`` and wait for its reply: its value, or Conflict/InvalidInput/Unavailable."""
        pending = _Pending()
        with self._lock:
            rid = next(self._ids)
            requests = self._requests
            if requests is None or self._proc is None or not self._proc.is_alive():
                raise Unavailable(f"vehicle {self.vehicle_id}: its process is not running "
                                  f"({self.last_exit or 'not started'}); it is being restarted")
            self._pending[rid] = pending
        try:
            requests.put({"id": rid, "op": op, "args": args})
            if not pending.done.wait(timeout_s):
                raise Unavailable(f"vehicle {self.vehicle_id}: no answer to {op!r} within {timeout_s:.0f} s")
        finally:
            with self._lock:
                self._pending.pop(rid, None)
        reply = pending.reply
        if reply is None or reply.get("error") == "exited":
            raise Unavailable(f"vehicle {self.vehicle_id}: its process {self.last_exit} during {op!r}")
        if reply["ok"]:
            return reply["value"]
        if reply["error"] == "conflict":
            raise Conflict(reply["message"])
        if reply["error"] == "invalid":
            raise InvalidInput(reply["message"])
        raise Unavailable(f"vehicle {self.vehicle_id}: {op} failed: {reply['message']}")

    # the reader -------------------------------------------------------------------
    def _read(self, proc: Any, events: Any) -> None:
        while True:
            try:
                msg = events.get(timeout=0.2)
            except queue.Empty:
                if proc.is_alive():
                    continue
                break
            except (EOFError, OSError, ValueError):
                break
            self._dispatch(msg)
        proc.join(timeout=2.0)
        self._exited(proc)

    def _dispatch(self, msg: dict[str, Any]) -> None:
        kind = msg.get("kind")
        if kind == "status":
            with self._lock:
                self._status, self._status_at = msg, time.monotonic()
            self._on_message(self.vehicle_id, msg)
        elif kind == "reply":
            with self._lock:
                pending = self._pending.get(msg["id"])
            if pending is not None:
                pending.reply = msg
                pending.done.set()
        else:
            self._on_message(self.vehicle_id, msg)

    def _exited(self, proc: Any) -> None:
        how = describe_exit(proc.exitcode)
        with self._lock:
            self.last_exit = how
            self._status = None
            self._proc = self._requests = None
            pending = list(self._pending.values())
            closing = self._closing
        for p in pending:
            p.reply = {"error": "exited"}
            p.done.set()
        if closing:
            return
        log.warning("vehicle %s: its process %s; restarting it", self.vehicle_id, how)
        self._on_exit(self.vehicle_id, how)
        while True:
            time.sleep(RESTART_DELAY_S)
            with self._lock:
                if self._closing:
                    return
            self.restarts += 1
            failed = self._spawn()
            if failed is None:
                return
            log.warning("vehicle %s: restarting its process failed: %s; retrying", self.vehicle_id, failed)
            time.sleep(2.0)
