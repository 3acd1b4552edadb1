"""The vehicle process: one per registered vehicle, started by the supervisor (a fork of the service's forkserver).

It owns the vehicle's :class:`~gcs.link.connection.VehicleLink` and everything that talks
over it: telemetry, parameter and limit reads, operator commands and the flight state
machine (:mod:`gcs.api.flying`). Nothing here touches the database or waits on HTTP, so a
busy service cannot delay a setpoint.

Messages to the parent (``events`` queue), all dicts with a ``kind``:

- ``opened`` / ``open_failed`` (with ``error``) once, after opening the link;
- ``status`` every ``STATUS_PERIOD_S``: ``state`` (telemetry) and ``flight`` (the active
  flight's id and progress, or None);
- ``reply`` to each request (``id``, ``ok``, ``value`` or ``error`` + ``message``);
- ``link_lost`` when the vehicle's heartbeat stops during a flight (``flight_id``, ``detail``);
- ``replan`` for each replan of an adaptive flight (``flight_id``, ``record``: a dict,
  :mod:`gcs.adaptive.live`);
- ``done`` when a flight ends (``flight_id``, ``result``: a :class:`~gcs.api.flying.FlightResult` as a dict).

Requests (``requests`` queue): ``{"id", "op", "args"}``, each served on its own thread so
that a long operator command never delays a hold. ``map`` (a snapshot of the mission's map
for an adaptive flight: ``flight_id``, ``version``, ``values``) is taken inline, unanswered.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import math
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from gcs.api.processes import process_gone
from gcs.link import (
    ConnectionLost,
    LinkError,
    Operator,
    ParamClient,
    ParameterError,
    VehicleLimits,
    VehicleLink,
    bound_by_drag,
    check_plan,
    offboard_loss_hold,
    raised_limits,
    read_vehicle_limits,
    simulator_drag,
)
from gcs.link import signing as link_signing
from planner import ReplanError

if TYPE_CHECKING:
    from gcs.adaptive import Gate
    from gcs.api import flying
    from gcs.link import DragFigure

log = logging.getLogger(__name__)

STATUS_PERIOD_S = 0.1
PARENT_POLL_S = 0.01  # a vehicle process outlives a killed service by at most this (plus its exit)
VEHICLE_NICE = -5  # the setpoint stream's process runs ahead of the web and the planner
LIMITS_MAX_AGE_S = 10.0  # a limits read this recent is reused by GET .../limits; a flight reads afresh


TEAM_GATE_TIMEOUT_S = 10.0  # how long a team member's replan waits for the team's answer


@dataclasses.dataclass
class _GateWait:
    """A team member's replan waiting for the team's answer."""

    apply: Callable[[], bool]
    done: threading.Event = dataclasses.field(default_factory=threading.Event)
    result: tuple[bool, str] = (False, "not answered")


class Refused(Exception):
    """A request the vehicle's state refuses: the parent answers 409 with the message."""


class Invalid(Exception):
    """A request with bad arguments: the parent answers 422 with the message."""


def main(config: dict[str, Any], requests: Any, events: Any) -> None:
    """The process entry point (picklable: the forkserver receives it pickled)."""
    # Ctrl-C reaches the whole process group: the service's shutdown stops this process,
    # after its flight has commanded a hold, instead of dying mid-flight on the signal.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_pid = os.getppid()  # the service's forkserver, before anything can take long
    logging.basicConfig(level=config.get("log_level", logging.WARNING),
                        format=f"vehicle {config['vehicle_id']}: %(levelname)s %(name)s: %(message)s")
    try:
        signing = None
        if config.get("signing_key_file"):
            signing = link_signing.SigningConfig(key=link_signing.read_key_file(config["signing_key_file"]),
                                    timestamp_path=Path(config["signing_timestamp_file"]))
        link = VehicleLink.connect(config["url"], signing=signing, tlog_path=config.get("tlog_path"),
                                   heartbeat_timeout_s=config["heartbeat_timeout_s"])
    except (OSError, ValueError, LinkError) as exc:
        message = f"{exc.strerror or exc}" if isinstance(exc, OSError) else str(exc)
        events.put({"kind": "open_failed", "error": message})
        events.close()
        events.join_thread()
        return
    _raise_priority()
    threading.Thread(target=_watch_parent, args=(parent_pid, int(config["parent_pid"])), name="parent-watch",
                     daemon=True).start()
    worker = VehicleWorker(link, config, events)
    events.put({"kind": "opened"})
    worker.serve(requests)


