"""Shared constants and helpers of the link tests (imported as ``link_support``)."""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from planner import PlanFile, Trajectory, load_plan, parse_mission, plan_mission, save_plan

TIME_SCALE = 12.0
RATE_HZ = 60.0  # 5 Hz of plan time at TIME_SCALE 12
# Flights held to a tracking bound fly slower: at 12x, 10 ms of scheduling delay on a busy
# machine (the suite runs on several xdist workers) is 120 ms of plan time without a fresh
# setpoint, 1.8 m at 15 m/s; at 4x it is 0.6 m.
TRACKING_TIME_SCALE = 4.0
TRACKING_RATE_HZ = 20.0  # 5 Hz of plan time at TRACKING_TIME_SCALE
ALTITUDE_M = 20.0
SCENARIO_PLAN = Path(__file__).resolve().parents[1] / "data" / "detection-2-beta.plan.json"
# the hand-made degree-4 bend from (5, 100) to (195, 100) around the obstacle at (100, 110)
BEND_CPTS = [[5, 100], [60, 100], [100, 170], [150, 100], [195, 100]]


def bend_plan() -> PlanFile:
    return PlanFile.model_validate({
        "mission": "detection-2", "degree": 4, "duration_s": 30.0, "control_points_m": BEND_CPTS,
        "feasible": True,
        "certificate": {"method": "hand-made test curve", "speed_max_m_s": 17.0, "speed_min_m_s": 0.0},
        "solver": {"status": "hand-made"},
    })


def test_plan() -> PlanFile:
    """The plan the link tests fly: ``$LINK_TEST_PLAN`` if set, else the lead's planned
    scenario-2 plan when it is in the repo, else the hand-made bend."""
    override = os.environ.get("LINK_TEST_PLAN")
    if override:
        return load_plan(override)
    return load_plan(SCENARIO_PLAN) if SCENARIO_PLAN.exists() else bend_plan()


test_plan.__test__ = False  # a helper, not a test

# A short hop near the fakes' home (mission (0, 0), no origin): for the flights whose test is what
# happens around a plan (parameters set and restored, an airborne start, the exit code), not the
# tracking of a long one. 11 m of transit, 10 s of plan at 6 m/s and 8 m of height, where the
# scenario plan has 100 m of transit, 30 s of plan and 15-20 m to climb and to land from.
HOP_ALTITUDE_M = 8.0
HOP_MISSION: dict[str, Any] = {
    "name": "hop",
    "area": {"x_min_m": 0, "x_max_m": 200, "y_min_m": 0, "y_max_m": 200},
    "flight_altitude_m": HOP_ALTITUDE_M,
    "obstacles": [{"kind": "circle", "center_m": [100, 110], "radius_m": 30}],
    "vehicle": {"preset": "dji-matrice-100"},
    "sensor": {"fov_deg": 120, "range_min_m": 0, "range_max_m": 20, "shape_alpha": 3, "false_alarm_ratio": 0.1},
    "target": {"kind": "beta", "center_m": [165, 165], "extent_m": [70, 70], "alpha": 3},
    "start": {"position_m": [5, 10], "heading_deg": 90},
    "goal": {"position_m": [65, 10]},
    "duration_s": 10,
    "planner": {"objective": "length", "degree": 4},
}


@functools.cache
def hop_plan() -> PlanFile:
    """The certified plan of :data:`HOP_MISSION` (planned once per process: 0.1 s)."""
    result = plan_mission(parse_mission(HOP_MISSION))
    assert result.success, result.message
    return result.plan


def hop_files(tmp_path: Path) -> tuple[Path, Path]:
    """:func:`hop_plan` and :data:`HOP_MISSION` as files under ``tmp_path``: (plan, mission)."""
    plan_path, mission_path = tmp_path / "hop.plan.json", tmp_path / "hop.mission.json"
    save_plan(hop_plan(), plan_path)
    mission_path.write_text(json.dumps(HOP_MISSION))
    return plan_path, mission_path


def plan_speed_max_m_s(trajectory: Trajectory) -> float:
    """The plan's top speed, sampled at 1001 points: what a stall lets it run ahead at."""
    return float(trajectory.speed(np.linspace(0.0, trajectory.duration_s, 1001)).max())


def read_json(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())


class CaptureTransport:
    """A transport that keeps what is sent (for codec-only tests)."""

    description = "capture"

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def send_bytes(self, data: bytes) -> None:
        self.packets.append(data)

    def recv_bytes(self, timeout_s: float) -> bytes:
        return b""

    def close(self) -> None:
        pass
