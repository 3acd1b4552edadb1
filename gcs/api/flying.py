"""The seam between the service and ``gcs.flight.flight``: one flight in its own thread.

:class:`FlightHandle` builds a :class:`gcs.flight.flight.Flight` from the stored plan
file v1 and mission file v1, runs it on a daemon thread, forwards throttled
progress in memory, and hands a :class:`FlightResult` (status for the
``flights`` row, the report as JSON data) to ``on_done``. ``hold()``/``abort()`` are the link's own,
safe from any thread.

Outcome -> status: completed -> succeeded, held -> held, aborted -> aborted,
anything else (mode changed under us, heartbeat lost, a refused command,
preflight (no certified transit to the plan's start among them), timeout,
``tracking_exceeded``: the vehicle left the plan by more than the mission's
safety distance) -> failed, with the link's message.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gcs.adaptive import (
    Gate,
    LiveReplanner,
    ReplanWorker,
    SplicedPlan,
    live_replanner,
    measured_state,
)
from gcs.flight import FailurePolicy, Flight, FlightOptions, FlightProgress, FlightReport
from gcs.link import VehicleLimits
from planner import PlanFile, parse_mission, plan_transit

log = logging.getLogger(__name__)

_STATUS = {"completed": "succeeded", "held": "held", "aborted": "aborted"}


@dataclass(frozen=True)
class FlightResult:
    status: str
    message: str
    fraction: float
    report: dict[str, Any] | None


def report_json(report: FlightReport) -> dict[str, Any]:
    """The report as plain JSON data (numpy values converted, non-finite numbers as null)."""
    return json.loads(json.dumps(_portable(report.to_dict())))


def json_ready(value: Any) -> Any:
    """``value`` as plain JSON data (numpy values converted, non-finite numbers as null)."""
    return json.loads(json.dumps(_portable(value)))


def _portable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _portable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_portable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _portable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class FlightHandle:
    """A flight of ``plan`` (plan file v1 dict) for ``mission`` (mission file v1 dict) on ``link``.

    ``vehicle_limits`` (as the pre-flight limits check read them) lets the flight refuse, at the
    plan's start, a plan faster than the airframe's estimated drag lets its tilt limit hold
    (:class:`gcs.flight.FlightOptions`). ``team_start`` (``{"ramps_s": [in, out]}``: a member of a
    team's start barrier) waits at the start until :meth:`start_plan_at` gives the team's instant,
    and plays the plan with the team's common ramps; with ``"depart": true`` it first waits on the
    ground for its turn (:meth:`depart`) to fly to its start."""

    def __init__(
        self,
        link: Any,
        *,
        plan: dict[str, Any],
        mission: dict[str, Any],
        time_scale: float,
        policy: Literal["hold", "rtl"],
        heartbeat_timeout_s: float,
        log_dir: Path,
        on_done: Callable[[FlightResult], None],
        airborne_handover: bool = False,
        plan_offset_s: float = 0.0,
        cleanup: Callable[[], None] | None = None,
        adaptive: dict[str, Any] | None = None,
        on_replan: Callable[[dict[str, Any]], None] | None = None,
        vehicle_limits: VehicleLimits | None = None,
        team_start: dict[str, Any] | None = None,
        gate: Gate | None = None,
    ) -> None:
        parsed = parse_mission(mission)
        plan_file = PlanFile.model_validate(plan)
        trajectory: Any = plan_file.trajectory()
        # an adaptive flight streams a spliced plan that its replanner rewrites ahead of the clock
        self.replanner: LiveReplanner | None = None
        self._worker: ReplanWorker | None = None
        if adaptive is not None:
            trajectory = SplicedPlan(trajectory)
            self._worker = ReplanWorker(mission)  # starts now: ready by the end of the take-off
            try:
                self.replanner = live_replanner(parsed, plan_file, trajectory, adaptive,
                                                state=lambda: measured_state(link.state, self.flight.plane),
                                                on_record=None if on_replan is None
                                                else lambda record: on_replan(json_ready(record)),
                                                solver=self._worker.replan, gate=gate)
            except BaseException:
                self._worker.close()
                raise
        origin = parsed.frame.origin if parsed.frame is not None else None
        self._duration_s = trajectory.duration_s
        self._on_done = on_done
        self._plan_offset_s = plan_offset_s  # a resumed flight flies the plan from this plan time
        self._cleanup = cleanup  # after the flight, on its thread: e.g. restore the vehicle's limits
        self._latest: dict[str, Any] = {"phase": "starting", "plan_time_s": 0.0, "fraction": 0.0,
                                        "streaming": False, "detail": ""}
        log_dir.mkdir(parents=True, exist_ok=True)
        options = FlightOptions(
            altitude_m=parsed.flight_altitude_m, origin=origin, time_scale=time_scale,
            policy=FailurePolicy(on_heartbeat_loss=policy, on_abort=policy,
                                 heartbeat_timeout_s=heartbeat_timeout_s),
            summary_path=log_dir / "flight-summary.json", airborne_handover=airborne_handover, mission=parsed,
            transit_planner=functools.partial(plan_transit, parsed),
            # the tilt limit read before the flight: a plan the airframe's drag cannot hold is refused at its start
            vehicle_limits=vehicle_limits,
            team_start=team_start is not None,
            team_depart=team_start is not None and bool(team_start.get("depart", False)),
            plan_ramps_s=None if team_start is None or team_start.get("ramps_s") is None
            else (float(team_start["ramps_s"][0]), float(team_start["ramps_s"][1])),
        )
        self.flight = Flight(link, trajectory, options, progress=self._progress)
        self._thread = threading.Thread(target=self._run, name="flight", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def hold(self) -> None:
        self.flight.hold()

    def abort(self) -> None:
        self.flight.abort()

    def depart(self, keep_clear: list[list[float]]) -> bool:
        """A team member waiting for its turn (``team_start`` with ``"depart": true``): take off and fly to
        its start, keeping clear of ``keep_clear`` rows ``[x, y, distance]``; False when it is not waiting."""
        return self.flight.depart(keep_clear)

    def start_plan_at(self, unix_s: float) -> float | None:
        """Start the plan clock of a flight waiting at its start (``team_start``) at ``unix_s``
        (``time.time()``, the service's choice: one instant for every member); the seconds it came
        ahead of that instant (negative: late), or None when the flight is not waiting at its start."""
        return self.flight.start_plan_at(time.monotonic() + (float(unix_s) - time.time()))

    def join(self, *, timeout_s: float) -> bool:
        self._thread.join(timeout=timeout_s)
        return not self._thread.is_alive()

    def progress(self) -> dict[str, Any]:
        """The latest ``{"phase", "plan_time_s", "fraction", "streaming", "detail", "plan_clock_s",
        "time_unix_s"}``."""
        return dict(self._latest)

    def elapsed_plan_s(self) -> float:
        return float(self._latest["plan_time_s"])

    def _progress(self, p: FlightProgress) -> None:
        # Runs on the link's streamer thread: only a dict swap here, never I/O (the
        # fleet's persister thread writes progress to the database).
        fraction = min(max(p.plan_time_s / p.duration_s, 0.0), 1.0) if p.duration_s > 0 else 0.0
        fraction = max(fraction, float(self._latest["fraction"]))  # the hold phase reports t = 0
        plan_time = max(float(p.plan_time_s), float(self._latest["plan_time_s"]))
        # plan_clock_s and time_unix_s: the plan's clock and when it was read (a team's clock spread
        # compares the members' clocks carried to one instant)
        latest = {"phase": p.phase, "plan_time_s": plan_time, "fraction": fraction,
                  "streaming": p.phase == "plan", "detail": p.detail,
                  # a resumed flight's clock counts on from the plan time it resumes at (the whole plan's clock)
                  "plan_clock_s": None if p.plan_clock_s is None else round(p.plan_clock_s + self._plan_offset_s, 4),
                  "time_unix_s": round(time.time(), 4)}
        if self.replanner is not None:
            self.replanner.on_progress(p)
            latest.update(replans=self.replanner.tried, replans_accepted=self.replanner.accepted)
        self._latest = latest

    def _run(self) -> None:
        if self.replanner is not None:
            self.replanner.start()
        try:
            try:
                report = self.flight.run()
            finally:
                if self.replanner is not None:
                    self.replanner.stop()
                if self._worker is not None:
                    self._worker.close()
            data = report_json(report)
            data["plan_offset_s"] = self._plan_offset_s
            if self.replanner is not None:
                data["adaptive"] = json_ready(self.replanner.summary())
            result = FlightResult(
                status=_STATUS.get(report.outcome, "failed"),
                message=f"{report.outcome}: {report.message}",
                fraction=float(self._latest["fraction"]),
                report=data,
            )
        except Exception as exc:  # Flight.run never raises for an outcome; anything else is a bug
            log.exception("flight thread crashed")
            result = FlightResult(status="failed", message=f"internal error: {exc!r}",
                                  fraction=float(self._latest["fraction"]), report=None)
        if self._cleanup is not None:
            try:
                self._cleanup()
            except Exception as exc:  # noqa: BLE001 - a failed restore is reported, never swallowed
                log.exception("flight cleanup failed")
                result = FlightResult(status="failed", message=f"{result.message}; after the flight: {exc}",
                                      fraction=result.fraction, report=result.report)
        self._on_done(result)
