"""A team's start barrier below the service: the common ramps that give every member one plan
time for one flight time, and two flights on two fake PX4 (real MAVLink over UDP on 127.0.0.1)
that wait at their starts (phase ``at_start``, streaming the start setpoint) until one instant
starts both plan clocks. The service's barrier (tests/service/test_team_flights.py) sends that
instant to every member's vehicle process."""

from __future__ import annotations

import statistics
import threading
import time
from typing import Any

import numpy as np
import pytest

from gcs.flight import Flight, FlightOptions, FlightProgress
from gcs.link import PlanSource, TimeWarp, VehicleLink, open_transport
from planner import PlanFile

TIME_SCALE = 4.0
ALTITUDE_M = 8.0


def _line(y_m: float, xs_m: list[float], duration_s: float = 6.0) -> PlanFile:
    """A degree-4 curve east along ``y_m`` through control points at ``xs_m``: its start speed
    is ``4 (xs[1] - xs[0]) / duration``."""
    return PlanFile.model_validate({
        "mission": "team-start", "degree": 4, "duration_s": duration_s,
        "control_points_m": [[x, y_m] for x in xs_m], "feasible": True,
        "certificate": {"method": "hand-made test curve", "speed_max_m_s": 5.0, "speed_min_m_s": 0.0},
        "solver": {"status": "hand-made"},
    })


FAST = _line(4.0, [0.0, 5.0, 10.0, 15.0, 20.0])  # 3.3 m/s all along: a 1.67 s ramp in at 2 m/s^2
SLOW = _line(-4.0, [0.0, 1.0, 6.0, 13.0, 20.0])  # 0.67 m/s at its start: a 0.33 s ramp in


def test_common_ramps_give_every_plan_one_plan_time_for_one_flight_time() -> None:
    fast, slow = FAST.trajectory(), SLOW.trajectory()
    ramps = TimeWarp.common_ramps([fast, slow])
    own = [TimeWarp.for_plan(t, accel_m_s2=2.0) for t in (fast, slow)]
    assert ramps == (max(w.ramp_in_s for w in own), max(w.ramp_out_s for w in own))
    assert own[0].ramp_in_s == pytest.approx(20 / 6 / 2) and own[1].ramp_in_s == pytest.approx(4 / 6 / 2)
    elapsed = np.linspace(0.0, 2.0, 41)  # wall seconds: 8 plan seconds at time scale 4, past the plans' end
    apart = [PlanSource(t, altitude_m=ALTITUDE_M, time_scale=TIME_SCALE) for t in (fast, slow)]
    together = [PlanSource(t, altitude_m=ALTITUDE_M, time_scale=TIME_SCALE, ramps_s=ramps) for t in (fast, slow)]
    # each on its own ramps, past them the fast plan runs (1.67 - 0.33) / 2 plan seconds behind the slow one
    lag = (own[0].ramp_in_s - own[1].ramp_in_s) / 2
    behind = [apart[1].plan_time_s(e) - apart[0].plan_time_s(e) for e in elapsed[9:19]]  # 1.8-3.6 plan s
    assert min(behind) == pytest.approx(lag, abs=1e-9) and max(behind) == pytest.approx(lag, abs=1e-9)
    assert all(together[0].plan_time_s(e) == together[1].plan_time_s(e) for e in elapsed)
    # the slow plan's start on the common ramp asks less of it than its own (0.67 m/s in 1.67 s, not 0.33 s)
    start = together[1](0.0)[0]
    assert float(np.linalg.norm(start.accel_ned_m_s2[0])) == pytest.approx(4 / 6 / ramps[0])
    assert float(np.linalg.norm(start.velocity_ned_m_s[0])) == 0.0
    with pytest.raises(ValueError, match="at least one plan"):
        TimeWarp.common_ramps([])


def test_two_flights_wait_at_their_starts_and_one_instant_starts_both_plan_clocks(make_fake, tmp_path) -> None:
    plans = {"alpha": FAST, "bravo": SLOW}
    ramps = TimeWarp.common_ramps([p.trajectory() for p in plans.values()])
    links: list[VehicleLink] = []
    seen: dict[str, list[tuple[float, FlightProgress]]] = {name: [] for name in plans}
    flights: dict[str, Flight] = {}
    reports: dict[str, Any] = {}
    try:
        for k, (name, plan) in enumerate(plans.items()):
            fake = make_fake(flavor="px4", time_scale=TIME_SCALE, seed=20 + k, ready_after_s=0.5,
                             params={"COM_OF_LOSS_T": 1.0 * TIME_SCALE})
            link = VehicleLink(open_transport(f"udpout:127.0.0.1:{fake.address[1]}"), tlog_path=tmp_path / f"{name}.tlog")
            link.start()
            links.append(link)
            flights[name] = Flight(link, plan.trajectory(), FlightOptions(
                altitude_m=ALTITUDE_M, time_scale=TIME_SCALE, team_start=True, plan_ramps_s=ramps,
                drag_per_s=0.0, team_start_timeout_s=60.0),
                progress=lambda p, n=name: seen[n].append((time.monotonic(), p)))
        assert flights["alpha"].start_plan_at(time.monotonic()) is None  # not at its start yet: nothing changes
        threads = [threading.Thread(target=lambda n=n: reports.__setitem__(n, flights[n].run()), daemon=True)
                   for n in plans]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 60.0
        while not all(f.phase == "at_start" for f in flights.values()):
            ended = [n for n, f in flights.items() if f.phase == "done"]
            assert not ended and time.monotonic() < deadline, {n: (f.phase, reports.get(n)) for n, f in flights.items()}
            time.sleep(0.02)
        time.sleep(0.3)  # both wait: neither starts its plan on its own
        assert all(f.phase == "at_start" for f in flights.values())
        at = time.monotonic() + 0.3
        assert all(f.start_plan_at(at) is not None for f in flights.values())
        for t in threads:
            t.join(timeout=60.0)
    finally:
        for link in links:
            link.close()
    for name, report in reports.items():
        assert report.outcome == "completed", (name, report.message)
        assert [e for e in report.events if e.kind == "team_start"], name
    offsets = {}
    for name, records in seen.items():
        phases = [p.phase for _, p in records]
        assert "at_start" in phases and phases.index("at_start") < phases.index("plan"), phases
        first = next(t for t, p in records if p.phase == "plan")
        assert first >= at - 0.05, (name, first - at)  # no plan before the instant
        # when each plan clock started, wall seconds from the instant: clock time less the time since
        clocked = [(t, p.plan_clock_s) for t, p in records if p.phase == "plan" and p.plan_clock_s is not None]
        assert len(clocked) > 20, name
        offsets[name] = statistics.median(t - at - c / TIME_SCALE for t, c in clocked)
    print(f"plan clocks started {offsets} wall s after the instant (each its own vehicle's clock, read at its ticks)")
    # one clock: its start apart by the vehicles' clocks (tens of ms), not by when each got to its start
    assert abs(offsets["alpha"] - offsets["bravo"]) < 0.1, offsets
