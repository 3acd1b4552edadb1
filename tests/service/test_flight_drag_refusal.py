"""A service flight of a plan faster than the airframe's drag lets it fly is refused at the plan's start.

The vehicle process passes the limits it read before the flight (the tilt limit) into the flight,
which estimates the drag in the climb and the transit: a fake PX4 with SIH's linear drag
(1/s) and a 45 deg tilt limit holds at most 9.8 m/s, and the scenario-2 plan peaks near 17 m/s.
"""

from __future__ import annotations

import re
import time

from service_helpers import (
    AUTH,
    M100_SPEED,
    FakeProcess,
    planned_mission,
    register_vehicle,
    small_mission,
)

API = "/api/v1"
TIME_SCALE = 4.0


def _wait_done(client, fid: int, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        flight = client.get(f"{API}/flights/{fid}").json()
        if flight["status"] in ("held", "failed", "succeeded", "aborted"):
            return flight
        time.sleep(0.05)
    raise AssertionError(f"flight {fid} still running after {timeout_s} s: {flight}")


def test_a_plan_too_fast_for_the_airframes_drag_is_refused_naming_both_speeds(client):
    mid = planned_mission(client, small_mission())
    need = client.get(f"{API}/missions/{mid}/plan").json()["certificate"]["speed_max_m_s"]
    # speed and acceleration allowed for the plan (the limits check passes); the tilt limit and
    # the drag are what the airframe cannot beat
    fake = FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=5,
                       params={**M100_SPEED["px4"], "MPC_ACC_HOR_MAX": 25.0, "MPC_TILTMAX_AIR": 45.0})
    fake.args += ["--drag-per-s", "1.0", "--max-accel", "25"]
    with fake:
        vid = register_vehicle(client, fake.url)
        # the vehicle says its drag (SIH_KDV / SIH_MASS): its mission block is what the tilt holds against it
        limits = client.get(f"{API}/vehicles/{vid}/limits").json()
        assert limits["drag_per_s"] == 1.0 and "SIH_KDV" in limits["drag_source"], limits
        assert limits["vehicle"]["v_max_m_s"] == 9.806, limits  # 9.80665 m/s rounded down, never above the bound
        assert "holds at most 9.81 m/s" in limits["drag"] and "MPC_TILTMAX_AIR" in limits["drag"], limits["drag"]
        started = client.post(f"{API}/flights", headers=AUTH,
                              json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE})
        assert started.status_code == 201, started.text
        done = _wait_done(client, started.json()["id"])
        report = done["report"]
        assert done["status"] == "failed" and report["outcome"] == "tracking_exceeded", done
        message = report["message"]
        asked = re.search(r"cannot hold the plan's (\d+\.\d+) m/s", message)
        held = re.search(r"holds at most (\d+\.\d+) m/s", message)
        assert asked is not None and held is not None and "MPC_TILTMAX_AIR" in message, message
        assert abs(float(asked.group(1)) - need) < 0.5, message
        assert 7.5 < float(held.group(1)) < 12.5, message  # 9.81 / k, k estimated near 1 (lower bound)
        kinds = [e["kind"] for e in report["events"]]
        assert "airframe_limit" in kinds and "plan_started" not in kinds
        assert client.get(f"{API}/vehicles/{vid}/state").json()["mode"] in ("AUTO.LOITER", "HOLD")
