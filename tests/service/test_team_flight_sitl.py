"""A team on the real autopilots: two PX4 SIH instances and one ArduCopter SITL, each on its own
ports, fly one team plan through a real ``gcs serve`` (uvicorn on 127.0.0.1), all three on one
clock (time scale 1: PX4 SIH runs in real time, so ArduCopter does too).

Each autopilot boots at its own home, a few metres behind its vehicle's start, in one frame whose
origin the mission names; the members pass the team's start barrier (each waits at its start, one
instant starts every plan clock). An observer polls every vehicle's telemetry through the API while
the team flies; from what it saw (positions from latitude and longitude, in the mission's frame):

- the team flight completes and every member's cross-track p95 is within 1.5 m;
- the closest two vehicles came while both flew their plans is at least the separation distance
  minus the two vehicles' largest tracking errors (their flight reports);
- with the ArduCopter's link cut mid-flight (a UDP relay between it and the service drops both
  directions), that member fails naming the link, and the two PX4 complete.

Skipped, saying why, where ``../shared/sitl`` is absent (a user's clone); ``GCS_REQUIRE_SITL=1``
makes that a failure.
"""

from __future__ import annotations

import copy
import itertools
import math
import statistics
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_helpers import AUTH, SITL_DIR, TOKEN, require_sitl, until

from gcs.api.server import ServiceProcess
from gcs.cli.demo_cmd import scenario_mission
from gcs.link import LocalTangentPlane
from sitl_fixtures import real_sitl
from tests.flight.relay import UdpRelay
from tests.real_sitl import HEAVY_SITL_GROUP

# Each PX4 flies LOCAL_NED setpoints about its own home (gcs.link Flavor.setpoints_about_home): with
# GLOBAL_RELATIVE_ALT ones, PX4 v1.15 SIH held its height 0.7-4 m off the commanded height above home,
# so its at-start check never passed (this test was a strict xfail until then)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group(HEAVY_SITL_GROUP)]

API = "/api/v1"
ORIGIN = {"lat_deg": 45.0, "lon_deg": 7.0, "alt_m": 0.0}
FLAVORS = {"alpha": "px4", "bravo": "ardupilot", "charlie": "px4"}
HOME_BEHIND_M = 8.0  # each home this far west of its vehicle's start: a short flight to the start
CROSS_TRACK_P95_M = 1.5
DONE = ("completed", "failed", "aborted", "held")


def _mission() -> dict[str, Any]:
    """Scenario 2's team of three, in a geodetic frame, at speeds the SITL airframes track closely,
    planned in 15 s: the flight needs a certified team plan, not the scenario's best one (idle, this
    machine: the 60 s budget stops at 39.7 s, J 0.777, pairs >= 13.4 m apart; 15 s stops at 13.8 s, J
    0.781, >= 13.1 m; `tests/team` checks the planning)."""
    d = copy.deepcopy(scenario_mission("team/team-3-detection-2"))
    d["name"] = "team-3-sitl"
    d["frame"] = {"origin": ORIGIN}
    # at 5 m/s and 45 deg/s a turn needs 3.9 m/s^2, within both autopilots' default tilt (45 deg)
    d["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 5.0, "turn_rate_max_deg_s": 45.0}
    # the margin the certificate keeps and the flight watches: scenario 2's 1 m is below what the
    # autopilots track a plan within at every instant (measured at 7 m/s: PX4 SIH 1.15 m for over a
    # second; ArduCopter on its path, 0.23 m p95, but 3-5 m behind it in time)
    d["safety_distance_m"] = 4.0
    d["planner"]["time_budget_s"] = 15
    return d


def _homes(mission: dict[str, Any]) -> dict[str, tuple[float, float, float, float]]:
    plane = LocalTangentPlane(lat_deg=ORIGIN["lat_deg"], lon_deg=ORIGIN["lon_deg"])
    homes = {}
    for v in mission["team"]["vehicles"]:
        x, y = v["start"]["position_m"]
        lat, lon = plane.to_geodetic(np.array([[x - HOME_BEHIND_M, y]]))
        homes[v["name"]] = (float(lat[0]), float(lon[0]), ORIGIN["alt_m"], 90.0)
    return homes


class _Observer:
    """Every vehicle's position (mission frame, from the latitude and longitude in the service's
    telemetry: each autopilot's local frame starts at its own home, so its local position says
    nothing of where it is next to the others), its flight's phase and the team's plan-clock
    spread, sampled together every 0.1 s of wall time."""

    def __init__(self, client: httpx.Client, vehicles: dict[str, int]) -> None:
        self.client, self.vehicles = client, vehicles
        self.flights: dict[str, int] = {}
        self.team_flight: int | None = None
        self.samples: list[dict[str, Any]] = []
        self.spreads: list[float] = []
        self._plane = LocalTangentPlane(lat_deg=ORIGIN["lat_deg"], lon_deg=ORIGIN["lon_deg"])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="team-observer", daemon=True)

    def __enter__(self) -> _Observer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            row: dict[str, Any] = {"t": time.monotonic()}
            for name, vid in self.vehicles.items():
                try:
                    state = self.client.get(f"{API}/vehicles/{vid}/state").json()
                    fid = self.flights.get(name)
                    flight = self.client.get(f"{API}/flights/{fid}").json() if fid else {}
                except (httpx.HTTPError, ValueError):
                    continue
                xy = None
                if state.get("lat_deg") is not None and state.get("lon_deg") is not None:
                    xy = [float(v) for v in self._plane.to_mission(np.array([state["lat_deg"]]),
                                                                   np.array([state["lon_deg"]]))[0]]
                row[name] = {"xy": xy, "alt": state.get("altitude_m"),
                             "flying_plan": flight.get("status") == "running" and flight.get("progress", 0) > 0}
            self.samples.append(row)
            if self.team_flight is not None:
                try:
                    spread = self.client.get(f"{API}/team-flights/{self.team_flight}").json().get("plan_clock_spread_s")
                except (httpx.HTTPError, ValueError):
                    continue
                if spread is not None:
                    self.spreads.append(float(spread))

    def closest_in_plan_m(self) -> dict[tuple[str, str], float]:
        """The closest each pair came while both flew their plans."""
        out: dict[tuple[str, str], float] = {}
        for a, b in itertools.combinations(self.vehicles, 2):
            ds = [math.dist(s[a]["xy"], s[b]["xy"]) for s in self.samples
                  if a in s and b in s and s[a]["flying_plan"] and s[b]["flying_plan"]
                  and s[a]["xy"] is not None and s[b]["xy"] is not None]
            assert len(ds) > 50, f"too few samples with {a} and {b} both on their plans: {len(ds)}"
            out[(a, b)] = min(ds)
        return out


