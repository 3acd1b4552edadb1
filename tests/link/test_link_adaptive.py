"""``gcs fly --adaptive`` on the fake autopilot with its simulated camera: the map replans the flight.

The camera rides on the fake vehicle (its true pose), looks for a hidden target
placed ahead of the plan, and appends its frames to a JSON-lines file; the
flight reads them, updates the map and replans in flight. Checked: replans
happen, each accepted one certified and continuous at its join, the flight
completes on the spliced plan, and the map's peak ends on the hidden target.
"""

from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest
from click.testing import CliRunner
from link_support import RATE_HZ, test_plan

from gcs.cli import main
from planner import save_plan
from sitl_fixtures import CameraSpec, SimulatedCamera

TIME_SCALE = 4.0  # slower than the other link tests: a replan (~50 ms wall) must finish inside its lead
SENSOR_RANGE_M = 30.0
MISSION = {
    "area": {"x_min_m": 0, "x_max_m": 200, "y_min_m": 0, "y_max_m": 200},
    "flight_altitude_m": 15,
    "obstacles": [{"kind": "circle", "center_m": [100, 110], "radius_m": 30}],
    "vehicle": {"preset": "dji-matrice-100"},
    # a camera seeing 30 m (the map's model is the same sensor), as in the service's adaptive test:
    # with 20 m the map's peak missed the target in about one seed in ten
    "sensor": {"fov_deg": 120, "range_min_m": 0, "range_max_m": SENSOR_RANGE_M, "shape_alpha": 3,
               "false_alarm_ratio": 0.1},
    "target": {"kind": "beta", "center_m": [165, 165], "extent_m": [70, 70], "alpha": 3},
    "start": {"position_m": [5, 100], "heading_deg": 90},
    "goal": {"position_m": [195, 100]},
    "duration_s": 30,
}


def _camera_loop(fake, camera, cells, path, stop: threading.Event, period_s: float) -> None:
    """Frames every ``period_s`` simulated seconds from the vehicle's true pose, appended as JSON lines."""
    last = -math.inf
    with path.open("a") as fh:
        while not stop.wait(0.01):
            truth = fake.state
            if truth.time_s - last < period_s:
                continue
            last = truth.time_s
            pos = (float(truth.position_ned_m[1]), float(truth.position_ned_m[0]))
            psi = math.pi / 2.0 - truth.yaw_rad
            frame = camera.observe(pos, psi, cells, time_s=truth.time_s)
            fh.write(json.dumps({"vehicle": {"position_m": pos, "heading_deg": math.degrees(truth.yaw_rad) % 360},
                                 "detections": frame.detections.tolist()}) + "\n")
            fh.flush()


