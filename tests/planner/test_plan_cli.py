"""`gcs plan`: the real console script, its files and its exit codes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


def gcs(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("gcs", path=str(Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "gcs.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)


def test_feasible_plan_writes_plan_and_picture(tmp_path: Path) -> None:
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    proc = gcs("plan", str(SCENARIOS / "detection-2-beta.json"), "-o", str(out), "--png", str(png))
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(out.read_text())
    assert plan["feasible"] is True and plan["mission"] == "detection-2-beta"
    assert len(plan["control_points_m"]) == plan["degree"] + 1
    assert set(plan["certificate"]) >= {"method", "speed_max_m_s", "speed_min_m_s", "turn_rate_max_deg_s", "clearance_min_m",
                                       "accel_max_m_s2"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "certified feasible" in proc.stderr
    # scenario 2 samples every 12.75 m of its flight under a 20 m camera: the J of a finer model is said too
    note = next(line for line in proc.stderr.splitlines() if "on a grid that resolves the camera" in line)
    assert "(5 m nodes, 4.25 m between samples;" in note
    resolved = float(note.split(": J ")[1].split()[0])
    assert abs(resolved - plan["objective"]) < 0.01  # the thesis's grid is fine enough: 0.6594 against 0.6603


def test_infeasible_mission_exits_1_and_names_the_limit(tmp_path: Path) -> None:
    mission = json.loads((SCENARIOS / "obstacle-1-n4.json").read_text())
    mission["duration_s"] = 4.0  # 190 m in 4 s needs ~48 m/s; the vehicle flies 17 m/s
    path = tmp_path / "fast.json"
    path.write_text(json.dumps(mission))
    out = tmp_path / "plan.json"
    proc = gcs("plan", str(path), "-o", str(out), "--quiet")
    assert proc.returncode == 1, proc.stderr
    plan = json.loads(out.read_text())
    assert plan["feasible"] is False
    assert any("v_max" in v for v in plan["certificate"]["violations"])
    assert "infeasible" in proc.stderr


@pytest.mark.parametrize("content, needle", [
    ("{broken", "not valid JSON"),
    (json.dumps({"name": "x"}), "area: Field required"),
])
def test_rejected_mission_exits_2_without_traceback(tmp_path: Path, content: str, needle: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    proc = gcs("plan", str(path))
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_file_exits_2(tmp_path: Path) -> None:
    proc = gcs("plan", str(tmp_path / "nope.json"))
    assert proc.returncode == 2 and "cannot read" in proc.stderr
