"""Team flights through a real ``gcs serve`` (uvicorn on 127.0.0.1, a real SQLite file): a mission
with a team is planned by a plan job into a team plan (every vehicle's plan and the separation
certificate), flown by one request on fake PX4 and ArduPilot vehicles (real MAVLink over UDP on
127.0.0.1), each in its own vehicle process, through the start barrier (each waits at its start,
one instant starts every plan clock: the spread is measured and bounded); refusals start nothing;
hold, resume (through the barrier again), abort and RTL act on one member or on all; one vehicle's link cut mid-flight fails that member only (its vehicle
holds when the link returns) while the others complete; every vehicle's scans feed the one map."""

from __future__ import annotations

import json
import math
import statistics
import threading
import time
from typing import Any

import httpx
import numpy as np
import pytest
from service_helpers import ok, served, until
from websockets.sync.client import connect

from gcs.cli.demo_cmd import scenario_mission
from gcs.link import TimeWarp
from planner import PlanFile

API = "/api/v1"
TIME_SCALE = 4.0
HEARTBEAT_TIMEOUT_S = 3.0  # the default; the fakes send a heartbeat a second, from this (busy) process
HOLD = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}
RTL = {"px4": "AUTO.RTL", "ardupilot": "RTL"}
DONE = ("succeeded", "held", "failed", "aborted", "interrupted")
# the start barrier's plan clocks (plan seconds; docs/api.md#team-flights): one instant starts them all, so
# they are apart by how far the vehicles' own clocks are (measured: 0.01-0.21 plan s at most, 3-50 ms of
# wall time; after a team's resume 0.12, the plan times the members were held at); the median within
# 0.25 s of wall time, any one reading (a loaded machine's late read of a vehicle's clock) within 0.5 s
CLOCK_SPREAD_S = 0.25 * TIME_SCALE
CLOCK_SPREAD_MAX_S = 0.5 * TIME_SCALE


def team_mission(size: int) -> dict[str, Any]:
    """Scenario 2's team on a coarse grid, ``size`` vehicles, one degree-4 curve each, at speeds and turn
    rates the fakes track (at most 7.9 m/s^2 in a turn). The budget is the service's cap, which these
    plans do not reach (each vehicle's plan ends on convergence: 3.5 s of CPU for two, 14 s for three),
    so a loaded machine plans the same team; a wall-clock budget cut short once left a team of two
    uncertified under a full `make test`."""
    d = scenario_mission("team/team-3-detection-2")
    d["name"] = f"team-{size}-service"
    d["team"]["vehicles"] = d["team"]["vehicles"][:size]
    # limits the fakes fly: the scenario's airframe (17 m/s, 150 deg/s) gets split-area lawnmowers whose
    # 180 deg turns ask 43 m/s^2, which no fake (nor real) quadcopter tracks: the flight fails tracking_exceeded
    d["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 10.0, "turn_rate_max_deg_s": 45.0}
    d["planner"] = {"degree": 4, "elevation_degree": 40, "grid_points": 21, "time_samples": 31,
                    "initial_guess": "straight", "time_budget_s": 60.0}
    return d



@pytest.fixture
def server(tmp_path):
    with served(tmp_path, GCS_HEARTBEAT_TIMEOUT_S=str(HEARTBEAT_TIMEOUT_S)) as client:
        yield client


def _fake(make_fake, flavor: str, seed: int):
    params = {"MPC_XY_VEL_MAX": 17.0, "COM_OF_LOSS_T": 1.0 * TIME_SCALE} if flavor == "px4" \
        else {"WPNAV_SPEED": 1700.0}
    return make_fake(flavor=flavor, time_scale=TIME_SCALE, seed=seed, ready_after_s=1.0, params=params)


def _register(c: httpx.Client, fake, name: str) -> int:
    url = f"udpout:127.0.0.1:{fake.address[1]}"
    vid = ok(c.post(f"{API}/vehicles", json={"url": url, "name": name}), 201)["id"]
    until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], 10, f"heartbeat from {name}")
    return vid


