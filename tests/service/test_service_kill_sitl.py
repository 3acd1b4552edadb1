"""Kill -9 of ``gcs serve`` mid-flight on the real autopilots (PX4 SIH and ArduCopter SITL
from ``GCS_SITL_DIR``, by default ``../shared/sitl``), on a SQLite file and on PostgreSQL.

Each test flies both vehicles at once, SIGKILLs the service while they stream the plan and
then checks, in this order:

1. the service's vehicle processes die with it (their parent-watch polls every 10 ms), so
   nothing streams setpoints for a dead service;
2. each autopilot, watched through our own passive pymavlink connection on its GCS port,
   ends in a holding mode and stays put (see ``SETTLE_SPEED_M_S`` and the drift limits);
3. a service restarted on the same database shows the flight ``interrupted``, reconnects
   the vehicle (which it finds holding) and returns every mission, plan, scan and map
   exactly as before the kill.

The SITLs boot once for the module. Both tests fly with ``airborne: true``: the first to
run takes off from the ground, the second takes over the vehicle the first left holding in
the air. PX4 SIH runs in real time, ArduCopter at ``--speedup 4``.

Skipped, saying why, where ``../shared/sitl`` is absent (``GCS_REQUIRE_SITL=1`` makes that a
failure) and, for the PostgreSQL test, where PostgreSQL cannot run (``GCS_REQUIRE_POSTGRES=1``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from hold_watch import HEADER, DeathClock, hold_figures, vehicle_pids, watch_autopilot
from service_helpers import AUTH, SITL_DIR, SITL_SPEEDUP, TOKEN, require_sitl, sitl_mission

from gcs.api.server import ServiceProcess, wait_until
from sitl_fixtures import real_sitl

pytestmark = pytest.mark.slow

API = "/api/v1"
SPEEDUP = SITL_SPEEDUP
FLY_ORDER = ("px4", "ardupilot")
# PX4's offboard-loss failsafe goes to Hold (the flight start sees to COM_OBL_RC_ACT);
# ArduCopter's GUIDED holds its last position target (after GUID_TIMEOUT, 3 s, for the velocity).
HOLD_MODES = {"px4": {"AUTO.LOITER"}, "ardupilot": {"GUIDED", "BRAKE"}}
HEARTBEAT_TIMEOUT_S = 3.0
VEHICLE_EXIT_S = 0.05  # the goal: its parent-watch polls every 10 ms, then it exits
VEHICLE_EXIT_SLACK_S = 0.15  # scheduling on a 2-core machine running the suite on four xdist workers
SAFETY_M = 4.0  # the mission's safety distance, the tracking watch's margin
KILL_AFTER_PLAN_S = 4.0  # plan seconds flown before the kill: at speed, mid-plan
WATCH_S = 14.0  # wall seconds watched after the kill
# Holding, not drifting. Drifting, as the failsafes can give it, is metres: PX4's default
# Position fallback without RC sank 6 m in 8.5 s (measured here before the flight start set
# Hold), a copter left on its last velocity keeps flying it. Holding, measured: ArduCopter
# GUIDED stays within 0.6 m; PX4 SIH in AUTO.LOITER brakes from ~10 m/s in about 5 s, then
# creeps back ~1 m over the next 5 s (its reported velocity wanders 0.2-0.6 m/s).
SETTLE_SPEED_M_S = 0.75  # horizontal speed under this to the end of the watch = settled
SETTLE_WITHIN_S = 9.0  # kill -> settled: failsafe (PX4 1 s, ArduCopter 0.75 s wall) + braking
MIN_WINDOW_S = 4.0  # settled for at least this long (wall; ArduCopter: 4x as long simulated)
MAX_DRIFT_H_M = 3.0  # "within a few metres" of where it settled
MAX_DRIFT_V_M = 1.0  # a sink at PX4's 0.7 m/s fails this within 1.5 s


@pytest.fixture(scope="module")
def sitls(tmp_path_factory: pytest.TempPathFactory) -> Any:
    require_sitl()
    run = tmp_path_factory.mktemp("sitl")
    with ThreadPoolExecutor(2) as pool:
        boots = {f: pool.submit(real_sitl.start, f, SITL_DIR, run / f, speedup=s)  # type: ignore[arg-type]
                 for f, s in SPEEDUP.items()}
        started: dict[str, real_sitl.SitlProcess] = {}
        try:
            for f, b in boots.items():
                started[f] = b.result()
        except BaseException:
            for s in started.values():
                s.stop()
            raise
    try:
        yield started
    finally:
        for s in started.values():
            s.stop()


def _ok(response: httpx.Response, code: int = 200) -> Any:
    assert response.status_code == code, f"{response.request.method} {response.request.url}: {response.text}"
    return response.json()


def _service(db_url: str, tmp: Path) -> ServiceProcess:
    return ServiceProcess(db_url=db_url, token=TOKEN, data_dir=tmp / "data", log_path=tmp / "service.log",
                          plan_executor="thread", env={"GCS_HEARTBEAT_TIMEOUT_S": str(HEARTBEAT_TIMEOUT_S)})


def _stored(c: httpx.Client) -> dict[str, tuple[int, bytes]]:
    """Every stored mission, its plan, plan list, scans and map as the API returns them
    (status and body bytes): the data that must survive the kill bit for bit."""
    listing = c.get(f"{API}/missions")
    out = {"/missions": (listing.status_code, listing.content)}
    for m in _ok(listing)["items"]:
        for what in ("", "/plan", "/plans", "/scans", "/map"):
            r = c.get(f"{API}/missions/{m['id']}{what}")
            assert r.status_code in (200, 409), r.text  # 409: the plan of a mission never planned
            out[f"/missions/{m['id']}{what}"] = (r.status_code, r.content)
    return out


def _setup_missions(c: httpx.Client) -> int:
    """A planned mission with three scans (so its map exists), and a second one unplanned."""
    # a safety distance a real airframe tracks within: the flight watches its tracking error
    # against it, and PX4 SIH at scenario 2's 15 m/s lags more than the thesis's 1 m (the flight
    # then ended tracking_exceeded before the kill)
    mid = _ok(c.post(f"{API}/missions", json={**sitl_mission(), "safety_distance_m": SAFETY_M}), 201)["id"]
    job = _ok(c.post(f"{API}/missions/{mid}/plan"), 202)["id"]
    assert wait_until(lambda: c.get(f"{API}/jobs/{job}").json()["status"] == "succeeded", timeout_s=60)
    for k, (pose, hits) in enumerate(((([40.0, 60.0], 0.0), []), (([80.0, 100.0], 45.0), [[60.0, 110.0]]),
                                      (([120.0, 140.0], 90.0), [[61.0, 111.0]]))):
        _ok(c.post(f"{API}/missions/{mid}/scans",
                   json={"time_s": float(k), "vehicle": {"position_m": pose[0], "heading_deg": pose[1]},
                         "detections": hits}), 201)
    second = sitl_mission()
    second["name"] = "second, never planned"
    _ok(c.post(f"{API}/missions", json=second), 201)
    return mid


def _register(c: httpx.Client, sitl: real_sitl.SitlProcess) -> int:
    vid = _ok(c.post(f"{API}/vehicles", json={"url": sitl.gcs_url, "name": sitl.flavor}), 201)["id"]
    assert wait_until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], timeout_s=20), sitl.flavor
    return int(vid)


def _fly(c: httpx.Client, mid: int, vids: dict[str, int]) -> dict[str, dict[str, int]]:
    """Fly the mission on both vehicles (taking them over in the air if they fly) and return
    once both have flown ``KILL_AFTER_PLAN_S`` of the plan. PX4 (real time, the longer
    take-off) starts first; ArduCopter (the plan in a quarter of the time) once PX4 streams
    the plan, so that both are mid-plan at the kill."""
    duration = float(_ok(c.get(f"{API}/missions/{mid}"))["mission"]["duration_s"])
    flights: dict[str, dict[str, int]] = {}

    def plan_time(flavor: str) -> float:
        flight = c.get(f"{API}/flights/{flights[flavor]['flight_id']}").json()
        assert flight["status"] in ("starting", "running"), (flavor, flight["status"], flight["message"])
        return float(flight["progress"]) * duration

    for flavor in FLY_ORDER:
        state = _ok(c.get(f"{API}/vehicles/{vids[flavor]}/state"))
        print(f"\n{flavor}: " + (f"handover in the air, {state['mode']} at {state['altitude_m']:.1f} m"
                                 if state["armed"] else "take-off from the ground"))
        body = {"mission_id": mid, "vehicle_id": vids[flavor], "time_scale": SPEEDUP[flavor],
                "set_vehicle_limits": True, "airborne": True}
        started = _ok(c.post(f"{API}/flights", json=body), 201)
        fid = started["id"]
        flights[flavor] = {"vehicle_id": vids[flavor], "flight_id": fid, "vehicle_setup": started["vehicle_setup"]}
        assert wait_until(lambda f=flavor: plan_time(f) > 0.0, timeout_s=150, interval_s=0.1), flavor
    assert wait_until(lambda: all(plan_time(f) >= KILL_AFTER_PLAN_S for f in FLY_ORDER), timeout_s=30,
                      interval_s=0.1), {f: plan_time(f) for f in FLY_ORDER}
    return flights


def _kill_and_watch(service: ServiceProcess, sitls: dict[str, real_sitl.SitlProcess],
                    log_dir: Path) -> dict[str, Any]:
    pids = vehicle_pids(service.pid)
    assert len(pids) == len(sitls), f"expected one vehicle process per vehicle, found {pids}"
    spid = service.pid
    clock = DeathClock([spid, *pids])
    service.kill()
    died = clock.join()
    assert set(died) == {spid, *pids}, f"processes still alive after the kill: {set(pids) - set(died)}"
    print(f"\nservice gone after {1000 * died.pop(spid):.1f} ms; vehicle processes after "
          + ", ".join(f"{1000 * t:.1f}" for t in died.values()) + " ms")
    with ThreadPoolExecutor(len(sitls)) as pool:
        watches = {f: pool.submit(watch_autopilot, s.gcs_port, t0=clock.t0, duration_s=WATCH_S)
                   for f, s in sitls.items()}
        seen = {f: w.result() for f, w in watches.items()}
    for f, w in seen.items():  # the raw watch, to look at when a check fails
        (log_dir / f"hold-{f}.json").write_text(json.dumps(
            {"modes": w.modes, "samples": [dataclasses.astuple(s) for s in w.samples]}))
    figures = {f: hold_figures(w, hold_modes=HOLD_MODES[f], settle_speed_m_s=SETTLE_SPEED_M_S)
               for f, w in seen.items()}
    return {"vehicle_exit_s": max(died.values()), "figures": figures}


def _check_holding(outcome: dict[str, Any], backend: str) -> None:
    print(f"\nkill -9 on {backend}: vehicle processes gone {1000 * outcome['vehicle_exit_s']:.1f} ms after SIGKILL")
    print(HEADER)
    for flavor, fig in outcome["figures"].items():
        print(fig.row(f"{flavor} / {backend}"), fig.modes)
    for flavor, fig in outcome["figures"].items():
        where = (flavor, backend, fig)
        assert fig.final_mode in HOLD_MODES[flavor] and fig.armed, where
        assert fig.hold_mode_after_s is not None, where
        assert fig.settled_after_s is not None and fig.settled_after_s <= SETTLE_WITHIN_S, where
        assert fig.window_s >= MIN_WINDOW_S, where
        assert fig.drift_h_m <= MAX_DRIFT_H_M and fig.drift_v_m <= MAX_DRIFT_V_M, where
        assert fig.altitude_m > 5.0, where  # still up there, not landing or falling
    assert outcome["vehicle_exit_s"] <= VEHICLE_EXIT_S + VEHICLE_EXIT_SLACK_S, outcome


# a falsy list until a killed service has left PX4's COM_OBL_RC_ACT at Hold (the SITLs live per module)
_LEFT_HOLD_ON_PX4: list[bool] = []


def _check_restart(c: httpx.Client, before: dict[str, Any], flights: dict[str, dict[str, int]]) -> None:
    after = _stored(c)
    assert after.keys() == before.keys()
    for path, (code, body) in before.items():
        assert after[path] == (code, body), f"GET {path} differs after the restart"
    for flavor, ids in flights.items():
        flight = _ok(c.get(f"{API}/flights/{ids['flight_id']}"))
        assert flight["status"] == "interrupted", (flavor, flight)
        # SQLite: "the service stopped during this flight"; PostgreSQL: the restarted service is a
        # new replica, which names the dead one ("replica X stopped (no heartbeat for N s) during this flight")
        message = flight["message"]
        assert message.startswith("the service stopped during this flight") or (
            message.startswith("replica ") and "stopped (no heartbeat" in message and "during this flight" in message
        ), (flavor, flight)
        setup = flight["vehicle_setup"] or {}
        assert flight["vehicle_setup"] == ids["vehicle_setup"], (flavor, flight)
        if flavor == "px4":
            # The first flight of the module sets COM_OBL_RC_ACT to Hold, and the killed service
            # never writes the old value back; so the next flight finds Hold and changes nothing.
            if _LEFT_HOLD_ON_PX4:
                assert "failsafe" not in setup, (flavor, flight)
            else:
                assert setup.get("failsafe", "").startswith("COM_OBL_RC_ACT 0 -> 5"), (flavor, flight)
            _LEFT_HOLD_ON_PX4.append(True)
        if setup:
            assert "still set on the vehicle, restore by hand: " in flight["message"], (flavor, flight)
        vid = ids["vehicle_id"]
        assert wait_until(lambda v=vid: c.get(f"{API}/vehicles/{v}").json()["connected"], timeout_s=20), flavor
        assert wait_until(lambda v=vid, f=flavor: c.get(f"{API}/vehicles/{v}/state").json()["mode"] in HOLD_MODES[f],
                          timeout_s=10), (flavor, c.get(f"{API}/vehicles/{vid}/state").json())
        vehicle = _ok(c.get(f"{API}/vehicles/{vid}"))
        assert vehicle["flight_id"] is None, vehicle


def _kill_mid_flight_then_restart(db_url: str, tmp: Path, sitls: dict[str, real_sitl.SitlProcess],
                                  backend: str) -> None:
    first = _service(db_url, tmp)
    first.start()
    try:
        with httpx.Client(base_url=first.url, headers=AUTH, timeout=60) as c:
            mid = _setup_missions(c)
            flights = _fly(c, mid, {f: _register(c, s) for f, s in sitls.items()})
            before = _stored(c)
            for flavor, ids in flights.items():
                state = _ok(c.get(f"{API}/vehicles/{ids['vehicle_id']}/state"))
                speed = math.hypot(*state["velocity_m_s"])
                assert speed > 1.0, (flavor, "not moving when killed", state)
        outcome = _kill_and_watch(first, sitls, tmp)
    finally:
        first.kill()
    _check_holding(outcome, backend)
    with _service(db_url, tmp) as second, httpx.Client(base_url=second.url, headers=AUTH, timeout=60) as c:
        _check_restart(c, before, flights)


def test_sigkill_mid_flight_on_sqlite(sitls, tmp_path):
    _kill_mid_flight_then_restart(f"sqlite:///{tmp_path / 'gcs.db'}", tmp_path, sitls, "sqlite")


def test_sigkill_mid_flight_on_postgres(sitls, postgres_server, tmp_path):
    _kill_mid_flight_then_restart(postgres_server.new_database(), tmp_path, sitls, "postgres")
