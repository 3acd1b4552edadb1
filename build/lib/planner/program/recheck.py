"""A plan file's certificate recomputed against its mission before it flies.

A plan file carries its own ``feasible`` flag and certificate; both are claims, and a file can
be edited, written by another tool or planned for another mission. :func:`recheck_plan`
certifies the file's curves again (:func:`planner.curves.certify_pieces`, the same hull bounds
as the planner) against the mission's limits, obstacles and area, and says where the claims
differ from what holds:

- ``violations``: the limits the curves break, as the planner words them;
- ``differences``: each claim that is better than the recomputed bound (a smaller top speed, a
  larger clearance, ``feasible: true`` for a plan that breaks a limit...), naming both values.

A claim more conservative than the recomputed bound is no difference: a certificate may bound
loosely, never optimistically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.curves.certify import Bounds, certify_pieces
from planner.formats.mission import Mission
from planner.formats.planfile import Certificate, PlanFile
from planner.program.assemble import hull_degree, violations

# relative slack between a claimed bound and the recomputed one: the subdivision stops within
# 1e-6 of the bound, and a plan certified at another hull degree bounds a little differently
CLAIM_RTOL = 1e-3
CLAIM_ATOL = 1e-3


@dataclass(frozen=True)
class PlanCheck:
    """The outcome of :func:`recheck_plan`: the recomputed certificate and where the file's differs."""

    certificate: Certificate  # recomputed from the curves, against the mission
    violations: tuple[str, ...]  # limits the curves break (empty: feasible)
    differences: tuple[str, ...]  # claims of the file the curves do not support

    @property
    def feasible(self) -> bool:
        return not self.violations

    @property
    def ok(self) -> bool:
        """True when the plan is feasible and its file claims nothing the curves do not hold."""
        return self.feasible and not self.differences


def recheck_plan(mission: Mission, plan: PlanFile) -> PlanCheck:
    """Certify ``plan``'s curves again against ``mission`` and compare with what the file claims."""
    pieces = plan.pieces()
    n_max = max(c.shape[0] - 1 for c, _ in pieces)
    a = mission.area
    worst, _ = certify_pieces(
        pieces, hull_degree=hull_degree(mission, n_max), circles=mission.circles(), polygons=mission.polygons(),
        area=(a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m), outside=mission.area_outside(),
    )
    found = violations(mission, worst)
    cert = _certificate(worst, found, segments=len(pieces), hull=hull_degree(mission, n_max))
    return PlanCheck(certificate=cert, violations=tuple(found), differences=tuple(_differences(plan, cert, found)))


def _certificate(b: Bounds, found: list[str], *, segments: int, hull: int) -> Certificate:
    turn = None
    if b.turn_rate_max_rad_s is not None:
        turn = math.degrees(b.turn_rate_max_rad_s) if math.isfinite(b.turn_rate_max_rad_s) else 1e9
    return Certificate(
        method=f"convex-hull, hull degree {hull}, de Casteljau subdivision, recomputed"
               + (f", each of {segments} segments" if segments > 1 else ""),
        speed_max_m_s=b.speed_max_m_s, speed_min_m_s=b.speed_min_m_s, turn_rate_max_deg_s=turn,
        clearance_min_m=b.clearance_min_m, in_area=b.in_area, accel_max_m_s2=b.accel_max_m_s2,
        violations=found,
    )


def _slack(value: float) -> float:
    return CLAIM_ATOL + CLAIM_RTOL * abs(value)


def _differences(plan: PlanFile, true: Certificate, found: list[str]) -> list[str]:
    """Claims of ``plan`` better than the recomputed certificate ``true``."""
    claim = plan.certificate
    out = []
    if plan.feasible and found:
        out.append(f"the file says feasible: true, but the curves break the mission's limits: {'; '.join(found)}")
    if claim.speed_max_m_s < true.speed_max_m_s - _slack(true.speed_max_m_s):
        out.append(f"certificate claims speed_max {claim.speed_max_m_s:.3f} m/s, the curves reach "
                   f"{true.speed_max_m_s:.3f} m/s")
    if claim.speed_min_m_s > true.speed_min_m_s + _slack(true.speed_min_m_s):
        out.append(f"certificate claims speed_min {claim.speed_min_m_s:.3f} m/s, the curves slow to "
                   f"{true.speed_min_m_s:.3f} m/s")
    if (claim.turn_rate_max_deg_s is not None and true.turn_rate_max_deg_s is not None
            and claim.turn_rate_max_deg_s < true.turn_rate_max_deg_s - _slack(true.turn_rate_max_deg_s)):
        out.append(f"certificate claims turn rate <= {claim.turn_rate_max_deg_s:.2f} deg/s, the curves turn at up to "
                   f"{true.turn_rate_max_deg_s:.2f} deg/s")
    if (claim.accel_max_m_s2 is not None and true.accel_max_m_s2 is not None
            and claim.accel_max_m_s2 < true.accel_max_m_s2 - _slack(true.accel_max_m_s2)):
        out.append(f"certificate claims acceleration <= {claim.accel_max_m_s2:.3f} m/s^2, the curves reach "
                   f"{true.accel_max_m_s2:.3f} m/s^2")
    if (claim.clearance_min_m is not None and true.clearance_min_m is not None
            and claim.clearance_min_m > true.clearance_min_m + _slack(true.clearance_min_m)):
        out.append(f"certificate claims obstacle clearance {claim.clearance_min_m:.3f} m, the curves come "
                   f"within {true.clearance_min_m:.3f} m of an obstacle")
    if claim.in_area is True and true.in_area is False:
        out.append("certificate claims the plan stays in the area, the curves may leave it")
    return out