def _planned(c: httpx.Client, mission: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    mid = ok(c.post(f"{API}/missions", json=mission), 201)["id"]
    job = ok(c.post(f"{API}/missions/{mid}/plan"), 202)
    until(lambda: c.get(f"{API}/jobs/{job['id']}").json()["status"] not in ("queued", "running"), 180, "team plan job")
    job = ok(c.get(f"{API}/jobs/{job['id']}"))
    return mid, job


def _team(c: httpx.Client, tid: int) -> dict[str, Any]:
    return ok(c.get(f"{API}/team-flights/{tid}"))


def _gate_opened(c: httpx.Client, tid: int, size: int, *, flights: int = 1) -> dict[str, Any]:
    """Wait for the start barrier: every member at its start, waiting (phase ``at_start``), then all
    their plan clocks started at one instant; each member keeps its one flight (no hold, no hand-over)."""
    until(lambda: _team(c, tid)["start_gate"].startswith("opened"), 90, "the team's start gate opened")
    team = _team(c, tid)
    assert team["start_gate"].startswith("opened: " + ", ".join(m["name"] for m in team["members"])
                                         + " started their plans on one clock at "), team["start_gate"]
    assert [len(m["flights"]) for m in team["members"]] == [flights] * size, team
    for m in team["members"]:
        flight = ok(c.get(f"{API}/flights/{m['flight_id']}"))
        assert flight["status"] in ("starting", "running"), flight
    return team


def _clock_spread_s(c: httpx.Client, tid: int, mid: int, flight_ids: list[int], *,
                    seconds: float = 3.0, snapshots: int = 3) -> tuple[float, float, float, int]:
    """How far apart the members' plans run once all fly them, for ``seconds``: the largest
    ``plan_clock_spread_s`` of the team flight (its members' plan clocks, carried to one instant),
    polled at 10 Hz; and the largest difference of their plan times in the live stream's snapshots
    (each carried to one instant at the time scale) once every member is past the team's ramp in,
    where plan time runs at the clock's rate (``snapshots`` at least). Plan seconds: the largest and
    the median clock spread, the largest plan-time difference, and how many snapshots gave it."""
    plan = ok(c.get(f"{API}/missions/{mid}/plan"))
    ramp_in, _ = TimeWarp.common_ramps([PlanFile.model_validate(v["plan"]).trajectory() for v in plan["vehicles"]])
    clocks: list[float] = []
    times_worst, snaps, deadline_clock = 0.0, 0, math.inf
    with connect(f"ws://{str(c.base_url).removeprefix('http://').rstrip('/')}{API}/stream?mission_id={mid}") as ws:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not clocks or time.monotonic() < deadline_clock or snaps < snapshots):
            spread = _team(c, tid)["plan_clock_spread_s"]
            if spread is not None:
                if not clocks:
                    deadline_clock = time.monotonic() + seconds
                clocks.append(float(spread))
            try:
                snap = {f["flight_id"]: f for f in json.loads(ws.recv(timeout=0.1))["flights"]}
            except TimeoutError:
                continue
            if all(snap.get(f, {}).get("phase") == "plan" and snap[f]["plan_time_s"] > ramp_in for f in flight_ids):
                ref = max(snap[f]["time_unix_s"] for f in flight_ids)
                times = [snap[f]["plan_time_s"] + (ref - snap[f]["time_unix_s"]) * TIME_SCALE for f in flight_ids]
                times_worst, snaps = max(times_worst, max(times) - min(times)), snaps + 1
    if clocks:
        return max(clocks), statistics.median(clocks), times_worst, snaps
    states = [(f, ok(c.get(f"{API}/flights/{f}"))["status"], ok(c.get(f"{API}/flights/{f}"))["message"])
              for f in flight_ids]
    raise AssertionError(f"flights {flight_ids} not all flying their plans within 30 s: {states}")


def _past(c: httpx.Client, flight_ids: Any, fraction: float) -> bool:
    """Every flight past ``fraction`` of its plan; fails at once, with its message, on one that ended."""
    flights = [ok(c.get(f"{API}/flights/{f}")) for f in flight_ids]
    ended = [f for f in flights if f["status"] in DONE]
    assert not ended, [(f["id"], f["status"], f["message"]) for f in ended]
    return all(f["progress"] > fraction for f in flights)


