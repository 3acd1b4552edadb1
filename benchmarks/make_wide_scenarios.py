"""Write the wide-area scenarios shipped in gcs/scenarios/wide/ (run once; the files are committed).

Missions at the scale crews search: 1-4 km², 10-30 minutes, a quadcopter at 10 m/s and 50 m
with a camera that sees 40 m ahead. Grid spacing about 20 m (half the camera's range) and a
time sample every 2 s (20 m of path), so J measures what the camera can see.

    .venv/bin/python -m benchmarks.make_wide_scenarios
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "gcs" / "scenarios" / "wide"
SPEED_M_S = 10.0
SAMPLE_S = 2.0
CELL_M = 20.0


def _mission(name: str, width_m: float, height_m: float, minutes: float, target: dict) -> dict:
    duration_s = 60.0 * minutes
    grid = int(math.ceil(max(width_m, height_m) / CELL_M)) + 1
    return {
        "name": name,
        "frame": {"origin": {"lat_deg": 45.0, "lon_deg": 7.0, "alt_m": 0.0}},
        "area": {"x_min_m": 0, "x_max_m": width_m, "y_min_m": 0, "y_max_m": height_m},
        "flight_altitude_m": 50,
        "obstacles": [],
        "safety_distance_m": 2.0,
        "vehicle": {"v_min_m_s": 0.0, "v_max_m_s": SPEED_M_S, "turn_rate_max_deg_s": 45.0},
        "sensor": {"fov_deg": 90, "range_min_m": 0, "range_max_m": 40, "shape_alpha": 3,
                   "false_alarm_ratio": 0.1},
        "target": target,
        "start": {"position_m": [20.0, 20.0], "heading_deg": 45.0},
        "duration_s": duration_s,
        "planner": {"degree": "auto", "segments": "auto", "grid_points": grid,
                    "time_samples": int(duration_s / SAMPLE_S) + 1, "time_budget_s": 60},
    }


def _two_blobs(width_m: float, height_m: float, grid: int) -> list[list[float]]:
    x = np.linspace(0.0, width_m, grid)
    y = np.linspace(0.0, height_m, grid)
    xx, yy = np.meshgrid(x, y)  # (ny, nx), y rows from y_min
    blob = lambda cx, cy, s: np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s**2))  # noqa: E731
    values = 0.6 * blob(0.3 * width_m, 0.7 * height_m, 120.0) + 0.4 * blob(0.75 * width_m, 0.3 * height_m, 150.0)
    return np.round(values / values.max(), 6).tolist()


def scenarios() -> dict[str, dict]:
    out = {
        "wide-1km-beta-10min": _mission("wide-1km-beta-10min", 1000, 1000, 10,
                                        {"kind": "beta_area", "mode_m": [600, 650], "alpha": [3, 3]}),
        "wide-2km-beta-20min": _mission("wide-2km-beta-20min", 2000, 1000, 20,
                                        {"kind": "beta_area", "mode_m": [1300, 600], "alpha": [3, 3]}),
        "wide-4km2-beta-30min": _mission("wide-4km2-beta-30min", 2000, 2000, 30,
                                         {"kind": "beta_area", "mode_m": [1200, 1300], "alpha": [2.5, 2.5]}),
    }
    two = _mission("wide-1.5km-grid-15min", 1500, 1000, 15, {"kind": "grid", "values": []})
    two["target"]["values"] = _two_blobs(1500, 1000, two["planner"]["grid_points"])
    out[two["name"]] = two
    uniform = _mission("wide-1km-uniform-10min", 1000, 1000, 10, {"kind": "grid", "values": []})
    n = uniform["planner"]["grid_points"]
    uniform["target"]["values"] = [[1.0] * n for _ in range(n)]
    out[uniform["name"]] = uniform
    return out


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, mission in scenarios().items():
        (OUT / f"{name}.json").write_text(json.dumps(mission, indent=1) + "\n")
        print("wrote", OUT / f"{name}.json")


if __name__ == "__main__":
    main()
