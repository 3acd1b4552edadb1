"""`FakeAutopilot`: a scripted PX4 / ArduCopter that speaks MAVLink 2 on 127.0.0.1.

One background thread runs everything (docs/architecture.md#the-fake-autopilot): it
polls the socket, pushes messages through the fault gates, dispatches them to
the vehicle, integrates the physics at `SIM_DT_S` of simulated time
(`time_scale` simulated seconds per wall second) and sends telemetry on a
wall-clock schedule (HEARTBEAT at 1 Hz wall time whatever the time_scale, so
link-loss timing stays meaningful). Nothing is sent until a peer has been
heard (udpin) or has connected (tcpin), as a real telemetry port behaves.

The MAVLink seam is pymavlink's generated `MAVLink(file, srcSystem,
srcComponent)`: outgoing messages are packed into a capture file that feeds
the outbound fault gate; incoming bytes go to `parse_buffer`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes, telemetry
from sitl_fixtures.commands import Command, execute
from sitl_fixtures.dynamics import Limits
from sitl_fixtures.errors import ConfigError, NotRunningError, SitlError
from sitl_fixtures.faults import Faults, LinkGate
from sitl_fixtures.geo import FlatEarth
from sitl_fixtures.link_handlers import Dispatcher
from sitl_fixtures.mission import MissionItem, MissionServer
from sitl_fixtures.params import STREAM_RATE_PARAMS, Params
from sitl_fixtures.profiles import PROFILES, profile_for
from sitl_fixtures.signing import VehicleSigning
from sitl_fixtures.streams import StreamSchedule, group_param
from sitl_fixtures.transport import Transport, open_transport, parse_listen
from sitl_fixtures.vehicle import Vehicle

SIM_DT_S = 0.02  # 50 Hz of simulated time
LOOP_PERIOD_S = 0.005  # wall time between loop iterations at most
# Catching up after the loop ran late (a busy machine), as ArduPilot's SITL does
# (SIM_Aircraft.cpp, sync_frame_time: its sleep debt goes no lower than -0.1 s of wall time,
# and the firmware, its MAVLink included, runs between the frames it catches up): the time
# owed is at most CATCH_UP_WALL_S of wall time at the speed-up, the rest is lost, and one loop
# steps at most STEP_WALL_S of it, so setpoints are read and telemetry sent while it catches
# up: a long delay stepped at once would fly the vehicle seconds on stale setpoints.
CATCH_UP_WALL_S = 0.1
STEP_WALL_S = 0.02
STATUSTEXT_CHARS = 50


@dataclass(frozen=True)
class VehicleTruth:
    """A snapshot of the simulated truth (simulated time; NED metres about home).

    `mode_since_s` is the simulated time of the last mode change;
    `last_setpoint_time_s` that of the last SET_POSITION_TARGET_* (None: none yet).
    """

    time_s: float
    position_ned_m: NDArray[np.float64]
    velocity_ned_m_s: NDArray[np.float64]
    yaw_rad: float
    armed: bool
    mode: str
    landed: bool
    mission_items: list[MissionItem]
    last_setpoint_time_s: float | None
    mission_current: int = 0
    mode_since_s: float = 0.0
    flavor: str = modes.PX4
    rejected_signatures: int = 0
    signing_enabled: bool = False
    signing_timestamp: int = 0
    signing_setups: int = 0
    gcs_connections: int = 0
    ready: bool = True
    prearm_ok: bool = True


class _Capture:
    """The file pymavlink writes packed messages to; hands each one to the outbound gate."""

    def __init__(self, sink: Callable[[bytes], None]) -> None:
        self._sink = sink

    def write(self, data: bytes) -> None:
        self._sink(bytes(data))


class FakeAutopilot:
    """A fake quadcopter autopilot on a loopback socket; see the module docstring.

    `ready_after_s` (simulated seconds; None: the flavour's measured value, PX4
    35 s, ArduCopter 44 s) is how long after boot the estimator settles: until
    then arming is refused (and ArduCopter refuses GUIDED), as on the real
    autopilots. Tests pass a short value. `params` sets parameters before the
    vehicle starts, e.g. ``{"COM_OF_LOSS_T": 2.0}``; `max_speed_m_s` and
    `max_accel_m_s2` are the airframe's caps, the flavour's speed parameters
    bound it further. `drag_per_s` is the airframe's linear horizontal drag k
    (1/s, as PX4's SIH: SIH_KDV / SIH_MASS = 1): the body loses k v of the
    acceleration its tilt gives, so the attitude reported is the thrust's, not the
    motion's (0: none, the default).
    """

    def __init__(
        self,
        *,
        flavor: str = modes.PX4,
        listen: str = "udpin:127.0.0.1:0",
        home_lat_deg: float = 45.0,
        home_lon_deg: float = 7.0,
        home_alt_m: float = 0.0,
        time_scale: float = 1.0,
        max_speed_m_s: float = 17.0,
        max_accel_m_s2: float = 6.0,
        drag_per_s: float = 0.0,
        seed: int = 0,
        system_id: int = 1,
        component_id: int = 1,
        signing_key: bytes | None = None,
        signing_store: str | Path | None = None,
        usb: bool = False,
        peer: tuple[str, int] | None = None,
        ready_after_s: float | None = None,
        params: Mapping[str, float] | None = None,
    ) -> None:
        if flavor not in PROFILES:
            raise ConfigError(f"flavor must be one of {tuple(PROFILES)}, got {flavor!r}")
        parse_listen(listen)
        _check_positive("time_scale", time_scale)
        _check_positive("max_speed_m_s", max_speed_m_s)
        _check_positive("max_accel_m_s2", max_accel_m_s2)
        if not (math.isfinite(drag_per_s) and 0.0 <= drag_per_s <= 5.0):
            raise ConfigError(f"drag_per_s must be within [0, 5] 1/s, got {drag_per_s!r}")
        if not (-90.0 <= home_lat_deg <= 90.0 and -180.0 <= home_lon_deg <= 180.0):
            raise ConfigError(
                f"home must be lat in [-90, 90], lon in [-180, 180], got ({home_lat_deg}, {home_lon_deg})"
            )
        if not math.isfinite(home_alt_m):
            raise ConfigError(f"home_alt_m must be finite, got {home_alt_m!r}")
        for name, value in (("system_id", system_id), ("component_id", component_id)):
            if not 1 <= int(value) <= 255:
                raise ConfigError(f"{name} must be in 1..255, got {value!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise ConfigError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        profile = profile_for(flavor)
        if profile.signing is None and (signing_key is not None or signing_store is not None):
            raise ConfigError(f"{flavor} (v1.15) has no MAVLink signing: use flavor='px4-signing' "
                              "(PX4 after v1.15) or 'ardupilot' for a signed fake")
        if ready_after_s is None:
            ready_after_s = profile.default_ready_after_s
        if not (isinstance(ready_after_s, int | float) and math.isfinite(ready_after_s)
                and ready_after_s >= 0):
            raise ConfigError(f"ready_after_s must be a finite number >= 0, got {ready_after_s!r}")
        self.flavor = profile.flavor
        self.listen = listen
        self.time_scale = float(time_scale)
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self.signing_key = signing_key
        self.signing = None if profile.signing is None else VehicleSigning(
            profile.signing, store=None if signing_store is None else Path(signing_store),
            usb=usb, key=signing_key)
        self._faults = Faults()
        self._peer = peer
        self._rng = np.random.default_rng(seed)
        self._origin = FlatEarth(home_lat_deg, home_lon_deg, home_alt_m)
        self._limits = Limits(max_speed_m_s=max_speed_m_s, max_accel_m_s2=max_accel_m_s2, drag_per_s=float(drag_per_s))
        self.profile = profile
        self.params = Params(self.flavor, system_id=self.system_id)
        if self.params.index_of("SIH_KDV") is not None:  # PX4 SIH: the drag is a parameter of the airframe
            self.params.set_by_name("SIH_KDV", float(drag_per_s) * self.params.get("SIH_MASS"))
        for param_name, param_value in (params or {}).items():
            self.params.set_by_name(param_name, param_value)
        self._vehicle = Vehicle(profile=profile, origin=self._origin, limits=self._limits,
                                params=self.params, faults=self._faults,
                                ready_after_s=float(ready_after_s))
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._transport: Transport | None = None
        self._link_down_until = 0.0
        self._stalled_until = 0.0
        self._stall_telemetry = True
        self._inbound: LinkGate[mavlink.MAVLink_message] = LinkGate(self._faults, self._rng)
        self._outbound: LinkGate[bytes] = LinkGate(self._faults, self._rng)
        self._tx = self._new_mavlink(_Capture(self._queue_out))
        self._rx = self._new_mavlink(None)
        self._connections = 0
        self._crash: BaseException | None = None
        self._gcs_heard_s: float | None = None
        self._gcs_lost = False
        self.rejected_signatures = 0
        self._builders = telemetry.builders(self._vehicle, system_id=self.system_id,
                                            drop_rate=self._drop_rate)
        self._schedule = StreamSchedule(
            defaults_s=profile.default_streams_s,
            streamable=set(self._builders) - telemetry.ON_REQUEST_ONLY,
            group_rate_hz=self._group_rate_hz if profile.stream_groups else None,
        )
        self._statustext_id = 0
        # ArduCopter reads its MAVn_* stream rates at boot; a PARAM_SET later does not start a
        # stream (measured), a REQUEST_DATA_STREAM does (and writes the parameter).
        self._stream_rates_hz: dict[str, float] = {}
        self._mission = MissionServer(
            capacity=profile.mission_capacity, send=self._send,
            on_new_mission=self._vehicle.set_mission,
            home_item=self._home_item if profile.first_mission_seq > 0 else None,
        )
        self._dispatch = Dispatcher(self)

    # ------------------------------------------------------------ public API
    def start(self) -> FakeAutopilot:
        """Bind the socket and start the vehicle thread; returns once bound."""
        if self._thread is not None:
            return self
        self._transport = open_transport(self.listen, peer=self._peer)
        self._stream_rates_hz = {name: self.params.get(name) for name in STREAM_RATE_PARAMS
                                 if self.params.has(name)}
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"fake-{self.flavor}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the socket (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self.signing is not None:
            self.signing.close()
        self._raise_crash()

    def _raise_crash(self) -> None:
        if self._crash is not None:
            raise SitlError(f"the fake autopilot loop crashed: {self._crash!r}") from self._crash

    def __enter__(self) -> FakeAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def faults(self) -> Faults:
        """The scripted faults; edit its fields, or assign a whole new `Faults`."""
        return self._faults

    @faults.setter
    def faults(self, faults: Faults) -> None:
        if not isinstance(faults, Faults):
            raise ConfigError(f"faults must be a Faults instance, got {type(faults).__name__}")
        with self._lock:
            self._faults = faults
            self._vehicle.faults = faults
            self._inbound = LinkGate(faults, self._rng)
            self._outbound = LinkGate(faults, self._rng)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); useful with port 0."""
        if self._transport is None:
            raise NotRunningError("the fake autopilot is not started; call start() first")
        return self._transport.address

    @property
    def state(self) -> VehicleTruth:
        """A consistent snapshot of the simulated truth (SitlError if the loop crashed)."""
        self._raise_crash()
        with self._lock:
            v = self._vehicle
            return VehicleTruth(
                time_s=v.time_s,
                position_ned_m=v.body.position_ned_m.copy(),
                velocity_ned_m_s=v.body.velocity_ned_m_s.copy(),
                yaw_rad=v.body.yaw_rad,
                armed=v.armed,
                mode=v.mode,
                landed=v.landed,
                mission_items=list(v.mission),
                last_setpoint_time_s=v.last_setpoint_time_s,
                mission_current=v.mission_current,
                mode_since_s=v.mode_since_s,
                flavor=self.flavor,
                rejected_signatures=self.rejected_signatures,
                signing_enabled=self.signing is not None and self.signing.enabled,
                signing_timestamp=0 if self.signing is None else self.signing.timestamp,
                signing_setups=0 if self.signing is None else self.signing.setups,
                gcs_connections=self._connections,
                ready=v.ready,
                prearm_ok=v.prearm_ok,
            )

    def drop_link(self, duration_s: float) -> None:
        """Silence the link both ways for `duration_s` wall seconds, then come back."""
        _check_positive("duration_s", duration_s)
        with self._lock:
            self._link_down_until = time.monotonic() + float(duration_s)

    def stall(self, duration_s: float, *, telemetry: bool = True) -> None:
        """Scripted fault: the simulator stalls for `duration_s` wall seconds, as a SITL on a
        loaded machine falls behind its speed-up. Its physics and its clock (`time_boot_ms`)
        pause, then go on from where they stopped (the time is lost, not caught up); the
        HEARTBEAT keeps its wall-clock rate and commands are still answered. With `telemetry`
        the other streams keep their rates too (frozen values and stamps); without it only
        the HEARTBEAT is sent until the stall ends."""
        _check_positive("duration_s", duration_s)
        with self._lock:
            self._stalled_until = time.monotonic() + float(duration_s)
            self._stall_telemetry = bool(telemetry)

    @property
    def stalled(self) -> bool:
        """True while a scripted `stall` lasts."""
        return time.monotonic() < self._stalled_until

    def leave_offboard(self) -> None:
        """Scripted fault: PX4 drops to HOLD, ArduPilot to LOITER, announced in STATUSTEXT."""
        with self._lock:
            self._vehicle.leave_setpoint_mode()
            self._flush_events()

    def wait_for(self, predicate: Callable[[VehicleTruth], bool], timeout_s: float) -> bool:
        """Poll `predicate(state)` every 10 ms until true (True) or `timeout_s` wall seconds (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self.state):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    # ------------------------------------------------------- used by handlers
    @property
    def vehicle(self) -> Vehicle:
        """The simulated vehicle (the loop thread holds the lock while handlers run)."""
        return self._vehicle

    @property
    def origin(self) -> FlatEarth:
        """The home tangent plane."""
        return self._origin

    @property
    def mission_server(self) -> MissionServer:
        return self._mission

    def run_command(self, cmd: Command) -> tuple[int, list[mavlink.MAVLink_message]]:
        """Execute one command against the vehicle."""
        return execute(self._vehicle, cmd, schedule=self._schedule, builders=self._builders)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Queue `msg` for the peer (through the outbound fault gate)."""
        self._send(msg)

    def _group_rate_hz(self, msg_id: int) -> float:
        name = group_param(msg_id)
        return 0.0 if name is None else self._stream_rates_hz.get(name, 0.0)

    def set_stream_rate(self, param: str, rate_hz: float) -> None:
        """REQUEST_DATA_STREAM: the group's rate now, and its rate parameter."""
        self._stream_rates_hz[param] = float(rate_hz)
        self.params.set_by_name(param, rate_hz)

    def _home_item(self) -> MissionItem:
        """ArduPilot's mission slot 0 reads back as the vehicle's home (AP_Mission)."""
        o = self._origin
        return MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                           0.0, 0.0, 0.0, 0.0, int(round(o.lat0_deg * 1e7)),
                           int(round(o.lon0_deg * 1e7)), float(o.alt0_m))

    def gcs_heard(self) -> None:
        """A GCS HEARTBEAT arrived (after the fault gates): the data link is alive."""
        self._gcs_heard_s = time.monotonic()
        self._gcs_lost = False

    def _check_gcs_link(self, now_s: float) -> None:
        # Data-link failsafe on wall time, like the heartbeats it watches.
        timeout = self._vehicle.gcs_loss_timeout_s()
        heard = self._gcs_heard_s
        if timeout is None or heard is None or self._gcs_lost or now_s - heard <= timeout:
            return
        self._gcs_lost = True
        self._vehicle.gcs_lost()
        self._flush_events()

    # --------------------------------------------------------------- the loop
    def _new_mavlink(self, file: object) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(file, self.system_id, self.component_id)
        mav.robust_parsing = True
        if self.signing is not None:
            self.signing.attach(mav)  # one signing state for both directions, as on the real ones
        return mav

    def setup_signing(self, msg: mavlink.MAVLink_message) -> None:
        """SETUP_SIGNING: ignored by an autopilot without signing (PX4 v1.15), as the real one does."""
        if self.signing is None:
            return
        refusal = self.signing.setup(msg, armed=self._vehicle.armed)
        if refusal is not None:
            self._send_text(mavlink.MAV_SEVERITY_WARNING, refusal)

    def _link_ok(self, now_s: float) -> bool:
        return bool(self._faults.link_up) and now_s >= self._link_down_until

    def _queue_out(self, data: bytes) -> None:
        now = time.monotonic()
        self._outbound.admit(data, now_s=now, link_ok=self._link_ok(now))

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if self._transport is None or not self._transport.has_peer:
            return
        self._tx.send(msg)

    def _drop_rate(self) -> float:
        total = self._inbound.dropped + self._inbound.passed
        return 0.0 if total == 0 else 100.0 * self._inbound.dropped / total

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # a fake bug: keep it for stop() / state to raise
            self._crash = exc

    def _loop(self) -> None:
        wall_last = time.monotonic()
        sim_debt_s = 0.0
        max_steps = max(1, math.ceil(STEP_WALL_S * self.time_scale / SIM_DT_S))
        debt_max_s = max(CATCH_UP_WALL_S * self.time_scale, SIM_DT_S)
        had_peer = False
        while not self._stop.is_set():
            transport = self._transport
            if transport is None:
                return
            chunks = transport.poll(LOOP_PERIOD_S)
            now = time.monotonic()
            with self._lock:
                self._receive(transport, chunks, now)
                stalled = now < self._stalled_until
                if not stalled:  # a stalled simulator loses the time: it never catches up
                    sim_debt_s += (now - wall_last) * self.time_scale
                wall_last = now
                steps = min(int(sim_debt_s / SIM_DT_S), max_steps)
                for _ in range(steps):
                    self._vehicle.advance(SIM_DT_S)
                    self._flush_events()
                sim_debt_s = min(sim_debt_s - steps * SIM_DT_S, debt_max_s)
                self._mission.tick(now_s=now)
                if self.signing is not None:
                    self.signing.tick(sim_time_s=self._vehicle.time_s)
                self._check_gcs_link(now)
                if transport.has_peer:
                    if not had_peer:  # a (new) GCS: start every stream now
                        self._schedule.restart()
                    for msg_id in self._schedule.due(now):
                        if stalled and not self._stall_telemetry and msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                            continue
                        self._send(self._builders[msg_id]())
                had_peer = transport.has_peer
                flush_s = time.monotonic()  # replies queued during this iteration go out now
                for data in self._outbound.due(now_s=flush_s, link_ok=self._link_ok(flush_s)):
                    transport.send(data)

    def _receive(self, transport: Transport,
                 chunks: list[tuple[bytes, tuple[str, int] | None]], now: float) -> None:
        if transport.connection_count != self._connections:
            self._connections = transport.connection_count
            if self.listen.startswith("tcpin"):
                self._rx = self._new_mavlink(None)  # a new client: a fresh byte stream
        for chunk, sender in chunks:
            good = False
            for msg in self._rx.parse_buffer(chunk) or []:
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    if "signature" in str(getattr(msg, "reason", "")).lower():
                        self.rejected_signatures += 1
                    continue
                if kind.startswith("UNKNOWN_"):
                    continue  # pymavlink skips the CRC check of unknown ids: no evidence of a GCS
                good = True
                self._inbound.admit(msg, now_s=now, link_ok=self._link_ok(now))
            if good and self._link_ok(now):
                transport.adopt_peer(sender)
                self._connections = transport.connection_count
        for msg in self._inbound.due(now_s=now, link_ok=self._link_ok(now)):
            self._dispatch.handle(msg, now_s=now)
            self._flush_events()

    def _flush_events(self) -> None:
        vehicle = self._vehicle
        events, vehicle.outbox = vehicle.outbox, []
        for event in events:
            if event.kind == "text":
                self._send_text(event.severity, event.text)
            elif event.kind == "home":
                self._send(telemetry.home_position(vehicle))
            elif event.kind == "reached":
                self._send(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif event.kind == "current" and self.profile.pushes_mission_current:
                self._send(telemetry.mission_current(vehicle))


    def _send_text(self, severity: int, text: str) -> None:
        """STATUSTEXT: PX4 splits a long text into 50-character chunks sharing an id
        (measured: "Arming denied: Resolve system health failures firs" + "t");
        ArduPilot cuts it at 50."""
        data = text.encode("utf-8", errors="replace")
        if len(data) <= STATUSTEXT_CHARS or not self.profile.statustext_chunks:
            self._send(mavlink.MAVLink_statustext_message(severity, data[:STATUSTEXT_CHARS]))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        for seq, start in enumerate(range(0, len(data), STATUSTEXT_CHARS)):
            self._send(mavlink.MAVLink_statustext_message(
                severity, data[start:start + STATUSTEXT_CHARS], self._statustext_id, seq))


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
