"""Small team missions for the default suite (a few seconds of planning at most)."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
TEAM_SCENARIOS = ROOT / "gcs" / "scenarios" / "team"


def team_data(name: str = "team-3-detection-2") -> dict[str, Any]:
    return json.loads((TEAM_SCENARIOS / f"{name}.json").read_text())


def small_team(size: int = 2, *, budget_s: float = 3.0) -> dict[str, Any]:
    """Scenario 2's area with ``size`` vehicles, a coarse grid and one degree-4 curve each."""
    d = copy.deepcopy(team_data())
    d["name"] = f"team-{size}-small"
    d["team"]["vehicles"] = d["team"]["vehicles"][:size]
    d["planner"] = {"degree": 4, "elevation_degree": 40, "grid_points": 21, "time_samples": 31,
                    "initial_guess": "straight", "time_budget_s": budget_s}
    return d