def test_a_team_mission_is_planned_into_a_team_plan_and_bad_team_flights_start_nothing(server, make_fake):
    c = server
    mid, job = _planned(c, team_mission(2))
    assert job["status"] == "succeeded", job
    plan = ok(c.get(f"{API}/missions/{mid}/plan"))
    assert plan == ok(c.get(job["result"]))
    assert plan["kind"] == "team" and plan["feasible"] is True
    assert [v["name"] for v in plan["vehicles"]] == ["alpha", "bravo"]
    assert all(v["plan"]["feasible"] for v in plan["vehicles"])
    (pair,) = plan["certificate"]["pairs"]
    assert (pair["first"], pair["second"]) == ("alpha", "bravo") and pair["holds"]
    assert pair["min_separation_lower_bound_m"] >= plan["certificate"]["separation_m"] == 10.0
    listed = ok(c.get(f"{API}/missions/{mid}/plans"))["items"]
    assert [(p["id"], p["kind"], p["feasible"]) for p in listed] == [(job["plan_id"], "team", True)]
    picture = c.get(f"{API}/plans/{job['plan_id']}/picture.png")
    assert picture.status_code == 409 and "team plan" in picture.json()["detail"]

    px4 = _register(c, _fake(make_fake, "px4", 1), "quad-1")
    ardu = _register(c, _fake(make_fake, "ardupilot", 2), "quad-2")
    single = c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": px4})
    assert single.status_code == 409 and "team-flights" in single.json()["detail"], single.text

    def refused(body: dict[str, Any], code: int, *needles: str) -> None:
        r = c.post(f"{API}/team-flights", json={"mission_id": mid, "time_scale": TIME_SCALE, **body})
        assert r.status_code == code, (body, r.text)
        for needle in needles:
            assert needle in r.text, (body, r.text)

    refused({"vehicles": {"alpha": px4, "bravo": 99}}, 404, "no vehicle with id 99", "'bravo'")
    refused({"vehicles": {"alpha": px4, "bravo": px4}}, 422, "vehicle 1 is listed twice", "body.vehicles.bravo")
    refused({"vehicles": {"alpha": px4}}, 422, "team vehicle 'bravo' has no vehicle")
    refused({"vehicles": {"alpha": px4, "bravo": ardu, "zulu": 3}}, 422, "body.vehicles.zulu", "not a vehicle of the team")
    # a team whose second vehicle cannot reach its goal in time: planned, not certified, not flown
    slow = team_mission(2)
    slow["planner"]["time_budget_s"] = 1.0
    slow["team"]["vehicles"][1]["goal"] = {"position_m": [195, 100]}
    slow["team"]["vehicles"][1]["vehicle"] = {"v_min_m_s": 0, "v_max_m_s": 2.0, "turn_rate_max_deg_s": 150}
    bad, bad_job = _planned(c, slow)
    bad_plan = ok(c.get(f"{API}/missions/{bad}/plan"))
    assert bad_job["status"] == "failed" and bad_plan["feasible"] is False, bad_job
    r = c.post(f"{API}/team-flights", json={"mission_id": bad, "vehicles": {"alpha": px4, "bravo": ardu}})
    assert r.status_code == 409 and "not certified feasible" in r.json()["detail"] and "bravo" in r.json()["detail"]
    refused({"vehicles": {"alpha": px4, "bravo": ardu}, "plan_id": bad_job["plan_id"]}, 422,
            f"belongs to mission {bad}")

    assert ok(c.get(f"{API}/flights"))["items"] == []
    assert ok(c.get(f"{API}/team-flights"))["total"] == 0
    for vid in (px4, ardu):
        state = ok(c.get(f"{API}/vehicles/{vid}/state"))
        assert state["armed"] is False and ok(c.get(f"{API}/vehicles/{vid}"))["flight_id"] is None


class Observer(threading.Thread):
    """Every fake's true position (mission frame: x east, y north; the missions here have no origin, so
    each fake's local frame is the mission's) and height, at 50 Hz, until stopped."""

    def __init__(self, fakes: dict[str, Any]) -> None:
        super().__init__(daemon=True)
        self.fakes, self.samples, self.stop = fakes, [], threading.Event()

    def run(self) -> None:
        while not self.stop.wait(0.02):
            row = {}
            for name, fake in self.fakes.items():
                n, e, d = fake.state.position_ned_m
                row[name] = (float(e), float(n), -float(d))
            self.samples.append(row)


