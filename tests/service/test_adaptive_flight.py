"""An adaptive flight through the service: ``POST /flights`` with ``"adaptive": true``.

A real ``gcs serve`` (uvicorn on 127.0.0.1, SQLite and PostgreSQL), the fake PX4 in its
own process, and a camera pipeline in this test: it reads the vehicle's pose from the
service, simulates its camera over a hidden target (seeded) and posts each frame's
detections as scans. The service sends the mission's map to the vehicle's process after
every scan; there the flight replans. Checked: replans happen, each accepted one is
certified and joins the stream with continuous position and velocity, the stream has
no overrun, the live stream counts the replans, the map's peak ends on the hidden target,
and the replans are in ``GET /flights/{id}`` after a restart of the service. Bad adaptive requests get a 422.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time

import httpx
import numpy as np
import pytest
from service_helpers import AUTH, M100_SPEED, TOKEN, FakeProcess, small_mission, wait_job
from websockets.sync.client import connect

from gcs.api.server import ServiceProcess, wait_until
from planner import PlanFile, mission_map, parse_mission
from sitl_fixtures import CameraSpec, SimulatedCamera
from sitl_fixtures.stalls import StallMeter

API = "/api/v1"
TIME_SCALE = 3.0  # plan seconds per wall second: a replan (~0.1 s wall) fits in its 2 plan-second lead
FRAME_PERIOD_S = 0.2  # plan seconds between camera frames
RATE_HZ = 20.0  # the service's setpoint rate
SENSOR_RANGE_M = 30.0


def _service(tmp_path, db_url: str) -> ServiceProcess:
    return ServiceProcess(db_url=db_url, token=TOKEN, data_dir=tmp_path / "data", log_path=tmp_path / "service.log",
                          plan_executor="thread")


def _camera(base_url: str, mid: int, vid: int, fid: int, camera: SimulatedCamera, cells: np.ndarray,
            stop: threading.Event, posted: list[int]) -> None:
    """The camera pipeline: pose from the service, a simulated frame, the detections posted as a scan."""
    os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 5)  # the service's work is under test, not ours
    # (at 19, the lowest, a loaded machine can starve this thread of frames)
    with httpx.Client(base_url=base_url, headers=AUTH, timeout=30) as c:
        t0 = time.monotonic()
        while not stop.wait(FRAME_PERIOD_S / TIME_SCALE):
            state = c.get(f"{API}/vehicles/{vid}/state").json()
            if state["mode"] != "OFFBOARD" or (state["altitude_m"] or 0.0) < 15.0:
                continue  # on the ground or climbing: the camera looks for nothing yet
            pos, heading = state["position_m"], state["heading_deg"]
            time_s = (time.monotonic() - t0) * TIME_SCALE
            frame = camera.observe(pos, math.radians(90.0 - heading), cells, time_s=time_s)
            scan = c.post(f"{API}/missions/{mid}/scans", json={
                "time_s": time_s, "vehicle": {"position_m": pos, "heading_deg": heading},
                "detections": frame.detections.tolist()})
            posted.append(scan.status_code)


def _replans_on_the_stream(base_url: str, mid: int, fid: int, timeout_s: float = 60.0) -> dict:
    """The flight's entry of the live stream's first snapshot that counts an accepted replan.

    A replan may be refused (no gain within its 0.1 s budget on a busy machine); the stream
    must go on counting until one is accepted.
    """
    deadline = time.monotonic() + timeout_s
    with connect(f"ws://{base_url.removeprefix('http://')}{API}/stream?mission_id={mid}") as ws:
        while time.monotonic() < deadline:
            snap = json.loads(ws.recv(timeout=timeout_s))
            entry = next((f for f in snap["flights"] if f["flight_id"] == fid), None)
            if entry is not None and entry.get("replans_accepted", 0) >= 1:
                return entry
    raise AssertionError(f"no replan of flight {fid} on the live stream within {timeout_s} s")


def _hidden_target(mission: dict, plan_body: dict) -> tuple[np.ndarray, np.ndarray]:
    """A grid node of the prior's mass, not its peak: the one nearest 10 m ahead of the plan at 16 s."""
    prior = mission_map(parse_mission(mission))
    flat, cells = prior.flat, prior.grid.cells_xy  # flat order: x fastest
    traj = PlanFile.model_validate(plan_body).trajectory()
    xy, v = traj.position(np.array([16.0]))[0], traj.velocity(np.array([16.0]))[0]
    ahead = xy + 10.0 * v / np.linalg.norm(v)
    candidates = (flat > 0.25 * flat.max()) & (flat < 0.9 * flat.max())
    d2 = np.where(candidates, np.sum((cells - ahead) ** 2, axis=1), np.inf)
    return cells[np.argmin(d2)], cells


