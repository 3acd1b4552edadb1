"""Kill ``gcs serve`` (SIGKILL) mid-flight and restart it on the same database (a SQLite
file, then a PostgreSQL database).

Everything acknowledged is still there (missions, plans, scans, the map, bit for bit);
the flight and the plan job that were running are marked ``interrupted``; and the
vehicle is left holding, not drifting. We rely on PX4's offboard-loss failsafe
(COM_OF_LOSS_T: no setpoint for that long -> HOLD, with COM_OBL_RC_ACT 5, which the flight
start sets), shown here from the fake's own state.
"""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest
from service_helpers import AUTH, TOKEN, hop_mission, small_mission

from gcs.api.server import ServiceProcess, wait_until
from sitl_fixtures import FakeAutopilot

pytestmark = pytest.mark.both_backends  # restarts: the database matters

API = "/api/v1"
TIME_SCALE = 3.0
# COM_OF_LOSS_T counts simulated seconds: 1 s of wall time, as on a real PX4 at time scale 1
# (unscaled, its 0.5 s are 0.17 s of wall time, which a loaded 2-core CI machine can miss)
OFFBOARD_LOSS_S = 1.0 * TIME_SCALE


def _ok(response: httpx.Response, code: int = 200) -> dict:
    assert response.status_code == code, response.text
    return response.json()


def test_sigkill_mid_flight_then_restart(tmp_path, db_url):
    db = db_url

    def service() -> ServiceProcess:
        return ServiceProcess(db_url=db, token=TOKEN, data_dir=tmp_path / "data", log_path=tmp_path / "service.log")

    fake = FakeAutopilot(flavor="px4", listen="udpin:127.0.0.1:0", time_scale=TIME_SCALE, ready_after_s=2.0, seed=3)
    fake.params.set_by_name("COM_OF_LOSS_T", OFFBOARD_LOSS_S)
    fake.params.set_by_name("MPC_XY_VEL_MAX", 17.0)  # set up for the 17 m/s M100 mission
    # COM_OBL_RC_ACT stays PX4's default 0 (Position, which descends without RC): the flight
    # start sets 5 (Hold) for the flight, and a killed service never writes the 0 back.
    assert fake.params.get("COM_OBL_RC_ACT") == 0
    with fake:
        first = service()
        first.start()
        c = httpx.Client(base_url=first.url, headers=AUTH, timeout=30)
        mid = _ok(c.post(f"{API}/missions", json=hop_mission()), 201)["id"]  # a flight near home: in the air soon
        job = _ok(c.post(f"{API}/missions/{mid}/plan"), 202)
        assert wait_until(lambda: c.get(f"{API}/jobs/{job['id']}").json()["status"] == "succeeded",
                          timeout_s=60)
        plan = _ok(c.get(f"{API}/missions/{mid}/plan"))
        vid = _ok(c.post(f"{API}/vehicles", json={"url": f"udpout:127.0.0.1:{fake.address[1]}"}), 201)["id"]
        assert wait_until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], timeout_s=10)
        started = _ok(c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid,
                                                     "time_scale": TIME_SCALE}), 201)
        fid = started["id"]
        assert "offboard-loss failsafe set to hold for the flight: COM_OBL_RC_ACT 0 -> 5 (Hold)" in started["message"]
        assert started["vehicle_setup"] == {"failsafe": "COM_OBL_RC_ACT 0 -> 5 (Hold)"}
        assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"] == "running", timeout_s=40)
        assert fake.params.get("COM_OBL_RC_ACT") == 5
        for k in range(3):
            _ok(c.post(f"{API}/missions/{mid}/scans", json={"time_s": float(k), "use_telemetry": True,
                                                            "detections": [[60.0, 110.0]]}), 201)
        map_before = _ok(c.get(f"{API}/missions/{mid}/map"))
        scans_before = _ok(c.get(f"{API}/missions/{mid}/scans"))
        # A second, slower mission is being planned when the service dies.
        slow = small_mission(grid_points=61, time_samples=61, degree="auto")
        slow_id = _ok(c.post(f"{API}/missions", json=slow), 201)["id"]
        slow_job = _ok(c.post(f"{API}/missions/{slow_id}/plan"), 202)["id"]
        assert fake.state.mode == "OFFBOARD"
        assert c.get(f"{API}/jobs/{slow_job}").json()["status"] in ("queued", "running")
        c.close()

        first.kill()
        killed_at = fake.state.time_s
        # PX4 failsafe: HOLD within COM_OF_LOSS_T (simulated seconds) plus one physics step.
        assert fake.wait_for(lambda s: s.mode == "HOLD", 5.0), fake.state.mode
        assert fake.state.time_s - killed_at < OFFBOARD_LOSS_S + 1.0
        time.sleep(3.0 / TIME_SCALE)  # braking (simulated seconds), then it must stay put
        settled = fake.state
        time.sleep(1.0)
        later = fake.state
        assert later.mode == "HOLD" and later.armed and not later.landed
        assert np.linalg.norm(later.velocity_ned_m_s) < 0.05
        assert np.linalg.norm(later.position_ned_m - settled.position_ned_m) < 0.05
        assert later.position_ned_m[2] < -15.0  # still at altitude, not falling
        assert fake.params.get("COM_OBL_RC_ACT") == 5

        second = service()
        with second:
            c = httpx.Client(base_url=second.url, headers=AUTH, timeout=30)
            missions = _ok(c.get(f"{API}/missions"))["items"]
            assert [m["id"] for m in missions] == [mid, slow_id]
            assert _ok(c.get(f"{API}/missions/{mid}/plan")) == plan
            assert _ok(c.get(f"{API}/missions/{mid}/scans")) == scans_before
            assert _ok(c.get(f"{API}/missions/{mid}/map")) == map_before
            flight = _ok(c.get(f"{API}/flights/{fid}"))
            assert flight["status"] == "interrupted" and "stopped" in flight["message"]
            # nobody wrote COM_OBL_RC_ACT back: the flight says so, and what to restore
            assert flight["message"].endswith("still set on the vehicle, restore by hand: "
                                              "COM_OBL_RC_ACT 0 -> 5 (Hold)"), flight["message"]
            assert flight["vehicle_setup"] == started["vehicle_setup"]
            assert _ok(c.get(f"{API}/jobs/{job['id']}"))["status"] == "succeeded"
            assert _ok(c.get(f"{API}/jobs/{slow_job}"))["status"] == "interrupted"
            # The vehicle's link is reopened from the database and sees it holding.
            assert wait_until(lambda: c.get(f"{API}/vehicles/{vid}/state").json()["mode"] == "AUTO.LOITER",
                              timeout_s=10)
            assert _ok(c.get(f"{API}/vehicles/{vid}"))["flight_id"] is None
            c.close()