@pytest.mark.slow  # about 30 s: a plan job, two take-offs in turn, the start gate and a 15 s search at time scale 4
def test_a_team_of_two_flies_through_the_start_gate_completes_and_both_scans_feed_the_map(server, make_fake):
    c = server
    mid, job = _planned(c, {**team_mission(2), "duration_s": 15})  # a short search: a test of seconds
    assert job["status"] == "succeeded", job
    plan = ok(c.get(f"{API}/missions/{mid}/plan"))
    starts = {v["name"]: PlanFile.model_validate(v["plan"]).trajectory().position(np.array([0.0]))[0]
              for v in plan["vehicles"]}
    fakes = {"alpha": _fake(make_fake, "px4", 11), "bravo": _fake(make_fake, "px4", 12)}
    vids = {name: _register(c, fake, f"quad-{name}") for name, fake in fakes.items()}
    # both take off from (0, 0): bravo's straight way up to its start (5, 100) would pass 1.5 m from
    # alpha hovering at its start (5, 70); the members depart in turn, bravo's way kept 10 m off alpha
    observer = Observer(fakes)
    observer.start()
    tid = ok(c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "time_scale": TIME_SCALE,
                                                "set_vehicle_limits": True}), 201)["id"]
    gate = _team(c, tid)["start_gate"]
    assert gate.startswith(("members depart one at a time (alpha, bravo", "alpha departs (1 of 2)",
                            "bravo departs (2 of 2)")), gate
    flights = {m["name"]: m["flight_id"] for m in _gate_opened(c, tid, 2)["members"]}
    observer.stop.set()
    observer.join(2.0)
    up = [r for r in observer.samples if min(z for *_, z in r.values()) > 1.0]  # both airborne
    assert up, "never both airborne before the gate opened"
    closest = min(math.dist(r["alpha"][:2], r["bravo"][:2]) for r in up)
    first_bravo_up = next(k for k, r in enumerate(observer.samples) if r["bravo"][2] > 0.5)
    alpha_then = observer.samples[first_bravo_up]["alpha"]
    print(f"departures: bravo left the ground with alpha {math.dist(alpha_then[:2], starts['alpha']):.2f} m from "
          f"its start; closest while both airborne {closest:.2f} m (separation 10 m)")
    assert math.dist(alpha_then[:2], starts["alpha"]) <= 2.0, alpha_then  # bravo waited for alpha to be there
    assert closest >= 10.0 - 2.0, closest  # the separation less the fakes' tracking (the certificate's margin)
    spread, median, _, _ = _clock_spread_s(c, tid, mid, list(flights.values()), seconds=1.0, snapshots=0)
    print(f"two PX4s' plan clocks after the start barrier: {spread:.3f} s apart at most (median {median:.3f} s), "
          f"plan time, time scale {TIME_SCALE:g}")
    assert median <= CLOCK_SPREAD_S and spread <= CLOCK_SPREAD_MAX_S
    until(lambda: _past(c, flights.values(), 0.2), 30, "both flying their plans")
    for k, (name, vid) in enumerate(vids.items()):  # each vehicle's frame, into the mission's one map
        scan = ok(c.post(f"{API}/missions/{mid}/scans",
                          json={"time_s": 1.0 + k, "use_telemetry": True, "vehicle_id": vid}), 201)
        truth = fakes[name].state
        assert math.dist(scan["position_m"], (truth.position_ned_m[1], truth.position_ned_m[0])) < 15.0, name
    scans = ok(c.get(f"{API}/missions/{mid}/scans"))["items"]
    assert len(scans) == 2 and math.dist(scans[0]["position_m"], scans[1]["position_m"]) > 5.0
    assert ok(c.get(f"{API}/missions/{mid}/map"))["scans"] == 2
    until(lambda: _team(c, tid)["status"] != "flying", 60, "the team done")
    team = _team(c, tid)
    assert team["status"] == "completed" and team["message"] == "completed: every vehicle flew its plan", team
    assert team["failed"] == [] and team["link_lost"] == [] and team["plan_clock_spread_s"] is None
    for m in team["members"]:
        flight = ok(c.get(f"{API}/flights/{m['flight_id']}"))
        assert flight["status"] == "succeeded" and flight["report"]["outcome"] == "completed", flight["message"]


