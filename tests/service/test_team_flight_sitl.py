"""A team on the real autopilots: two PX4 SIH instances and one ArduCopter SITL, each on its own
ports, fly one team plan through a real ``gcs serve`` (uvicorn on 127.0.0.1), all three on one
clock (time scale 1: PX4 SIH runs in real time, so ArduCopter does too).

Each autopilot boots at its own home, a few metres behind its vehicle's start, in one frame whose
origin the mission names. An observer polls every vehicle's telemetry through the API while the
team flies; from what it saw:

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

# A known defect (#19), kept visible: with a mission origin the setpoints are GLOBAL_INT, and the two
# PX4 SIH hover 0.7-1.2 m off the commanded height above home on the start point (ArduCopter does
# not), so their at-start check never passes and the flights end "go to the start point not done
# after 120 s". Strict: when the frames agree the tests pass, and this mark must go.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("service-team-sitl"),
              pytest.mark.xfail(strict=True, reason="#19: PX4 SIH off its GLOBAL_INT height at the start point")]

API = "/api/v1"
ORIGIN = {"lat_deg": 45.0, "lon_deg": 7.0, "alt_m": 0.0}
FLAVORS = {"alpha": "px4", "bravo": "ardupilot", "charlie": "px4"}
HOME_BEHIND_M = 8.0  # each home this far west of its vehicle's start: a short flight to the start
CROSS_TRACK_P95_M = 1.5
DONE = ("completed", "failed", "aborted", "held")


def _mission() -> dict[str, Any]:
    """Scenario 2's team of three, in a geodetic frame, at speeds the SITL airframes track closely,
    planned as the scenario says (60 s budget)."""
    d = copy.deepcopy(scenario_mission("team/team-3-detection-2"))
    d["name"] = "team-3-sitl"
    d["frame"] = {"origin": ORIGIN}
    # at 5 m/s and 45 deg/s a turn needs 3.9 m/s^2, within both autopilots' default tilt (45 deg)
    d["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 5.0, "turn_rate_max_deg_s": 45.0}
    # the margin the certificate keeps and the flight watches: scenario 2's 1 m is below what the
    # autopilots track a plan within at every instant (measured at 7 m/s: PX4 SIH 1.15 m for over a
    # second; ArduCopter on its path, 0.23 m p95, but 3-5 m behind it in time)
    d["safety_distance_m"] = 4.0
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
    """Every vehicle's position (mission frame, from the service's telemetry) and its flight's
    phase, sampled together every 0.1 s of wall time."""

    def __init__(self, client: httpx.Client, vehicles: dict[str, int]) -> None:
        self.client, self.vehicles = client, vehicles
        self.flights: dict[str, int] = {}
        self.samples: list[dict[str, Any]] = []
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
                row[name] = {"xy": state.get("position_m"), "alt": state.get("altitude_m"),
                             "flying_plan": flight.get("status") == "running" and flight.get("progress", 0) > 0}
            self.samples.append(row)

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
    flight = c.get(f"{API}/flights/{flight_id}").json()
    assert flight["report"] is not None, flight
    return flight


def test_a_team_of_two_px4_and_one_ardupilot_flies_apart_and_on_its_paths(team) -> None:
    c = team["client"]
    result, observer = _fly(team)
    assert result["status"] == "completed", _why(c, result)
    separation = team["plan"]["certificate"]["separation_m"]
    errors = {}
    for m in result["members"]:
        flight = _report(c, m["flight_id"])
        tracking = flight["report"]["tracking"]
        assert flight["status"] == "succeeded", flight["message"]
        assert tracking["path_p95_m"] <= CROSS_TRACK_P95_M, (m["name"], tracking)
        errors[m["name"]] = tracking["max_m"]
    closest = observer.closest_in_plan_m()
    print(f"\nteam SITL flight: separation {separation:g} m, closest pairs "
          + ", ".join(f"{a}-{b} {d:.1f} m" for (a, b), d in closest.items())
          + "; tracking max " + ", ".join(f"{n} {e:.2f} m" for n, e in errors.items())
          + f"; plan clock spread {result.get('plan_clock_spread_s')}")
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
    for name in ("alpha", "charlie"):
        flight = _report(c, by_name[name]["flight_id"])
        assert flight["status"] == "succeeded" and flight["report"]["outcome"] == "completed", (name, flight["message"])
