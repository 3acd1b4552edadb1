"""End to end through HTTP only: ``gcs serve`` (real uvicorn on 127.0.0.1, a real SQLite
file) driven by httpx with the calls of ``gcs demo``, on the fake PX4 autopilot with its
simulated camera: realistic p_D (the sensor model's r) and p_F = 0.1 p_D, seeded."""

from __future__ import annotations

import numpy as np
from service_helpers import TOKEN

from gcs.api.server import ServiceProcess
from gcs.cli.demo_cmd import scenario_mission
from gcs.demo_flow import run_demo
from sitl_fixtures import CameraSpec, FakeAutopilot, SimulatedCamera

TIME_SCALE = 3.0
SEED = 0


def test_demo_flow_finds_the_hidden_target(tmp_path):
    mission = scenario_mission()
    s = mission["sensor"]
    spec = CameraSpec(fov_deg=s["fov_deg"], range_min_m=s["range_min_m"], range_max_m=s["range_max_m"],
                      shape_alpha=s["shape_alpha"], false_alarm_ratio=s["false_alarm_ratio"])
    circles = [(*o["center_m"], o["radius_m"]) for o in mission["obstacles"]]
    lines: list[str] = []
    service = ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                             log_path=tmp_path / "service.log")
    with service, FakeAutopilot(flavor="px4", listen="udpin:127.0.0.1:0", time_scale=TIME_SCALE, ready_after_s=2.0,
                                seed=SEED) as fake:
        host, port = fake.address
        result = run_demo(
            service.url, token=TOKEN, mission=mission, vehicle_url=f"udpout:{host}:{port}", fake=fake,
            camera_factory=lambda target: SimulatedCamera(spec, target, np.random.default_rng(SEED + 1),
                                                          circles=circles),
            seed=SEED, time_scale=TIME_SCALE, out_dir=tmp_path / "out", echo=lines.append,
        )
    assert result.plan["feasible"] and result.plan["objective"] < 0.7
    assert result.flight["status"] == "succeeded", result.flight["message"]
    assert result.flight["message"].startswith("completed: "), result.flight["message"]
    tracking = result.flight["report"]["tracking"]
    assert tracking is not None and tracking["p95_m"] < 3.0, result.flight["report"]
    assert result.scans >= 40 and result.detections > 0
    assert result.found, "\n".join(lines)
    assert result.map["scans"] == result.scans
    for picture in result.pictures.values():
        assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any(line.startswith("[plan] J = ") for line in lines)
