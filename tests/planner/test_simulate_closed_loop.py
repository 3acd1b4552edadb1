"""`gcs simulate --closed-loop`: the `compare` object of RESULT.json, reproducible, from a real plan."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from planner.evaluation import RunOutcome, paired_margin, summarise, wilson_interval

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"
FIGURES = {"detected_share", "detected_share_ci95", "time_to_detection_median_s", "time_to_detection_p90_s",
           "false_detections_mean"}


def gcs(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("gcs", path=str(Path(sys.executable).parent))
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def plan_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cl") / "plan.json"
    proc = gcs("plan", str(SCENARIOS / "detection-2-beta.json"), "-o", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


RUNS = 2  # each closed-loop run replans over the whole flight (a few s of CPU): the schema needs two,
# and two split over two processes give one each
# a replan due every 10 s of the 30 s flight, not every 4 s (the default): two or three replans a run
# where six take 2.5 s of CPU, and still replans to count, time and reproduce
REPLAN_EVERY_S = 10.0


@pytest.fixture(scope="module")
def replan_settings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cl-settings") / "replan.json"
    path.write_text(json.dumps({"period_s": REPLAN_EVERY_S}))
    return path


def simulate(plan_path: Path, out: Path, settings: Path, *extra: str) -> dict:
    proc = gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--runs", str(RUNS),
               "--target", "prior", "--seed", "5", "--closed-loop", "--replan-settings", str(settings),
               "-o", str(out), *extra)
    assert proc.returncode == 0, proc.stderr
    assert "closed_loop" in proc.stdout
    return json.loads(out.read_text())


def test_compare_schema_and_reproducibility(plan_path: Path, tmp_path: Path, replan_settings: Path) -> None:
    result = simulate(plan_path, tmp_path / "a.json", replan_settings)
    compare = result["compare"]
    for policy in ("closed_loop", "open_loop", "pattern"):
        block = compare[policy]
        assert FIGURES <= set(block)
        assert block["runs"] == RUNS
        lo, hi = block["detected_share_ci95"]
        assert 0.0 <= lo <= block["detected_share"] <= hi <= 1.0
        assert block["false_detections_mean"] >= 0.0
        for key in ("time_to_detection_median_s", "time_to_detection_p90_s"):
            assert block[key] is None or 0.0 <= block[key] <= 30.0
    for policy in ("open_loop", "pattern"):  # exact shares of the fixed paths
        assert 0.0 <= compare[policy]["detected_share_expected"] <= 1.0
    assert "detected_share_expected" not in compare["closed_loop"]
    closed = compare["closed_loop"]
    assert closed["replans_per_run_mean"] >= 1.0 and closed["replan_time_p95_s"] > 0.0
    assert set(compare["margins"]) == {"closed_minus_open", "open_minus_pattern"}
    # the same seed gives the same figures, also when the runs are split over two processes
    again = simulate(plan_path, tmp_path / "b.json", replan_settings, "--workers", "2")["compare"]
    for policy in ("closed_loop", "open_loop", "pattern"):
        for key in FIGURES:
            assert again[policy][key] == compare[policy][key]


def test_bad_replan_settings_are_named(plan_path: Path, tmp_path: Path) -> None:
    bad = tmp_path / "settings.json"
    bad.write_text(json.dumps({"period_s": 2.0, "horizn_s": 5}))
    proc = gcs("simulate", str(SCENARIOS / "detection-2-beta.json"), str(plan_path), "--runs", "2",
               "--closed-loop", "--replan-settings", str(bad))
    assert proc.returncode == 2
    assert "horizn_s" in proc.stderr and "unknown replan setting" in proc.stderr


def test_summary_figures_by_hand() -> None:
    runs = [RunOutcome(3.0, 1), RunOutcome(math.nan, 0), RunOutcome(1.0, 2), RunOutcome(2.0, 5)]
    s = summarise(runs, duration_s=30.0)
    assert s["detected_share"] == 0.75 and s["false_detections_mean"] == 2.0
    assert s["time_to_detection_median_s"] == 2.0
    assert s["time_to_detection_p90_s"] == pytest.approx(2.8)
    lo, hi = wilson_interval(3, 4)
    assert lo == pytest.approx(0.30064, abs=1e-4) and hi == pytest.approx(0.95441, abs=1e-4)
    m = paired_margin(runs, [RunOutcome(math.nan, 0)] * 2 + [RunOutcome(1.0, 0)] * 2)
    assert m["detected_share_difference"] == 0.25
    assert m["runs_only_first"] == 1 and m["runs_only_second"] == 0


def test_closed_loop_flies_a_composite_plan(tmp_path: Path, replan_settings: Path) -> None:
    """A plan file v2 (two C2-joined segments) is flown by all three policies, like a v1 plan."""
    mission = json.loads((SCENARIOS / "detection-2-beta.json").read_text())
    mission["planner"].update({"segments": 2, "grid_points": 21, "time_samples": 21, "elevation_degree": 20,
                               "time_budget_s": 5.0})
    mission_path = tmp_path / "mission.json"
    mission_path.write_text(json.dumps(mission))
    plan = tmp_path / "plan.json"
    proc = gcs("plan", str(mission_path), "-o", str(plan), "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(plan.read_text())["segments"]) == 2
    proc = gcs("simulate", str(mission_path), str(plan), "--runs", "2", "--target", "prior", "--seed", "5",
               "--closed-loop", "--replan-settings", str(replan_settings), "-o", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stderr
    compare = json.loads((tmp_path / "r.json").read_text())["compare"]
    assert compare["closed_loop"]["runs"] == 2 and compare["open_loop"]["runs"] == 2


def test_expected_share_is_the_simulated_share_of_many_runs() -> None:
    """``detected_share_expected`` (the undetected-mass recursion) against 100 000 simulated moving targets.

    The targets start on the plan's path at 20 s, where a target held still
    would be seen for sure: the share then depends on the walk.
    """
    import numpy as np

    from estimator.correction import footprints
    from estimator.measurement import RandomWalk
    from estimator.motion import steps_at
    from planner.evaluation import CompareSetup, expected_shares
    from planner.formats import load_mission
    from planner.planning import plan_mission
    from planner.program import build_context
    from planner.replanning import ReplanSettings

    mission = load_mission(SCENARIOS / "detection-3-unknown-tf30-ks41.json")
    plan = plan_mission(mission).plan
    ctx = build_context(mission)
    start = ctx.grid.cells_xy[ctx.grid.cell_index(plan.trajectory().position(np.array([20.0]))[0])]
    setup = CompareSetup(mission=mission, plan_pieces=tuple(plan.pieces()), settings=ReplanSettings(),
                         target_xy_m=(float(start[0]), float(start[1])))
    want = expected_shares(setup)["open_loop"]
    # the simulator's law, written out apart: targets walk, a frame detects with p_D at the target's cell
    times = np.linspace(0.0, 30.0, mission.planner.time_samples)
    traj = plan.trajectory()
    psi = traj.heading_psi(times)
    psi[0] = mission.start_psi_rad
    prints = footprints(ctx.sensor, ctx.obstacles, ctx.grid, traj.position(times), psi)
    rng = np.random.default_rng(2024)
    runs = 100_000
    cells = np.full(runs, ctx.grid.cell_index(start))
    walk = RandomWalk(ctx.free)
    found = np.zeros(runs, dtype=bool)
    for fp, steps in zip(prints, steps_at(times, dx_m=ctx.grid.dx_m, speed_max_m_s=5.0), strict=True):
        cells = walk.step(cells, rng, steps=int(steps))
        p_d = np.zeros(ctx.grid.size)
        p_d[fp.cells] = fp.p_d
        found |= rng.random(runs) < p_d[cells]
    share = found.mean()
    sigma = math.sqrt(want * (1 - want) / runs)
    assert abs(share - want) < 4 * sigma, (share, want)
    assert 0.2 < want < 0.8  # a still target there would be found for sure, one far away never