@pytest.mark.slow  # about 50 s: the fake ArduCopter's take-off, three vehicles, a link cut and its return
def test_a_mixed_team_flies_one_losing_its_link_holds_the_others_complete_and_every_scan_feeds_one_map(
        server, make_fake):
    c = server
    mid, job = _planned(c, team_mission(3))
    assert job["status"] == "succeeded", job
    flavors = {"alpha": "px4", "bravo": "ardupilot", "charlie": "px4"}
    fakes = {name: _fake(make_fake, flavor, seed) for seed, (name, flavor) in enumerate(flavors.items(), 3)}
    vids = {name: _register(c, fake, f"quad-{name}") for name, fake in fakes.items()}
    started = c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "time_scale": TIME_SCALE,
                                                      "set_vehicle_limits": True})
    team = ok(started, 201)
    tid = team["id"]
    assert started.headers["location"] == f"{API}/team-flights/{tid}"
    assert team["status"] == "flying" and team["plan_id"] == job["plan_id"]
    assert [(m["name"], m["vehicle_id"]) for m in team["members"]] == list(vids.items())
    assert len({m["flight_id"] for m in team["members"]}) == 3
    busy = c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids})
    assert busy.status_code == 409 and "one flight per vehicle" in busy.json()["detail"], busy.text
    assert ok(c.get(f"{API}/team-flights"))["total"] == 1 and ok(c.get(f"{API}/flights"))["total"] == 3
    gate = _gate_opened(c, tid, 3)
    flights = {m["name"]: m["flight_id"] for m in gate["members"]}

    spread, median, times, snaps = _clock_spread_s(c, tid, mid, list(flights.values()))
    print(f"mixed team's plan clocks after the start barrier: {spread:.3f} s apart at most (median {median:.3f} s), "
          f"plan times {times:.3f} s in {snaps} snapshots past the ramp (plan time, time scale {TIME_SCALE:g})")
    # one instant for every member's plan clock (without the barrier the last member began its plan
    # about 28 plan seconds after the first; with a hold and a resume per member, 4-10 s)
    assert median <= CLOCK_SPREAD_S and spread <= CLOCK_SPREAD_MAX_S and times <= CLOCK_SPREAD_S
    until(lambda: _past(c, flights.values(), 0.15), 60, "every member flying its plan")
    # one scan from each vehicle's telemetry: all three into the mission's one map
    scans = []
    for k, (name, vid) in enumerate(vids.items()):
        scan = ok(c.post(f"{API}/missions/{mid}/scans",
                          json={"time_s": 1.0 + k, "use_telemetry": True, "vehicle_id": vid}), 201)
        truth = fakes[name].state
        assert math.dist(scan["position_m"], (truth.position_ned_m[1], truth.position_ned_m[0])) < 15.0, name
        scans.append(scan["position_m"])
    assert min(math.dist(a, b) for i, a in enumerate(scans) for b in scans[i + 1:]) > 5.0  # three vehicles' poses
    pmap = ok(c.get(f"{API}/missions/{mid}/map"))
    assert pmap["scans"] == 3

    fakes["bravo"].faults.link_up = False  # bravo's radio goes quiet mid-flight
    lost = until(lambda: "bravo" in _team(c, tid)["link_lost"], 10, "bravo's link loss shown in the team flight")
    team = _team(c, tid)
    assert team["status"] == "flying" and "bravo" in team["message"] and "lost its link" in team["message"]
    assert "the others fly on" in team["message"] and team["failed"] == ["bravo"]
    assert lost <= HEARTBEAT_TIMEOUT_S + 3.0  # the timeout, a status period, the writer, a loaded machine
    time.sleep(1.0)
    fakes["bravo"].faults.link_up = True
    until(lambda: _team(c, tid)["status"] != "flying", 90, "every member ended")
    team = _team(c, tid)
    by_name = {m["name"]: m for m in team["members"]}
    assert by_name["alpha"]["status"] == "succeeded" and by_name["charlie"]["status"] == "succeeded", team
    assert by_name["bravo"]["status"] == "failed" and by_name["bravo"]["link_lost"], by_name["bravo"]
    assert team["status"] == "failed" and team["failed"] == ["bravo"] and team["link_lost"] == ["bravo"]
    assert "bravo (vehicle" in team["message"] and "alpha, charlie succeeded" in team["message"], team["message"]
    assert "link returned" in by_name["bravo"]["message"], by_name["bravo"]["message"]
    until(lambda: ok(c.get(f"{API}/vehicles/{vids['bravo']}/state"))["mode"] == HOLD["ardupilot"], 10,
          "bravo holding after its link returned")
    for name in ("alpha", "charlie"):
        flight = ok(c.get(f"{API}/flights/{by_name[name]['flight_id']}"))
        assert (flight["team_flight_id"], flight["team_member"], flight["plan_id"]) == (tid, name, job["plan_id"])
        assert flight["report"]["plan_offset_s"] == 0.0  # its one flight flew the whole plan from the barrier
        assert [e for e in flight["report"]["events"] if e["kind"] == "team_start"], name
        assert flight["report"]["outcome"] == "completed" and not [
            e for e in flight["report"]["events"] if e["kind"] == "heartbeat_lost"], name