def _raise_priority() -> None:
    """Ahead of the service's HTTP workers and plan jobs on a loaded machine (best effort:
    a lower nice value needs CAP_SYS_NICE; without it the process keeps the service's)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, min(os.getpriority(os.PRIO_PROCESS, 0), VEHICLE_NICE))
    except (OSError, AttributeError) as exc:
        log.info("keeping the default priority: %s", exc)


def _watch_parent(parent_pid: int, service_pid: int) -> None:
    """Exit at once when the service process dies (even by SIGKILL): a vehicle process must
    never stream setpoints for a service that is gone; the autopilot's failsafe then holds.

    ``parent_pid`` is this process's parent at its start: the service's forkserver, which
    exits once the service and every process it forked are gone, and this process is then
    given a new parent. The service itself is watched too, on the same poll: gone or a
    zombie, it is dead at once."""
    while os.getppid() == parent_pid and not process_gone(service_pid):
        time.sleep(PARENT_POLL_S)
    os._exit(3)


class VehicleWorker:
    """The requests, status and flights of one vehicle, inside its process."""

    def __init__(self, link: VehicleLink, config: dict[str, Any], events: Any) -> None:
        self.link = link
        self.config = config
        self.events = events
        self._lock = threading.Lock()
        self._flight: tuple[int, flying.FlightHandle] | None = None
        # a prepared flight: what to restore when it ends, and the limits it flies with (read back)
        self._prepared: dict[str, tuple[contextlib.ExitStack, VehicleLimits]] = {}
        self._commanding = False
        self._limits: tuple[float, VehicleLimits] | None = None
        self._drag: tuple[DragFigure | None] | None = None  # the simulator's drag, asked once
        self._lost_reported: int | None = None
        self._gates: dict[int, _GateWait] = {}  # a team member's replans waiting for the team's answer
        self._gate_ids = itertools.count(1)
        self._stop = threading.Event()
        link.on_event(self._on_link_event)

    def serve(self, requests: Any) -> None:
        publisher = threading.Thread(target=self._publish, name="status", daemon=True)
        publisher.start()
        while not self._stop.is_set():
            try:
                request = requests.get(timeout=0.5)
            except queue.Empty:
                continue
            except (EOFError, OSError):  # the parent is gone
                break
            if request["op"] == "map":  # fire and forget, inline: a snapshot for the adaptive flight
                self._on_map(**request["args"])
                continue
            if request["op"] == "shutdown":
                self._shutdown()
                self._reply(request["id"], True, None)
                break
            threading.Thread(target=self._serve_one, args=(request,), name=f"req-{request['op']}",
                             daemon=True).start()
        self._stop.set()
        publisher.join(timeout=1.0)
        self.link.close()
        self.events.close()
        self.events.join_thread()

    def _shutdown(self) -> None:
        with self._lock:
            active = self._flight
        if active is not None:
            active[1].abort()
            active[1].join(timeout_s=5.0)

    # requests -----------------------------------------------------------------------
    def _serve_one(self, request: dict[str, Any]) -> None:
        handler = getattr(self, f"op_{request['op']}", None)
        try:
            if handler is None:
                raise Invalid(f"unknown vehicle request {request['op']!r}")
            value = handler(**request.get("args", {}))
        except Refused as exc:
            self._reply(request["id"], False, None, "conflict", str(exc))
        except Invalid as exc:
            self._reply(request["id"], False, None, "invalid", str(exc))
        except Exception as exc:  # noqa: BLE001 - answered, never a silent hang in the parent
            log.exception("request %s failed", request["op"])
            self._reply(request["id"], False, None, "internal", f"{type(exc).__name__}: {exc}")
        else:
            self._reply(request["id"], True, value)

    def _reply(self, rid: int, ok: bool, value: Any, error: str | None = None, message: str = "") -> None:
        # A fresh snapshot first: what the parent shows after a reply includes the request's effect.
        self._put_status()
        self.events.put({"kind": "reply", "id": rid, "ok": ok, "value": value, "error": error,
                         "message": message})

    def _require_connected(self) -> None:
        s = self.link.state
        if s.heartbeat_time_s is None or self.link.heartbeat_lost:
            raise Refused(f"vehicle {self.config['vehicle_id']} is not connected: no heartbeat from "
                          f"{self.link.transport.description}")

    def _read_limits(self) -> VehicleLimits:
        self._require_connected()
        timeout = self.config["heartbeat_timeout_s"]
        try:
            limits = read_vehicle_limits(self.link, client=ParamClient(self.link, timeout_s=0.3, retries=3),
                                         timeout_s=timeout)
        except ConnectionLost as exc:
            raise Refused(f"vehicle {self.config['vehicle_id']}: {exc}") from None
        except ParameterError as exc:
            raise Refused(f"vehicle {self.config['vehicle_id']}: reading its limits failed: {exc}") from None
        self._limits = (time.monotonic(), limits)
        return limits

    def op_limits(self) -> dict[str, Any]:
        cached = self._limits
        if cached is None or time.monotonic() - cached[0] > LIMITS_MAX_AGE_S:
            self._read_limits()
            cached = self._limits
        assert cached is not None
        stamp, limits = cached
        if self._drag is None:  # an airframe's drag does not change; a real one has no SIH_* (0.5 s asked)
            try:
                self._drag = (simulator_drag(ParamClient(self.link, timeout_s=0.5, retries=1)),)
            except (ParameterError, ConnectionLost):
                self._drag = (None,)
        figure = self._drag[0]
        block, note = bound_by_drag(limits.vehicle_block(), limits, figure)
        return {"flavor": limits.flavor, "vehicle": block, **limits.to_dict(),
                "drag_per_s": None if figure is None else figure.per_s,
                "drag_source": None if figure is None else figure.source, "drag": note,
                "age_s": round(time.monotonic() - stamp, 3)}

    def op_command(self, action: str, altitude_m: float | None, wait_landed: bool,
                   time_scale: float) -> dict[str, Any]:
        with self._lock:
            if self._flight is not None:
                raise Refused(f"vehicle {self.config['vehicle_id']} is flying flight {self._flight[0]}")
            if self._commanding:
                raise Refused(f"vehicle {self.config['vehicle_id']} is running another operator command; wait for it")
            self._commanding = True
        try:
            self._require_connected()
            operator = Operator(self.link, time_scale=time_scale,
                                connect_timeout_s=self.config["heartbeat_timeout_s"])
            result = operator.run(action, altitude_m=altitude_m, wait_landed=wait_landed)
        except ValueError as exc:
            raise Invalid(f"body: {exc}") from None
        except ConnectionLost as exc:
            raise Refused(f"vehicle {self.config['vehicle_id']}: {exc}") from None
        except LinkError as exc:
            s = status_dict(self.link)
            raise Refused(f"vehicle {self.config['vehicle_id']}: {action} failed: {type(exc).__name__}: {exc}; "
                          f"vehicle in mode {s['mode']}, {'armed' if s['armed'] else 'disarmed'}, "
                          f"altitude {s['altitude_m']} m") from None
        finally:
            with self._lock:
                self._commanding = False
        return {"status": result.to_dict(), "describe": result.describe()}

    def op_prepare(self, token: str, plan: dict[str, Any], url: str, set_vehicle_limits: bool,
                   mission: dict[str, Any] | None = None, adaptive: dict[str, Any] | None = None) -> dict[str, Any]:
        """Check ``plan`` against the vehicle's limits (read afresh); raise them when asked;
        set PX4's offboard-loss failsafe to Hold (:func:`offboard_loss_hold`). What was changed
        is restored when the flight of ``token`` ends (or is cancelled).
        An ``adaptive`` request is checked first (its settings, the map against the plan's mission)."""
        self._check_free()
        # the planner and the flight machinery load on the first flight, not when the link opens:
        # a vehicle that is only registered, watched and commanded never pays for them
        from planner import PlanFile, parse_mission

        if adaptive is not None:
            from gcs.adaptive import check_request

            try:
                check_request(PlanFile.model_validate(plan), parse_mission(mission or {}), adaptive)
            except ReplanError as exc:
                raise Invalid(f"body.adaptive: {exc}") from None
        check = check_plan(self._read_limits(), PlanFile.model_validate(plan).certificate)
        if not check.ok and not set_vehicle_limits:
            raise Refused(check.refusal(connect=url))
        stack = contextlib.ExitStack()
        changed: dict[str, Any] = {}
        if not check.ok:
            try:
                changed = stack.enter_context(raised_limits(self.link, check))
            except LinkError as exc:
                raise Refused(f"vehicle {self.config['vehicle_id']}: raising its limits failed: {exc}") from None
            finally:
                self._limits = None
        try:  # a service that dies mid-flight leaves the vehicle holding (gcs.link.failsafe)
            failsafe = stack.enter_context(offboard_loss_hold(self.link, client=ParamClient(
                self.link, timeout_s=0.3, retries=3)))
        except LinkError as exc:
            stack.close()
            raise Refused(f"vehicle {self.config['vehicle_id']}: setting its offboard-loss failsafe "
                          f"to hold failed: {exc}") from None
        try:  # the limits the flight flies with, raised ones read back: read here, not at the start
            limits = self._limits[1] if self._limits is not None else self._read_limits()
        except BaseException:
            stack.close()
            raise
        with self._lock:
            self._prepared[token] = (stack, limits)
        return {"changed": {name: [float(old), float(new)] for name, (old, new) in changed.items()},
                "failsafe": failsafe}

    def op_cancel(self, token: str) -> None:
        with self._lock:
            entry = self._prepared.pop(token, None)
        if entry is not None:
            entry[0].close()
            self._limits = None

    def op_start(self, token: str, flight_id: int, plan: dict[str, Any], mission: dict[str, Any],
                 time_scale: float, policy: Literal["hold", "rtl"], airborne_handover: bool, plan_offset_s: float,
                 log_dir: str, adaptive: dict[str, Any] | None = None,
                 team_start: dict[str, Any] | None = None) -> None:
        with self._lock:
            entry = self._prepared.pop(token, None)
        if entry is None:
            raise Refused(f"vehicle {self.config['vehicle_id']}: flight {flight_id} was not prepared on it "
                          "(or its preparation was given back); nothing started")
        # the limits op_prepare read (raised ones read back): their tilt limit lets the flight refuse
        # a plan faster than the airframe's drag allows; nothing is read over the link here
        stack, limits = entry
        try:
            self._check_free()
            from gcs.api import flying

            handle = flying.FlightHandle(
                self.link, plan=plan, mission=mission, time_scale=time_scale, policy=policy,
                heartbeat_timeout_s=self.config["heartbeat_timeout_s"], log_dir=Path(log_dir),
                on_done=lambda result: self._done(flight_id, result), airborne_handover=airborne_handover,
                plan_offset_s=plan_offset_s, cleanup=lambda: self._restore(stack), adaptive=adaptive,
                on_replan=lambda record: self.events.put({"kind": "replan", "flight_id": flight_id,
                                                          "record": record}),
                vehicle_limits=limits, team_start=team_start,
                gate=self._team_gate(flight_id) if adaptive is not None and adaptive.get("team") else None,
            )
        except ReplanError as exc:
            self._restore(stack)
            raise Invalid(f"body.adaptive: {exc}") from None
        except BaseException:
            self._restore(stack)
            raise
        with self._lock:
            self._flight = (flight_id, handle)
        handle.start()

    def _on_map(self, flight_id: int, version: int, values: Any) -> None:
        with self._lock:
            active = self._flight
        if active is None or active[0] != flight_id or active[1].replanner is None:
            return  # the flight ended meanwhile
        try:
            active[1].replanner.feed(version, values)
        except (ReplanError, TypeError, ValueError) as exc:  # logged: a bad snapshot never stops the requests
            log.warning("flight %s: map snapshot %s refused: %s", flight_id, version, exc)

    # an adaptive team member's replans: certified by the service (gcs.adaptive.team) ----------
    def _team_gate(self, flight_id: int) -> Gate:
        """The gate of a team member's replanner: the proposal goes to the service as an event, the
        answer comes back as ``team_splice`` (which splices it when certified), within
        ``TEAM_GATE_TIMEOUT_S``."""
        def gate(switch_s: float, curve: Any, apply: Callable[[], bool]) -> tuple[bool, str]:
            waiter = _GateWait(apply)
            with self._lock:
                rid = next(self._gate_ids)
                self._gates[rid] = waiter
            self.events.put({"kind": "team_splice", "flight_id": flight_id, "request_id": rid,
                             "switch_s": float(switch_s), "curve": curve})  # pickled, as the replan worker's
            if not waiter.done.wait(TEAM_GATE_TIMEOUT_S):
                with self._lock:
                    unanswered = self._gates.pop(rid, None) is not None
                if unanswered:
                    return False, f"no answer from the team within {TEAM_GATE_TIMEOUT_S:g} s"
                waiter.done.wait()  # answered meanwhile: its request is splicing it
            return waiter.result
        return gate

    def op_team_splice(self, flight_id: int, request_id: int, ok: bool, message: str) -> dict[str, Any]:
        """The team's answer to replan ``request_id``: spliced when ``ok`` and the plan clock is still
        before its switch; ``applied`` says whether it was (a late or unknown request: not)."""
        with self._lock:
            waiter = self._gates.pop(int(request_id), None)
        if waiter is None:
            return {"applied": False}
        applied = bool(ok) and waiter.apply()
        waiter.result = (applied, str(message))
        waiter.done.set()
        return {"applied": applied}

    def op_hold(self, flight_id: int) -> None:
        self._active(flight_id).hold()

    def op_abort(self, flight_id: int) -> None:
        self._active(flight_id).abort()

    def op_depart(self, flight_id: int, keep_clear: list[list[float]]) -> None:
        """A team member's turn to depart: take off and fly to its start, keeping clear of ``keep_clear``
        (rows ``[x, y, distance]``, mission frame)."""
        handle = self._active(flight_id)
        try:
            departed = handle.depart(keep_clear)
        except (TypeError, ValueError) as exc:
            raise Refused(f"flight {flight_id}: bad keep_clear: {exc}") from None
        if not departed:
            raise Refused(f"flight {flight_id} is not waiting for its turn to depart (phase {handle.progress()['phase']})")

    def op_start_plan(self, flight_id: int, at_unix_s: float) -> dict[str, Any]:
        """A team's start barrier: start the plan clock of ``flight_id``, waiting at its start, at
        ``at_unix_s`` (``time.time()``); the answer says how far ahead of the instant it came."""
        handle = self._active(flight_id)
        lead = handle.start_plan_at(float(at_unix_s))
        if lead is None:
            raise Refused(f"flight {flight_id} is not waiting at its start (phase {handle.progress()['phase']})")
        return {"lead_s": round(lead, 4)}

    def _active(self, flight_id: int) -> flying.FlightHandle:
        with self._lock:
            active = self._flight
        if active is None or active[0] != flight_id:
            raise Refused(f"flight {flight_id} is not active on vehicle {self.config['vehicle_id']}")
        return active[1]

    def _check_free(self) -> None:
        with self._lock:
            if self._flight is not None:
                raise Refused(f"vehicle {self.config['vehicle_id']} is flying flight {self._flight[0]}: "
                              "one flight per vehicle; hold or abort it first")
            if self._commanding:
                raise Refused(f"vehicle {self.config['vehicle_id']} is running an operator command; wait for it")

    def _restore(self, stack: contextlib.ExitStack) -> None:
        try:
            stack.close()  # raised_limits' exit: write back and read back every raised parameter
        finally:
            self._limits = None

    def _done(self, flight_id: int, result: flying.FlightResult) -> None:
        with self._lock:
            if self._flight is not None and self._flight[0] == flight_id:
                self._flight = None
        # The state the flight left the vehicle in first, so the parent never shows a stale mode
        # for a finished flight.
        self._put_status()
        self.events.put({"kind": "done", "flight_id": flight_id, "result": dataclasses.asdict(result)})

    # link events and status ---------------------------------------------------------
    def _on_link_event(self, kind: str, detail: str) -> None:
        if kind not in ("heartbeat_lost", "heartbeat_regained"):
            return
        self._put_status()  # the parent shows the change before anything it causes
        if kind != "heartbeat_lost":
            return
        with self._lock:
            active = self._flight
        if active is not None and self._lost_reported != active[0]:
            self._lost_reported = active[0]
            self.events.put({"kind": "link_lost", "flight_id": active[0],
                             "detail": f"link lost: {detail} from {self.link.transport.description}"})

    def _publish(self) -> None:
        while not self._stop.wait(STATUS_PERIOD_S):
            try:
                self._put_status()
            except (ValueError, OSError):  # the queue is closed: we are stopping
                return

    def _put_status(self) -> None:
        with self._lock:
            active = self._flight
        flight = None
        if active is not None:
            progress = active[1].progress()
            if self.link.heartbeat_lost:
                progress = {**progress, "phase": "link_lost", "streaming": False}
            flight = {"flight_id": active[0], **progress}
        self.events.put({"kind": "status", "state": state_dict(self.link), "flight": flight})


def state_dict(link: VehicleLink) -> dict[str, Any]:
    """Telemetry as plain data, in the mission frame: x = east, y = north."""
    s = link.state
    pos = vel = None
    if s.position_ned_m is not None:
        pos = [float(s.position_ned_m[1]), float(s.position_ned_m[0])]
    if s.velocity_ned_m_s is not None:
        vel = [float(s.velocity_ned_m_s[1]), float(s.velocity_ned_m_s[0])]
    age = s.heartbeat_age_s()
    return {
        "connected": s.heartbeat_time_s is not None and not link.heartbeat_lost,
        "flavor": s.flavor, "mode": s.mode, "armed": bool(s.armed), "position_m": pos,
        "altitude_m": None if s.altitude_m is None else float(s.altitude_m), "velocity_m_s": vel,
        "heading_deg": None if s.yaw_rad is None else math.degrees(s.yaw_rad) % 360.0,
        "lat_deg": s.lat_deg, "lon_deg": s.lon_deg, "heartbeat_age_s": None if math.isinf(age) else float(age),
        "transport": link.transport.description,
        "signing": None if link.signing is None else link.signing_counters.as_dict(),
    }


def status_dict(link: VehicleLink) -> dict[str, Any]:
    s = link.state
    return {"flavor": s.flavor or "unknown", "mode": s.mode, "armed": s.armed,
            "altitude_m": None if s.altitude_m is None else round(s.altitude_m, 2)}
