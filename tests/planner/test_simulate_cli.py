"""`gcs simulate`: Monte Carlo from the command line, on a real plan of scenario 2."""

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
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def plan_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "plan.json"
    proc = gcs("plan", str(SCENARIOS / "detection-2-beta.json"), "-o", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


def test_ideal_sensor_puts_every_peak_on_the_target(plan_path: Path, tmp_path: Path) -> None:
    out, png = tmp_path / "result.json", tmp_path / "result.png"
    proc = gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--runs", "300",
               "--p-detect", "1", "--p-false", "0", "--seed", "3", "--target", "centre", "-o", str(out),
               "--png", str(png))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result["runs"] == 300
    assert result["peak_on_target_share"] == 1.0
    assert result["peak_within_one_cell_share"] == 1.0
    assert 0.0 < result["peak_probability_median"] <= 1.0
    assert len(result["detection_share_by_time"]) == len(result["times_s"]) == 41
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_share_falls_with_a_worse_camera_and_is_reproducible(plan_path: Path, tmp_path: Path) -> None:
    shares = []
    for pd, pf in (("0.9", "0.1"), ("0.5", "0.3")):
        out = tmp_path / f"r{pd}.json"
        proc = gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--runs", "300",
                   "--p-detect", pd, "--p-false", pf, "--seed", "7", "-o", str(out))
        assert proc.returncode == 0, proc.stderr
        shares.append(json.loads(out.read_text())["peak_on_target_share"])
    assert shares[0] > shares[1]
    again = tmp_path / "again.json"
    gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--runs", "300",
        "--p-detect", "0.9", "--p-false", "0.1", "--seed", "7", "-o", str(again))
    assert json.loads(again.read_text())["peak_on_target_share"] == shares[0]


def test_bad_target_is_a_clear_error(plan_path: Path) -> None:
    proc = gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--target", "abc")
    assert proc.returncode == 2
    assert "expected X,Y" in proc.stderr


def test_the_target_is_drawn_from_the_prior_unless_centre_is_asked(plan_path: Path, tmp_path: Path) -> None:
    drawn, centre = tmp_path / "drawn.json", tmp_path / "centre.json"
    for out, extra in ((drawn, ()), (centre, ("--target", "centre"))):
        proc = gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--runs", "50",
                   "--seed", "2", "-o", str(out), *extra)
        assert proc.returncode == 0, proc.stderr
    assert json.loads(drawn.read_text())["target_m"] is None  # a new target from the prior in every run
    assert json.loads(centre.read_text())["target_m"] == [165.0, 165.0]  # the Beta prior's centre
