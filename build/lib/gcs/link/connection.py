"""``VehicleLink``: one MAVLink connection to one vehicle (docs/architecture.md#the-link-to-a-vehicle).

A single reader thread receives bytes from the transport, decodes them with
pymavlink's codec, writes every packet to the .tlog, feeds :class:`Telemetry`,
hands messages to waiters (``expect``) and subscribers, sends the GCS heartbeat
at 1 Hz (a GCS should, and a ``udpout:`` peer only learns our address from it)
and watches the vehicle's heartbeat: no HEARTBEAT for ``heartbeat_timeout_s``
(wall clock, default 3 s) declares the link lost; the next one regains it.
Link events go to :meth:`VehicleLink.on_event` callbacks as ``"heartbeat_lost"``,
``"heartbeat_regained"``, ``"transport_error"`` and ``"statustext"`` (every
STATUSTEXT of the vehicle, "PreArm: ..." or "Arming denied: ...", reassembled
from its chunks; the latest are kept in :attr:`VehicleLink.status_texts`).
:meth:`VehicleLink.last_received_s` says when a message type last came from the
vehicle, so a caller can check that what it asked for arrives.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from gcs.link.codec import TlogWriter, make_codec
from gcs.link.errors import ConnectionLost, PreflightError
from gcs.link.flavors import Flavor
from gcs.link.signing import (
    PERSIST_PERIOD_S,
    RESTART_MARGIN_TICKS,
    SigningConfig,
    SigningCounters,
    TimestampStore,
    now_ticks,
)
from gcs.link.telemetry import Telemetry, VehicleState
from gcs.link.transport import Transport, open_transport

_log = logging.getLogger(__name__)

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_COMP_ID_MISSIONPLANNER = 190

STATUS_TEXT_KEEP = 20
EventCallback = Callable[[str, str], None]
MessageCallback = Callable[[Any], None]


class MessageWaiter:
    """Messages matching a predicate, queued from the moment it was registered."""

    def __init__(self, predicate: Callable[[Any], bool]) -> None:
        self.predicate = predicate
        self._queue: queue.Queue[Any] = queue.Queue()

    def put(self, msg: Any) -> None:
        self._queue.put(msg)

    def get(self, timeout_s: float) -> Any | None:
        """The next matching message, or None after ``timeout_s``."""
        try:
            return self._queue.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None


class VehicleLink:
    """The ground station's side of a MAVLink link; a context manager that starts and closes it."""

    def __init__(
        self,
        transport: Transport,
        *,
        system_id: int = 255,
        component_id: int = MAV_COMP_ID_MISSIONPLANNER,
        tlog_path: str | Path | None = None,
        signing_key: bytes | None = None,
        signing: SigningConfig | None = None,
        heartbeat_timeout_s: float = 3.0,
        heartbeat_rate_hz: float = 1.0,
    ) -> None:
        if heartbeat_timeout_s <= 0:
            raise ValueError(f"heartbeat_timeout_s must be > 0, got {heartbeat_timeout_s}")
        if heartbeat_rate_hz <= 0:
            raise ValueError(f"heartbeat_rate_hz must be > 0, got {heartbeat_rate_hz}")
        self.transport = transport
        self.tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        if signing is None and signing_key is not None:
            signing = SigningConfig(key=bytes(signing_key))
        self.mav = make_codec(transport, system_id=system_id, component_id=component_id, tlog=self.tlog)
        self._signing: SigningConfig | None = None
        self._stamps: TimestampStore | None = None
        self._next_persist_s = 0.0
        self._persisted_ticks = 0
        self.telemetry = Telemetry()
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._hb_period_s = 1.0 / heartbeat_rate_hz
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._waiters: list[MessageWaiter] = []
        self._subscribers: list[MessageCallback] = []
        self._event_callbacks: list[EventCallback] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lost = False
        self._transport_error: str | None = None
        self.packets_received = 0
        self.packets_sent = 0
        self._last_rx: dict[str, float] = {}
        self._texts: collections.deque[tuple[float, int, str]] = collections.deque(maxlen=STATUS_TEXT_KEEP)
        self._text_chunks: dict[int, list[str]] = {}
        if signing is not None:
            self.enable_signing(signing)

    @classmethod
    def connect(cls, url: str, **options: Any) -> VehicleLink:
        """Open ``url`` (pymavlink connection string) and start the link."""
        link = cls(open_transport(url), **options)
        link.start()
        return link

    # lifecycle -----------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._persist_timestamp()
        self.transport.close()
        if self.tlog is not None:
            self.tlog.close()

    def __enter__(self) -> VehicleLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # signing --------------------------------------------------------------------
    def enable_signing(self, config: SigningConfig) -> None:
        """Sign everything sent from now on and refuse unsigned or badly signed input
        (except ``config.allow_unsigned``); the timestamp starts past the persisted one."""
        stamps = TimestampStore(config.timestamp_path) if config.timestamp_path is not None else None
        start = stamps.start_ticks() if stamps is not None else now_ticks()
        with self._send_lock:
            self.mav.configure(config, start_ticks=start)
            self._signing = config
            self._stamps = stamps
        self._persist_timestamp()

    @property
    def signing(self) -> SigningConfig | None:
        """How this link signs (None: unsigned)."""
        return self._signing

    @property
    def signing_counters(self) -> SigningCounters:
        """What the codec refused, by reason (all zero on an unsigned link)."""
        return self.mav.counters

    @property
    def signing_timestamp(self) -> int:
        """The timestamp the next signed packet carries (10 us ticks since 2015-01-01)."""
        return int(self.mav.signing.timestamp)

    def _persist_timestamp(self) -> None:
        stamps = self._stamps
        if stamps is None:
            return
        with self._send_lock:
            stamp = int(self.mav.signing.timestamp)
        try:
            stamps.save(stamp)
        except OSError as exc:
            _log.warning("signing timestamp not saved to %s: %s", stamps.path, exc)
        self._persisted_ticks = stamp
        self._next_persist_s = time.monotonic() + PERSIST_PERIOD_S

    def _tick_signing(self) -> None:
        """Keep the signing clock at least at the wall clock; persist it every PERSIST_PERIOD_S."""
        if self._signing is None:
            return
        with self._send_lock:
            stamp = max(int(self.mav.signing.timestamp), now_ticks())
            self.mav.signing.timestamp = stamp
        # a jump (the vehicle's clock runs ahead: pymavlink follows it) is saved at once, before
        # a crash could lose more than the restart margin covers
        jumped = stamp - self._persisted_ticks > RESTART_MARGIN_TICKS // 2
        if jumped or time.monotonic() >= self._next_persist_s:
            self._persist_timestamp()

    # sending --------------------------------------------------------------------
    def send(self, msg: Any, *, tlog: bool = True) -> None:
        """Pack and send one message (thread-safe; sequence numbers and signing stay ordered).

        ``tlog=False`` keeps it out of the .tlog (SETUP_SIGNING carries the key in clear)."""
        with self._send_lock:
            self.mav.file.log = tlog
            try:
                self.mav.send(msg)
            finally:
                self.mav.file.log = True
            self.packets_sent += 1

    @property
    def target_system(self) -> int:
        sysid = self.telemetry.state.system_id
        if sysid is None:
            raise PreflightError("no vehicle heartbeat yet: target system unknown")
        return sysid

    @property
    def target_component(self) -> int:
        compid = self.telemetry.state.component_id
        if compid is None:
            raise PreflightError("no vehicle heartbeat yet: target component unknown")
        return compid

    # receiving ---------------------------------------------------------------------
    @property
    def state(self) -> VehicleState:
        return self.telemetry.state

    @property
    def flavor(self) -> Flavor:
        flavor = self.telemetry.flavor
        if flavor is None:
            raise PreflightError("no PX4 or ArduPilot heartbeat yet: flavour unknown")
        return flavor

    @property
    def heartbeat_lost(self) -> bool:
        """True from ``heartbeat_timeout_s`` without a vehicle heartbeat until the next one."""
        return self._lost

    @property
    def status_texts(self) -> list[tuple[float, int, str]]:
        """The latest vehicle STATUSTEXTs as ``(monotonic time, MAV_SEVERITY, text)``, oldest first."""
        with self._lock:
            return list(self._texts)

    def texts_since(self, since_s: float) -> list[str]:
        """The vehicle's STATUSTEXT lines received after ``since_s`` (``time.monotonic()``)."""
        return [text for t, _, text in self.status_texts if t >= since_s]

    def last_received_s(self, msg_type: str) -> float | None:
        """``time.monotonic()`` when ``msg_type`` (e.g. "ATTITUDE") last came from the vehicle."""
        with self._lock:
            return self._last_rx.get(msg_type)

    def wait_heartbeat(self, *, timeout_s: float = 10.0) -> VehicleState:
        """Block until a PX4 or ArduPilot heartbeat is heard; raises :class:`ConnectionLost`."""
        state = self.telemetry.wait_for(lambda s: s.heartbeat_time_s is not None, timeout_s=timeout_s)
        if state is None:
            raise ConnectionLost(
                f"no PX4/ArduPilot heartbeat on {self.transport.description} within {timeout_s:.1f} s"
            )
        return state

    @contextlib.contextmanager
    def expect(self, predicate: Callable[[Any], bool]) -> Iterator[MessageWaiter]:
        """Register a waiter *before* sending a request, so the reply cannot be missed."""
        waiter = MessageWaiter(predicate)
        with self._lock:
            self._waiters.append(waiter)
        try:
            yield waiter
        finally:
            with self._lock:
                self._waiters.remove(waiter)

    def subscribe(self, callback: MessageCallback) -> Callable[[], None]:
        """Call ``callback(msg)`` for every decoded message (reader thread); returns unsubscribe."""
        with self._lock:
            self._subscribers.append(callback)
        return lambda: self._remove(self._subscribers, callback)

    def on_event(self, callback: EventCallback) -> Callable[[], None]:
        """Call ``callback(event, detail)`` on link events (reader thread); returns unsubscribe."""
        with self._lock:
            self._event_callbacks.append(callback)
        return lambda: self._remove(self._event_callbacks, callback)

    def _remove(self, items: list[Any], item: Any) -> None:
        with self._lock:
            if item in items:
                items.remove(item)

    # reader thread ----------------------------------------------------------------
    def _run(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._tick_signing()
                self._send_heartbeat()
                next_hb = now + self._hb_period_s
            try:
                data = self.transport.recv_bytes(min(0.05, max(next_hb - now, 0.0)))
            except ConnectionLost as exc:
                self._on_transport_error(str(exc))
                continue
            if data:
                self._dispatch(data)
            self._check_heartbeat()

    def _send_heartbeat(self) -> None:
        msg = self.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        try:
            self.send(msg)
        except ConnectionLost as exc:
            self._on_transport_error(str(exc))

    def _on_transport_error(self, detail: str) -> None:
        if self._transport_error is None:
            self._transport_error = detail
            self._emit("transport_error", detail)
        reconnect = getattr(self.transport, "reconnect", None)
        self._stop.wait(0.5)
        if reconnect is not None and not self._stop.is_set():
            try:
                reconnect()
                self._transport_error = None
            except ConnectionLost:
                pass

    def _dispatch(self, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises bare MAVError on garbage
            self._emit("transport_error", f"undecodable bytes: {exc}")
            return
        stamp = time.time()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            self.packets_received += 1
            if self.tlog is not None:
                self.tlog.write(bytes(msg.get_msgbuf()), time_s=stamp)
            self.telemetry.handle(msg)
            state = self.telemetry.state
            if (msg.get_srcSystem(), msg.get_srcComponent()) == (state.system_id, state.component_id):
                self._note_vehicle_message(msg)
            if msg.get_type() == "HEARTBEAT" and self._lost and self.telemetry.state.system_id == msg.get_srcSystem():
                if self.telemetry.state.heartbeat_age_s() < self.heartbeat_timeout_s:
                    self._lost = False
                    self._emit("heartbeat_regained", f"mode {self.telemetry.state.mode}")
            with self._lock:
                waiters = [w for w in self._waiters if w.predicate(msg)]
                subscribers = list(self._subscribers)
            for waiter in waiters:
                waiter.put(msg)
            for callback in subscribers:
                _call_safely(callback, msg)

    def _note_vehicle_message(self, msg: Any) -> None:
        kind = msg.get_type()
        now = time.monotonic()
        with self._lock:
            self._last_rx[kind] = now
        if kind != "STATUSTEXT":
            return
        text = _statustext(msg, self._text_chunks)
        if text is None:
            return
        with self._lock:
            self._texts.append((now, int(msg.severity), text))
        self._emit("statustext", text)

    def _check_heartbeat(self) -> None:
        state = self.telemetry.state
        if self._lost or state.heartbeat_time_s is None:
            return
        age = state.heartbeat_age_s()
        if age > self.heartbeat_timeout_s:
            self._lost = True
            self._emit("heartbeat_lost", f"no heartbeat for {age:.2f} s (timeout {self.heartbeat_timeout_s:.2f} s)")

    def _emit(self, event: str, detail: str) -> None:
        with self._lock:
            callbacks = list(self._event_callbacks)
        for callback in callbacks:
            _call_safely(callback, event, detail)


def _statustext(msg: Any, chunks: dict[int, list[str]]) -> str | None:
    """The whole text of a STATUSTEXT, or None while a chunked one (``id`` > 0) is incomplete.

    MAVLink 2 splits texts over 50 characters into chunks sharing ``id`` with
    ``chunk_seq`` 0, 1, ...; the last chunk is the one shorter than 50 characters.
    """
    text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
    text = text.rstrip("\x00")
    text_id = int(getattr(msg, "id", 0) or 0)
    if text_id == 0:
        return text
    parts = chunks.setdefault(text_id, [])
    parts.append(text)
    if len(text) < 50:
        del chunks[text_id]
        return "".join(parts)
    if len(chunks) > 16:  # never grow without bound on a lost last chunk
        chunks.pop(next(iter(chunks)))
    return None


def _call_safely(callback: Callable[..., None], *args: Any) -> None:
    # A subscriber's bug must not kill the reader thread (and with it the heartbeat watchdog).
    try:
        callback(*args)
    except Exception:  # noqa: BLE001
        _log.exception("link callback %r failed", callback)
