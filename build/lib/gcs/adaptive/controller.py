"""Adaptive flight: the live map replans the plan being streamed (``gcs fly --adaptive``).

Three pieces, each small:

- :class:`SplicedPlan`: the curve the streamer plays, rewritten in flight. It
  is a list of ``(start_s, curve)`` pieces; plan time ``t`` is served by the
  last piece starting at or before ``t``. A replan appends a piece that joins
  the one before with continuous position and velocity
  (:mod:`planner.replanning.receding`), so the setpoints stay smooth across the switch.
  Readers (the streamer thread) take one snapshot of the piece tuple per call.
- :class:`ScanFile`: a scan source, a JSON-lines file another process (the
  camera's pipeline) appends to. One object per line, the service's scan body
  (:mod:`gcs.scan_body`), with ``time_s`` plan time, optional (missing: stamped on receipt).
- :class:`AdaptiveController`: a thread that, while the plan is flown, reads
  new scans, feeds them to :class:`planner.replanning.adaptive.AdaptiveSearch` and
  splices every accepted replan in.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np

from estimator.map import Scan
from gcs.flight import FlightProgress, Phase
from gcs.scan_body import ScanFormatError, scan_from_body

_log = logging.getLogger(__name__)


class SplicedPlan:
    """A plan made of pieces ``(start_s, curve)`` on one plan clock ``[0, duration_s]``."""

    def __init__(self, first: Any) -> None:
        self.duration_s = float(first.duration_s)
        self._pieces: tuple[tuple[float, Any], ...] = ((0.0, first),)

    @property
    def pieces(self) -> tuple[tuple[float, Any], ...]:
        return self._pieces

    def splice(self, start_s: float, curve: Any) -> None:
        """Fly ``curve`` from plan time ``start_s`` on (its time 0); it must end at this plan's end."""
        last_start = self._pieces[-1][0]
        if not (math.isfinite(start_s) and last_start <= start_s < self.duration_s):
            raise ValueError(f"a piece must start in [{last_start}, {self.duration_s}) s, got {start_s}")
        end = start_s + float(curve.duration_s)
        if abs(end - self.duration_s) > 1e-6:
            raise ValueError(f"a piece must end at the plan's end {self.duration_s} s, got {end} s")
        self._pieces = (*self._pieces, (float(start_s), curve))

    def _evaluate(self, name: str, t_s: np.ndarray) -> np.ndarray:
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), 0.0, self.duration_s)
        pieces = self._pieces  # one snapshot: a splice from another thread cannot tear a call
        out: np.ndarray | None = None
        for k, (start, curve) in enumerate(pieces):  # loop over pieces (few), not samples
            nxt = pieces[k + 1][0] if k + 1 < len(pieces) else np.inf
            mask = (t >= start) & (t < nxt) if k else t < nxt
            if not mask.any():
                continue
            values = np.asarray(getattr(curve, name)(t[mask] - start))
            if out is None:
                out = np.zeros((t.size, *values.shape[1:]))
            out[mask] = values
        if out is None:  # the pieces cover [0, duration_s], so only an empty t_s is left unset
            raise ValueError("t_s must hold at least one plan time, got an empty array")
        return out

    def position(self, t_s: np.ndarray) -> np.ndarray:
        return self._evaluate("position", t_s)

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        return self._evaluate("velocity", t_s)

    def acceleration(self, t_s: np.ndarray) -> np.ndarray:
        return self._evaluate("acceleration", t_s)

    def speed(self, t_s: np.ndarray) -> np.ndarray:
        return self._evaluate("speed", t_s)

    def turn_rate(self, t_s: np.ndarray) -> np.ndarray:
        return self._evaluate("turn_rate", t_s)

    def heading_psi(self, t_s: np.ndarray) -> np.ndarray:
        return self._evaluate("heading_psi", t_s)


class ScanFile:
    """New complete lines of a JSON-lines file, from where the last read ended (the file may not exist yet).

    A line that is not a JSON object is skipped and named in ``errors``.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self.lines_read = 0
        self.errors: list[str] = []

    def read_new(self) -> list[dict]:
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                chunk = fh.read()
        except FileNotFoundError:
            return []
        end = chunk.rfind(b"\n")
        if end < 0:
            return []
        self._offset += end + 1
        out = []
        for raw in chunk[: end + 1].splitlines():
            self.lines_read += 1
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
            except json.JSONDecodeError as exc:
                self.errors.append(f"{self.path} line {self.lines_read}: not JSON ({exc.msg})")
                continue
            if not isinstance(obj, dict):
                self.errors.append(f"{self.path} line {self.lines_read}: expected an object")
                continue
            out.append(obj)
        return out


class AdaptiveController:
    """Replans a :class:`SplicedPlan` from scans while the flight is in its plan phase.

    Hook :meth:`on_progress` into the flight's progress callback; :meth:`start`
    before the flight and :meth:`stop` after it. ``errors`` collects scan lines
    that were refused (the flight goes on with the plan it has).
    """

    def __init__(self, search: Any, plan: SplicedPlan, scans: ScanFile, *, poll_s: float = 0.05,
                 worker: Any | None = None) -> None:
        self.search = search
        self.worker = worker  # the replan worker process search's solver talks to: closed by stop()
        self.plan = plan
        self.scans = scans
        self.poll_s = float(poll_s)
        self.scans_used = 0
        self.errors: list[str] = []
        self._plan_time_s: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="adaptive", daemon=True)

    def on_progress(self, progress: FlightProgress) -> None:
        if progress.phase == str(Phase.PLAN):
            self._plan_time_s = float(progress.plan_time_s)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        if self.worker is not None:
            self.worker.close()

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            t = self._plan_time_s
            if t is None:
                self.scans.read_new()  # scans before the plan starts are not of this search
                continue
            try:
                self._step(t)
            except Exception as exc:  # noqa: BLE001 - a bad scan or replan must not end the flight
                self.errors.append(str(exc))
                _log.warning("adaptive step failed: %s", exc)

    def _step(self, t: float) -> None:
        batch = []
        for obj in self.scans.read_new():
            try:
                scan = scan_from_body(obj, time_s=t)
            except (ScanFormatError, ValueError) as exc:
                self.errors.append(str(exc))
                continue
            if scan.time_s < self.search.map.time_s:  # late line: it is counted at the map's clock
                scan = Scan(time_s=self.search.map.time_s, vehicle_xy_m=scan.vehicle_xy_m, psi_rad=scan.psi_rad,
                            detections_xy_m=scan.detections_xy_m)
            batch.append(scan)
        self.scans_used += len(batch)
        step_t = max(t, self.search.map.time_s)
        result = self.search.step(step_t, batch)
        if result is not None:
            self.plan.splice(result.start_s, result.trajectory)

    def summary(self) -> dict:
        """Replans (every record), the map's final peak and entropy, and the scans used (JSON-ready)."""
        peak = self.search.map.peak()
        from planner import map_entropy

        return {
            "replans": [r.to_dict() for r in self.search.records],
            "replans_accepted": sum(r.accepted for r in self.search.records),
            "scans_used": self.scans_used,
            "replanned_in": "a worker process" if self.worker is not None else "the flight's process",
            "scan_errors": [*self.scans.errors, *self.errors],
            "map_peak": {"position_m": list(peak.position_m), "probability": peak.probability},
            "map_entropy_nats": map_entropy(self.search.map.flat),
            "pieces": [{"start_s": s, "duration_s": float(c.duration_s)} for s, c in self.plan.pieces],
        }