@pytest.mark.slow  # about 30 s: the start gate, a hold, a resume, an RTL and an abort of two vehicles
def test_hold_resume_rtl_and_abort_on_one_vehicle_or_on_the_whole_team(server, make_fake):
    c = server
    mid, job = _planned(c, team_mission(2))
    assert job["status"] == "succeeded", job
    vids = {"alpha": _register(c, _fake(make_fake, "px4", 7), "quad-a"),
            "bravo": _register(c, _fake(make_fake, "px4", 8), "quad-b")}
    tid = ok(c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "time_scale": TIME_SCALE,
                                                      "set_vehicle_limits": True}),
              201)["id"]
    first = {m["name"]: m["flight_id"] for m in _gate_opened(c, tid, 2)["members"]}
    # held early, well before the obstacle: a vehicle held beside it cannot resume (the way back to its
    # plan, certified, keeps a metre more than the safety distance: refused, as it should be)
    until(lambda: _past(c, first.values(), 0.03), 60, "both flying their plans")
    held = ok(c.post(f"{API}/team-flights/{tid}/hold"))
    assert held["action"] == "hold" and [r["done"] for r in held["results"]] == [True, True], \
        [(r["name"], r["message"]) for r in held["results"]]
    until(lambda: _team(c, tid)["status"] == "held", 30, "the team held")
    for vid in vids.values():
        assert ok(c.get(f"{API}/vehicles/{vid}/state"))["mode"] == HOLD["px4"]
    again = c.post(f"{API}/team-flights/{tid}/hold")
    assert again.status_code == 409 and "applies to no member" in again.json()["detail"]

    # the team flew with its vehicles' limits raised for the plan (restored at the hold): so does the rest
    resumed = ok(c.post(f"{API}/team-flights/{tid}/resume", json={"set_vehicle_limits": True}))
    assert all(r["done"] and "resumes flight" in r["message"] and "on the team's clock" in r["message"]
               for r in resumed["results"]), resumed
    team = resumed["team_flight"]
    assert team["status"] == "flying"
    now = {m["name"]: m["flight_id"] for m in team["members"]}
    assert all(now[n] != first[n] for n in now)
    assert {m["name"]: m["flights"] for m in team["members"]} == {n: [first[n], now[n]] for n in now}
    # resumed on one clock too: each from where it was held, through the start barrier again
    _gate_opened(c, tid, 2, flights=2)
    spread, median, _, _ = _clock_spread_s(c, tid, mid, list(now.values()), seconds=0.5, snapshots=0)
    print(f"two PX4s' plan clocks after the team's resume: {spread:.3f} s apart at most (median {median:.3f} s)")
    assert median <= CLOCK_SPREAD_S and spread <= CLOCK_SPREAD_MAX_S

    # one vehicle home: the member flight's own route; the other flies on
    home = ok(c.post(f"{API}/flights/{now['alpha']}/rtl"))
    assert home["status"] == "aborted" and "RTL commanded by the operator" in home["message"], home
    assert ok(c.get(f"{API}/vehicles/{vids['alpha']}/state"))["mode"] == RTL["px4"]
    assert ok(c.get(f"{API}/flights/{now['bravo']}"))["status"] in ("starting", "running")
    aborted = ok(c.post(f"{API}/team-flights/{tid}/abort"))
    assert [(r["name"], r["done"]) for r in aborted["results"]] == [("alpha", False), ("bravo", True)], aborted
    until(lambda: _team(c, tid)["status"] != "flying", 30, "the team ended")
    team = _team(c, tid)
    assert team["status"] == "aborted" and [m["status"] for m in team["members"]] == ["aborted", "aborted"]
    rtl = ok(c.post(f"{API}/team-flights/{tid}/rtl"))  # both vehicles are still armed in the air
    assert [r["done"] for r in rtl["results"]] == [True, True], rtl
    assert ok(c.get(f"{API}/vehicles/{vids['bravo']}/state"))["mode"] == RTL["px4"]