@pytest.fixture
def team(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """Three booted autopilots at their homes, a service, the team mission planned, the vehicles
    registered (the ArduCopter through a relay that can cut its link)."""
    require_sitl("px4", "ardupilot")
    mission = _mission()
    homes = _homes(mission)
    sitls: dict[str, real_sitl.SitlProcess] = {}
    relay: UdpRelay | None = None
    pool = ThreadPoolExecutor(3)
    try:
        with ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                            log_path=tmp_path / "service.log", plan_executor="thread") as service, \
                httpx.Client(base_url=service.url, headers=AUTH, timeout=60) as c:
            mid = c.post(f"{API}/missions", json=mission).json()["id"]
            job = c.post(f"{API}/missions/{mid}/plan").json()["id"]
            # the autopilots boot (and PX4 settles) while the team is planned
            boots = {name: pool.submit(real_sitl.start, flavor, SITL_DIR, tmp_path / name,  # type: ignore[arg-type]
                                       speedup=1.0, home=homes[name])
                     for name, flavor in FLAVORS.items()}
            until(lambda: c.get(f"{API}/jobs/{job}").json()["status"] not in ("queued", "running"), 180,
                  "the team plan job")
            sitls.update({name: boot.result() for name, boot in boots.items()})
            done = c.get(f"{API}/jobs/{job}").json()
            assert done["status"] == "succeeded", done
            plan = c.get(f"{API}/missions/{mid}/plan").json()
            assert plan["kind"] == "team" and plan["feasible"], plan["certificate"]
            relay = UdpRelay(vehicle_port=sitls["bravo"].gcs_port)
            urls = {name: relay.gcs_url if name == "bravo" else sitl.gcs_url for name, sitl in sitls.items()}
            vids = {}
            for name, url in urls.items():
                vids[name] = c.post(f"{API}/vehicles", json={"url": url, "name": name}).json()["id"]
            for name, vid in vids.items():
                until(lambda v=vid: c.get(f"{API}/vehicles/{v}").json()["connected"], 30, f"{name}'s heartbeat")
            yield {"client": c, "mission_id": mid, "plan": plan, "vehicles": vids, "relay": relay, "sitls": sitls}
    finally:
        pool.shutdown(wait=True)
        if relay is not None:
            relay.close()
        for sitl in sitls.values():
            sitl.stop()