@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_adaptive_flight_replans_from_the_scans_and_finds_the_target(tmp_path, db_url) -> None:
    mission = small_mission()
    # a camera seeing 30 m (the map's model is the same sensor): with scenario 2's 20 m, an
    # offline run of this loop put the peak on the target in only ~90 % of the seeds
    mission["sensor"]["range_max_m"] = SENSOR_RANGE_M
    with _service(tmp_path, db_url) as svc, httpx.Client(base_url=svc.url, headers=AUTH, timeout=60) as c:
        mid = c.post(f"{API}/missions", json=mission).json()["id"]
        assert wait_job(c, c.post(f"{API}/missions/{mid}/plan").json()["id"])["status"] == "succeeded"
        plan_body = c.get(f"{API}/missions/{mid}/plan").json()
        target, cells = _hidden_target(mission, plan_body)
        with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=11, params=M100_SPEED["px4"]) as fake:
            vid = c.post(f"{API}/vehicles", json={"url": fake.url}).json()["id"]
            assert wait_until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], timeout_s=10)

            bad = [({"adaptive": False, "replan": {"period_s": 2.0}}, "add \"adaptive\": true"),
                   ({"adaptive": True, "replan": {"period_s": 0.1}}, "period_s"),
                   ({"adaptive": True, "replan": {"lead_s": 1.0, "horizon_s": 5.0}}, "horizon_s"),
                   ({"adaptive": True, "replan": {"period_s": 2.0, "min_interval_s": 3.0}}, "min_interval_s"),
                   ({"adaptive": True, "replan": {"window_segments": 0}}, "window_segments"),
                   ({"adaptive": True, "replan": {"objective": "entropy"}}, "objective")]
            for extra, named in bad:
                refused = c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid, **extra})
                assert refused.status_code == 422 and named in refused.json()["detail"], (extra, refused.text)
            assert c.get(f"{API}/flights").json()["items"] == []

            # the evaluation cap, not the clock, ends each replan (0.5 s still fits the 2 s lead at 3x),
            # so a busy machine flies the same replans
            replan = {"period_s": 3.0, "lead_s": 2.0, "time_budget_s": 0.5, "max_evaluations": 60}
            meter = StallMeter().start()
            started = c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE,
                                                     "adaptive": True, "replan": replan})
            assert started.status_code == 201, started.text
            fid = started.json()["id"]
            settings = started.json()["adaptive"]["settings"]
            assert settings["period_s"] == 3.0
            assert (settings["window_segments"], settings["objective"]) == (4, "frames")  # the window replan
            camera = SimulatedCamera(CameraSpec(range_max_m=SENSOR_RANGE_M), target, np.random.default_rng(5), circles=[(100.0, 110.0, 30.0)])
            stop, posted = threading.Event(), []
            cam = threading.Thread(target=_camera, args=(svc.url, mid, vid, fid, camera, cells, stop, posted),
                                   daemon=True)
            cam.start()
            try:
                live = _replans_on_the_stream(svc.url, mid, fid)
                assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"] not in
                                  ("starting", "running", "holding"), timeout_s=90, interval_s=0.25)
            finally:
                meter.stop()
                stop.set()
                cam.join(timeout=30)
            flight = c.get(f"{API}/flights/{fid}").json()
            peak = c.get(f"{API}/missions/{mid}/map").json()["peak"]
        assert flight["status"] == "succeeded", flight["message"]
        assert live["phase"] == "plan" and live["replans"] >= 1 and live["replans_accepted"] >= 1, live
        assert len(posted) > 20 and set(posted) == {201}, sorted(set(posted))

        report = flight["report"]
        stream = report["adaptive"]["stream"]
        assert stream["ticks"] > 0.5 * RATE_HZ * 30.0 / TIME_SCALE, stream
        # The stream's timing; a miss that a gap the meter measured explains is flown again
        # (sitl_fixtures/stalls.py). An overrun is a tick more than a period late; a gap of g
        # stretches one tick interval to a period plus g.
        period_s = 1.0 / RATE_HZ
        overruns = [e for e in report["events"] if e["kind"] == "stream_overrun"]  # when, in which phase
        meter.check_timing("stream overruns", report["stream_overruns"], at_most=0, explain_s=period_s,
                           detail={**stream, "overruns": overruns})
        meter.check_timing("tick interval p99 (s)", stream["interval_p99_s"], below=1.5 * period_s,
                           explain_s=0.5 * period_s, detail=stream)
        meter.check_timing("late ticks during a replan", stream["late_during_replan"], at_most=1,
                           explain_s=stream["late_threshold_s"] - period_s, detail=stream)
        replans = flight["adaptive"]["replans"]
        accepted = [r for r in replans if r["accepted"]]
        assert len(replans) >= 3 and len(accepted) >= 2, [(r["reason"], r["message"]) for r in replans]
        print(f"\nstream {stream}; replans {len(replans)} ({len(accepted)} accepted), wall s "
              f"{sorted(round(r['record']['wall_s'], 3) for r in replans)}, state gaps m "
              f"{[round(r['record']['state_gap_m'] or -1, 2) for r in replans]}")
        assert [r["seq"] for r in replans] == list(range(1, len(replans) + 1))
        for r in accepted:
            rec = r["record"]
            assert r["certified"] and rec["certificate"]["violations"] == []
            assert rec["certificate"]["speed_max_m_s"] <= 17.0 * (1 + 1e-9)
            assert r["join_mode"] == "plan" and rec["state_gap_m"] < 5.0  # the fake tracks the plan
            assert rec["join_position_error_m"] < 1e-6 and rec["join_velocity_error_m_s"] < 1e-6
            assert rec["stream_step_m"] < 1e-6 and rec["stream_step_m_s"] < 1e-6  # continuous at the join
            assert r["j_after"] < r["j_before"] and r["elapsed_s"] > 0.0
            assert r["join_time_s"] == pytest.approx(rec["now_s"] + 2.0)
        pieces = report["adaptive"]["pieces"]
        assert [p["start_s"] for p in pieces] == [0.0] + [r["join_time_s"] for r in accepted]
        assert report["adaptive"]["replans"] == len(replans)
        # within two cells (20 m a side, 10 m cells) of the target: a camera 30 m about the peak sees it.
        # How many frames the camera thread (on the wall clock) gets in depends on the machine's load;
        # on a loaded CI machine the peak once ended two cells off in each direction, on a quiet one
        # on the target's cell or beside it
        spacing_m = 200.0 / (mission["planner"]["grid_points"] - 1)
        off_cells = np.abs(np.asarray(peak["position_m"]) - target) / spacing_m
        assert off_cells.max() <= 2.0 + 1e-9, (peak, target)
        assert math.dist(peak["position_m"], target) < SENSOR_RANGE_M, (peak, target)
        assert report["adaptive"]["map_peak"]["position_m"] == peak["position_m"]

    with _service(tmp_path, db_url) as svc:  # a restart keeps the replans
        again = httpx.get(f"{svc.url}{API}/flights/{fid}", timeout=30).json()
    assert again["adaptive"]["replans"] == replans