def _replans(c: httpx.Client, flight_id: int) -> list[dict[str, Any]]:
    return ok(c.get(f"{API}/flights/{flight_id}"))["adaptive"]["replans"]


@pytest.mark.slow  # about 40 s: a plan job, two take-offs in turn, the start gate and a 30 s adaptive search at scale 4
def test_an_adaptive_team_splices_only_replans_the_team_certified_apart(server, make_fake):
    """Both members replan in flight on the one map; each replan that reaches the team is certified
    against the member's mission and the other's committed plan before it is spliced, the records say
    which were and why the others were not, and the vehicles stay apart."""
    c = server
    mid, job = _planned(c, team_mission(2))
    assert job["status"] == "succeeded", job
    fakes = {"alpha": _fake(make_fake, "px4", 21), "bravo": _fake(make_fake, "px4", 22)}
    vids = {name: _register(c, fake, f"quad-{name}") for name, fake in fakes.items()}
    bad = c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "replan": {"period_s": 3.0}})
    assert bad.status_code == 422 and "adaptive team flight" in bad.text, bad.text
    observer = Observer(fakes)
    observer.start()
    # the evaluation cap ends each replan, not the clock; the lead leaves the team's round trip room
    replan = {"period_s": 3.0, "time_budget_s": 0.5, "max_evaluations": 60}
    team = ok(c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "time_scale": TIME_SCALE,
                                                 "set_vehicle_limits": True, "adaptive": True, "replan": replan}), 201)
    flights = {m["name"]: m["flight_id"] for m in _gate_opened(c, team["id"], 2)["members"]}
    for fid in flights.values():
        adaptive = ok(c.get(f"{API}/flights/{fid}"))["adaptive"]
        assert adaptive["team"] is True and adaptive["settings"]["lead_s"] == 3.0, adaptive
    until(lambda: all(ok(c.get(f"{API}/flights/{f}"))["status"] in DONE for f in flights.values()), 90,
          "both members' adaptive flights ended")
    observer.stop.set()
    observer.join(2.0)
    done = {name: ok(c.get(f"{API}/flights/{fid}")) for name, fid in flights.items()}
    assert all(f["status"] == "succeeded" for f in done.values()), {n: (f["status"], f["message"]) for n, f in done.items()}
    records = {name: _replans(c, fid) for name, fid in flights.items()}
    asked = [(name, r) for name, rs in records.items() for r in rs if "team" in r["record"]]
    print("team replans:", [(name, r["join_time_s"], r["accepted"], r["record"]["team"][:90]) for name, r in asked])
    assert asked, {name: [(r["accepted"], r["message"][:80]) for r in rs] for name, rs in records.items()}
    for _, r in asked:
        if r["accepted"]:
            assert f"from team plan time {r['join_time_s']:.3f} s: certified feasible, every pair at least" \
                in r["record"]["team"], r
        else:
            assert r["message"].startswith("not spliced: "), r
    for name, f in done.items():  # what each flew: one piece, and one more for every replan spliced
        spliced = sum(r["accepted"] for r in records[name])
        assert len(f["report"]["adaptive"]["pieces"]) == 1 + spliced, (name, f["report"]["adaptive"]["pieces"])
    both_up = [r for r in observer.samples if min(z for *_, z in r.values()) > 1.0]
    closest = min(math.dist(r["alpha"][:2], r["bravo"][:2]) for r in both_up)
    print(f"adaptive team: {sum(r['accepted'] for _, r in asked)} of {len(asked)} team replans spliced; "
          f"closest while both airborne {closest:.2f} m (separation 10 m)")
    assert closest >= 10.0 - 2.0, closest  # the separation less the fakes' tracking (the certificate's margin)