def _fly(team: dict[str, Any], *, cut_after_fraction: float | None = None) -> tuple[dict[str, Any], _Observer]:
    c, vids = team["client"], team["vehicles"]
    body = {"mission_id": team["mission_id"], "vehicles": vids, "time_scale": 1.0, "set_vehicle_limits": True}
    started = c.post(f"{API}/team-flights", json=body)
    assert started.status_code == 201, started.text
    tid = started.json()["id"]
    with _Observer(c, vids) as observer:
        observer.team_flight = tid
        # PX4 SIH refuses to arm for 20-30 s after its boot, then take-off, the way to each start, the gate
        until(lambda: c.get(f"{API}/team-flights/{tid}").json()["start_gate"].startswith("opened"), 240,
              "the team's start gate")
        members = c.get(f"{API}/team-flights/{tid}").json()["members"]
        observer.flights.update({m["name"]: m["flight_id"] for m in members})
        if cut_after_fraction is not None:
            fid = observer.flights["bravo"]
            until(lambda: c.get(f"{API}/flights/{fid}").json()["progress"] > cut_after_fraction, 120,
                  "bravo well into its plan")
            team["relay"].cut()
        until(lambda: c.get(f"{API}/team-flights/{tid}").json()["status"] in DONE, 180, "the team flight's end")
    return c.get(f"{API}/team-flights/{tid}").json(), observer


def _why(c: httpx.Client, result: dict[str, Any]) -> str:
    """The team flight's message and each member flight's, for a failure's report."""
    lines = [f"team flight {result['id']} {result['status']}: {result['message']}"]
    for m in result["members"]:
        for fid in m["flights"]:
            f = c.get(f"{API}/flights/{fid}").json()
            lines.append(f"  {m['name']} flight {fid} {f['status']}: {f['message']}")
    return "\n".join(lines)


def _report(c: httpx.Client, flight_id: int) -> dict[str, Any]:
    """The flight with its report: a member whose link was lost is failed at once, and its vehicle
    process writes the report when the flight gives the link up (30 s) or the link returns."""
    until(lambda: c.get(f"{API}/flights/{flight_id}").json()["report"] is not None, 60,
          f"flight {flight_id}'s report")
    return c.get(f"{API}/flights/{flight_id}").json()


def test_a_team_of_two_px4_and_one_ardupilot_flies_apart_and_on_its_paths(team) -> None:
    c = team["client"]
    result, observer = _fly(team)
    assert result["status"] == "completed", _why(c, result)
    separation = team["plan"]["certificate"]["separation_m"]
    errors, p95 = {}, {}
    for m in result["members"]:
        flight = _report(c, m["flight_id"])
        assert flight["status"] == "succeeded", flight["message"]
        errors[m["name"]] = flight["report"]["tracking"]["max_m"]
        p95[m["name"]] = flight["report"]["tracking"]["path_p95_m"]
    closest = observer.closest_in_plan_m()
    print(f"\nteam SITL flight: separation {separation:g} m, closest pairs "
          + ", ".join(f"{a}-{b} {d:.1f} m" for (a, b), d in closest.items())
          + "; tracking max " + ", ".join(f"{n} {e:.2f} m" for n, e in errors.items())
          + "; cross-track p95 " + ", ".join(f"{n} {p:.2f} m" for n, p in p95.items())
          + (f"; plan clock spread {statistics.median(observer.spreads):.3f} s median, "
             f"{max(observer.spreads):.3f} s max in {len(observer.spreads)} readings" if observer.spreads else ""))
    assert max(p95.values()) <= CROSS_TRACK_P95_M, p95
    for (a, b), d in closest.items():
        assert d >= separation - errors[a] - errors[b], (a, b, d, errors)


def test_the_ardupilots_link_cut_mid_flight_fails_it_and_the_two_px4_complete(team) -> None:
    c = team["client"]
    result, _ = _fly(team, cut_after_fraction=0.3)
    by_name = {m["name"]: m for m in result["members"]}
    assert result["status"] == "failed" and "bravo" in result["message"], _why(c, result)
    assert "bravo" in result["link_lost"], result
    lost = _report(c, by_name["bravo"]["flight_id"])
    assert lost["status"] == "failed" and "link" in lost["message"], lost["message"]
    done = {name: _report(c, by_name[name]["flight_id"]) for name in ("alpha", "charlie")}
    print(f"\nteam SITL flight, bravo's link cut: team {result['status']}; bravo: {lost['message']}; "
          + "; ".join(f"{n} {f['status']} (cross-track p95 {f['report']['tracking']['path_p95_m']:.2f} m)"
                      for n, f in done.items()))
    for name, flight in done.items():
        assert flight["status"] == "succeeded" and flight["report"]["outcome"] == "completed", (name, flight["message"])