def test_adaptive_flight_replans_and_finds_the_target(make_fake, tmp_path) -> None:
    fake = make_fake("px4", time_scale=TIME_SCALE, params={"MPC_XY_VEL_MAX": 17.0})
    plan = test_plan()
    plan_path, mission_path = tmp_path / "plan.json", tmp_path / "mission.json"
    save_plan(plan, plan_path)
    mission_path.write_text(json.dumps({**MISSION, "name": plan.mission}))
    # the hidden target: a grid node 10 m ahead of the plan at 16 s, inside the prior's mass
    traj = plan.trajectory()
    xy, v = traj.position(np.array([16.0]))[0], traj.velocity(np.array([16.0]))[0]
    ahead = xy + 10.0 * v / np.linalg.norm(v)
    axis = np.linspace(0.0, 200.0, 41)
    cells = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)  # x fastest: the map's flat order
    target = cells[np.argmin(np.sum((cells - ahead) ** 2, axis=1))]
    camera = SimulatedCamera(CameraSpec(range_max_m=SENSOR_RANGE_M), target, np.random.default_rng(3), circles=[(100.0, 110.0, 30.0)])
    scans = tmp_path / "scans.jsonl"
    settings = tmp_path / "replan.json"
    # the evaluation cap, not the clock, ends each replan (0.5 s wall fits the 2 s lead at 4x), so a
    # busy machine flies the same replans
    settings.write_text(json.dumps({"period_s": 3.0, "lead_s": 2.0, "time_budget_s": 0.5, "max_evaluations": 60}))
    stop = threading.Event()
    cam = threading.Thread(target=_camera_loop, args=(fake, camera, cells, scans, stop, 0.25), daemon=True)
    cam.start()
    log_dir = tmp_path / "logs"
    try:
        result = CliRunner().invoke(main, [
            "fly", str(plan_path), "--mission", str(mission_path), "--connect", f"udpout:127.0.0.1:{fake.address[1]}",
            "--rate", str(RATE_HZ), "--time-scale", str(TIME_SCALE), "--log-dir", str(log_dir),
            "--adaptive", "--scans", str(scans), "--replan-settings", str(settings),
        ])
    finally:
        stop.set()
        cam.join(5.0)
    assert result.exit_code == 0, result.output
    assert "outcome: completed" in result.output and "replans:" in result.output
    (log,) = log_dir.glob("*.replans.json")
    data = json.loads(log.read_text())
    replans = data["replans"]
    accepted = [r for r in replans if r["accepted"]]
    assert len(replans) >= 3 and len(accepted) >= 2, replans
    for r in accepted:
        assert r["certified"] and r["certificate"]["violations"] == []
        assert r["certificate"]["speed_max_m_s"] <= 17.0 * (1 + 1e-9)
        assert r["join_position_error_m"] < 1e-6 and r["join_velocity_error_m_s"] < 1e-6
        assert r["j_after"] < r["j_before"]
        assert r["elapsed_s"] > 0.0
    starts = [p["start_s"] for p in data["pieces"]]
    assert len(starts) == len(accepted) + 1 and starts == sorted(starts)
    assert data["scans_used"] > 20 and data["scan_errors"] == []
    assert data["replanned_in"] == "a worker process"  # off the setpoint stream's interpreter lock
    # the camera posts on the wall clock, so the peak may sit on the target's cell or one beside it
    off_cells = np.abs(np.asarray(data["map_peak"]["position_m"]) - target) / (axis[1] - axis[0])
    assert off_cells.max() <= 1.0 + 1e-9, (data["map_peak"], target)
    (summary,) = log_dir.glob("*.summary.json")
    tracking = json.loads(summary.read_text())["tracking"]
    assert tracking["p95_m"] < 3.0  # the vehicle followed the spliced plan across every switch


def test_spliced_plan_serves_each_piece_and_refuses_bad_pieces() -> None:
    from gcs.adaptive import SplicedPlan
    from planner import Trajectory

    first = Trajectory([[0.0, 0.0], [8.0, 0.0], [16.0, 8.0]], 16.0)
    tail = first.tail(4.0)
    second = Trajectory(tail.cpts + np.array([0.0, 0.0]), tail.duration_s)
    plan = SplicedPlan(first)
    plan.splice(4.0, second)
    t = np.array([0.0, 2.0, 4.0, 10.0, 16.0])
    np.testing.assert_allclose(plan.position(t), first.position(t), atol=1e-12)
    np.testing.assert_allclose(plan.velocity(t), first.velocity(t), atol=1e-12)
    with pytest.raises(ValueError, match="must start in"):
        plan.splice(2.0, first.tail(2.0))
    with pytest.raises(ValueError, match="must end at the plan's end"):
        plan.splice(6.0, Trajectory([[0.0, 0.0], [1.0, 1.0]], 3.0))


def test_scan_file_reads_complete_lines_and_names_a_bad_one(tmp_path) -> None:
    from gcs.adaptive import ScanFile
    from gcs.scan_body import ScanFormatError, scan_from_body

    path = tmp_path / "scans.jsonl"
    source = ScanFile(path)
    assert source.read_new() == []  # no file yet
    line = {"vehicle": {"position_m": [10.0, 20.0], "heading_deg": 90.0}, "detections": [[12.0, 20.0]]}
    path.write_text(json.dumps(line) + "\n" + '{"vehicle": ')  # the second line is still being written
    (obj,) = source.read_new()
    scan = scan_from_body(obj, time_s=3.0)
    assert scan.time_s == 3.0 and scan.psi_rad == pytest.approx(0.0)
    np.testing.assert_allclose(scan.detections_xy_m, [[12.0, 20.0]])
    with path.open("a") as fh:  # the writer finishes line 2, then writes a broken line 3
        fh.write('{"position_m": [1, 2], "heading_deg": 0}}\nnot json\n[1]\n')
    (obj,) = source.read_new()
    assert obj["vehicle"]["position_m"] == [1, 2]
    assert len(source.errors) == 2
    assert source.errors[0].endswith("line 3: not JSON (Expecting value)")
    assert source.errors[1].endswith("line 4: expected an object")
    with pytest.raises(ScanFormatError, match="vehicle.position_m"):
        scan_from_body({"position_m": [1, 2]}, time_s=0.0)
