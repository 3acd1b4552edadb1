"""A plan file's certificate recomputed against its mission (``planner.recheck_plan``) and
``gcs fly`` refusing a file whose claims the curves do not hold."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from gcs.cli import main
from planner import load_mission, load_plan, recheck_plan

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "tests" / "data" / "detection-2-beta.plan.json"
MISSION = ROOT / "gcs" / "scenarios" / "detection-2-beta.json"  # the mission the plan was made for
STOCK = ROOT / "gcs" / "scenarios" / "detection-2-beta-stock.json"  # v_max 7 m/s, safety distance 2 m


def test_the_planner_s_own_certificate_is_recomputed_exactly() -> None:
    plan = load_plan(PLAN)
    check = recheck_plan(load_mission(MISSION), plan)
    assert check.ok and check.violations == () and check.differences == ()
    claimed, true = plan.certificate, check.certificate
    np.testing.assert_allclose(true.speed_max_m_s, claimed.speed_max_m_s, rtol=1e-9)
    np.testing.assert_allclose(true.speed_min_m_s, claimed.speed_min_m_s, rtol=1e-9)
    np.testing.assert_allclose(true.turn_rate_max_deg_s, claimed.turn_rate_max_deg_s, rtol=1e-6)
    np.testing.assert_allclose(true.clearance_min_m, claimed.clearance_min_m, rtol=1e-9)
    assert true.in_area is True and "recomputed" in true.method


def test_a_claim_better_than_the_curves_is_named_with_both_values() -> None:
    plan = load_plan(PLAN)
    edited = plan.model_copy(update={"certificate": plan.certificate.model_copy(
        update={"speed_max_m_s": 9.0, "clearance_min_m": 5.0, "turn_rate_max_deg_s": 10.0})})
    check = recheck_plan(load_mission(MISSION), edited)
    assert check.feasible and not check.ok
    text = "; ".join(check.differences)
    assert "speed_max 9.000 m/s, the curves reach 14.802 m/s" in text
    assert "clearance 5.000 m, the curves come within 1.005 m" in text
    assert "turn rate <= 10.00 deg/s" in text
    # a looser claim (a larger top speed, a smaller clearance) is no difference
    loose = plan.model_copy(update={"certificate": plan.certificate.model_copy(
        update={"speed_max_m_s": 20.0, "clearance_min_m": 0.5})})
    assert recheck_plan(load_mission(MISSION), loose).ok


def test_feasible_true_for_a_plan_beyond_the_mission_s_limits_is_a_difference() -> None:
    check = recheck_plan(load_mission(STOCK), load_plan(PLAN))
    assert not check.feasible
    assert any("exceeds v_max 7.0 m/s" in v for v in check.violations)
    assert any("below safety_distance_m 2.0 m" in v for v in check.violations)
    assert check.differences[0].startswith("the file says feasible: true, but the curves break")


def _fly(plan_path: Path, mission_path: Path, tmp_path: Path, *extra: str):
    # nothing listens on the port: a refusal must come before any connection is tried
    return CliRunner().invoke(main, ["fly", str(plan_path), "--mission", str(mission_path),
                                     "--connect", "udpout:127.0.0.1:9", "--connect-timeout", "0.5",
                                     "--log-dir", str(tmp_path / "logs"), *extra])


def test_gcs_fly_refuses_a_plan_file_edited_to_claim_feasible(tmp_path) -> None:
    body = json.loads(PLAN.read_text())
    # twice as fast: the same path in half the time breaks the mission's v_max (17 m/s) ...
    body["duration_s"] = body["duration_s"] / 2.0
    # ... and the file still claims its old certificate and feasible: true
    edited = tmp_path / "edited.plan.json"
    edited.write_text(json.dumps(body))
    result = _fly(edited, MISSION, tmp_path)
    assert result.exit_code == 2, result.output
    assert "does not hold what it claims" in result.output
    assert "the file says feasible: true" in result.output and "exceeds v_max 17.0 m/s" in result.output
    assert not (tmp_path / "logs").exists()  # refused before a log was opened

    result = _fly(edited, MISSION, tmp_path, "--allow-uncertified")  # the flag never covers a false claim
    assert result.exit_code == 2 and "does not hold what it claims" in result.output


def test_gcs_fly_refuses_an_honest_plan_that_breaks_another_mission_s_limits(tmp_path) -> None:
    body = json.loads(PLAN.read_text())
    body["feasible"], body["certificate"]["violations"] = False, ["checked elsewhere"]
    body["message"] = "infeasible"
    honest = tmp_path / "honest.plan.json"
    honest.write_text(json.dumps(body))
    result = _fly(honest, STOCK, tmp_path)
    assert result.exit_code == 2 and "is not certified feasible" in result.output


def test_a_composite_plan_is_rechecked_segment_by_segment() -> None:
    from planner import PlanFile
    from planner.curves import bernstein

    plan = load_plan(PLAN)
    cpts = np.asarray(plan.control_points_m)
    left, right = bernstein.split(cpts, 0.5)
    half = plan.duration_s / 2.0
    composite = PlanFile.model_validate({
        **plan.model_dump(exclude={"degree", "control_points_m", "version"}), "version": 2,
        "segments": [{"degree": len(c) - 1, "duration_s": half, "control_points_m": c.tolist()} for c in (left, right)],
    })
    check = recheck_plan(load_mission(MISSION), composite)
    assert check.ok, check.differences
    assert "each of 2 segments" in check.certificate.method
    assert check.certificate.speed_max_m_s <= plan.certificate.speed_max_m_s * (1 + 1e-9)
