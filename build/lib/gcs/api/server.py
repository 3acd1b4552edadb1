"""Run ``gcs serve`` as a child process (``gcs demo``, the end-to-end tests, the benchmark).

A separate process keeps the service's setpoint streamer off the caller's GIL (the
caller may run a fake autopilot and a camera in-process). The port is chosen by
the service (``--port 0``) and read back from uvicorn's startup line.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path

_READY = re.compile(r"Uvicorn running on (https?)://127\.0\.0\.1:(\d+)")
_LAUNCH = "import sys; from gcs.cli import main; sys.argv[0] = 'gcs'; main()"


class ServiceProcess:
    """``with ServiceProcess(db_url=..., token=...) as svc: httpx.get(svc.url + "/api/v1/health")``.

    ``log_path`` receives the service's output. ``kill()`` is SIGKILL (a crash);
    ``stop()`` is SIGINT (uvicorn's graceful shutdown: flights held, jobs stopped).
    """

    def __init__(self, *, db_url: str, token: str | None, data_dir: Path, log_path: Path,
                 env: Mapping[str, str] | None = None, plan_executor: str = "process",
                 serve_args: tuple[str, ...] = ()) -> None:
        self.db_url = db_url
        self._serve_args = serve_args  # more `gcs serve` options (--ssl-certfile ...)
        self._scheme = "http"
        self.log_path = log_path
        self._env = {**os.environ, **(env or {}), "GCS_DATA_DIR": str(data_dir),
                     "GCS_PLAN_EXECUTOR": plan_executor}
        self._env.pop("GCS_API_TOKEN", None)
        if token is not None:
            self._env["GCS_API_TOKEN"] = token
        self._proc: subprocess.Popen[str] | None = None
        self._port: int | None = None
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()

    @property
    def url(self) -> str:
        if self._port is None:
            raise RuntimeError("the service is not running")
        return f"{self._scheme}://127.0.0.1:{self._port}"

    @property
    def pid(self) -> int:
        if self._proc is None:
            raise RuntimeError("the service is not running")
        return self._proc.pid

    def start(self, *, timeout_s: float = 60.0) -> None:
        cmd = [sys.executable, "-c", _LAUNCH, "serve", "--host", "127.0.0.1", "--port", "0",
               "--db", self.db_url, "--log-level", "info", *self._serve_args]
        self._proc = subprocess.Popen(cmd, env=self._env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, bufsize=1)
        self._ready.clear()
        self._reader = threading.Thread(target=self._read_output, args=(self._proc,), daemon=True)
        self._reader.start()
        if not self._ready.wait(timeout_s):
            self.kill()
            tail = self.log_path.read_text()[-2000:] if self.log_path.exists() else ""
            raise RuntimeError(f"gcs serve did not start within {timeout_s} s:\n{tail}")

    def _read_output(self, proc: subprocess.Popen[str]) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        if proc.stdout is None:
            raise RuntimeError("gcs serve was started without a stdout pipe")
        with self.log_path.open("a") as log, proc.stdout as out:  # the pipe closes with the reader
            for line in out:
                log.write(line)
                log.flush()
                match = _READY.search(line)
                if match:
                    self._scheme, self._port = match.group(1), int(match.group(2))
                    self._ready.set()
        self._ready.set()

    def kill(self) -> None:
        """SIGKILL: the service dies without any cleanup, as in a crash or power loss."""
        self._signal(signal.SIGKILL)

    def stop(self, *, timeout_s: float = 30.0) -> None:
        """Graceful stop (SIGINT), SIGKILL after ``timeout_s``."""
        self._signal(signal.SIGINT, timeout_s=timeout_s)

    def _signal(self, sig: int, *, timeout_s: float = 10.0) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10.0)
        if self._reader is not None:
            self._reader.join(timeout=5.0)
        self._port = None

    def __enter__(self) -> ServiceProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def wait_until(predicate: Callable[[], object], *, timeout_s: float, interval_s: float = 0.05) -> bool:
    """Poll ``predicate()`` until true or ``timeout_s``; True when it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return False
