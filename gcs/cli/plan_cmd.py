"""`gcs plan MISSION.json -o PLAN.json [--png PLAN.png]`."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    from planner import Mission, PlanFile

EXIT_FEASIBLE, EXIT_INFEASIBLE, EXIT_REJECTED = 0, 1, 2


@click.command()
@click.argument("mission_path", metavar="MISSION.json", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", "output", type=click.Path(dir_okay=False, path_type=Path), help="plan file to write (default: print to stdout)")
@click.option("--png", "png", type=click.Path(dir_okay=False, path_type=Path), help="also draw the plan to this PNG")
@click.option("--quiet", is_flag=True, help="no progress lines on stderr")
def plan(mission_path: Path, output: Path | None, png: Path | None, quiet: bool) -> None:
    """Plan a certified search trajectory for a mission file.

    A mission with a team (mission file v3) gets a team plan file: every vehicle's plan and the
    certified separation of every pair.

    Exit status: 0 for a certified feasible plan, 1 for an honest infeasible one
    (the plan file says which limit fails), 2 for a rejected mission.
    """
    import json

    from planner import MissionError, load_mission, plan_mission, plan_to_dict, save_plan

    try:
        mission = load_mission(mission_path)
    except MissionError as exc:
        click.echo(f"gcs plan: rejected {mission_path}:", err=True)
        for field, reason in exc.errors:
            click.echo(f"  {field}: {reason}", err=True)
        sys.exit(EXIT_REJECTED)

    def progress(fraction: float, message: str) -> None:
        if not quiet:
            click.echo(f"[{fraction * 100:5.1f}%] {message}", err=True)

    if mission.team is not None:
        _plan_team(mission, output, png, progress)
    try:
        result = plan_mission(mission, progress=progress)
    except MissionError as exc:  # a planner.pattern that cannot be flown in this mission
        click.echo(f"gcs plan: rejected {mission_path}:", err=True)
        for field, reason in exc.errors:
            click.echo(f"  {field}: {reason}", err=True)
        sys.exit(EXIT_REJECTED)
    if output is None:
        click.echo(json.dumps(plan_to_dict(result.plan), indent=2))
    else:
        save_plan(result.plan, output)
    if png is not None:
        from planner import render_plan_png

        render_plan_png(mission, result.plan, png)
    p = result.plan
    c = p.certificate
    summary = (f"{p.mission}: {result.message}; {_curve_text(p)}, duration {p.duration_s:.2f} s, "
               f"{p.objective_kind} objective {p.objective:.4f}, speed <= {c.speed_max_m_s:.2f} m/s, "
               f"planned in {p.solver.time_s:.3f} s")
    click.echo(summary, err=True)
    note = _resolution_note(mission, p)
    if note is not None:
        click.echo(note, err=True)
    sys.exit(EXIT_FEASIBLE if result.success else EXIT_INFEASIBLE)


def _resolution_note(mission: Mission, plan: PlanFile) -> str | None:
    """The plan's J on a grid that resolves the camera, when the mission's own grid or time samples do not
    (docs/maths.md#a-grid-that-resolves-the-camera); None when they do or J is not a detection J."""
    from planner import resolution, resolved_miss

    if mission.planner.objective != "detection" or mission.target is None or mission.target.kind == "unknown":
        return None
    res = resolution(mission)
    if res.resolved:
        return None
    j = resolved_miss(mission, [plan.trajectory()])
    return (f"{plan.mission}: J {j:.4f} on a grid that resolves the camera ({res.cell_m:.3g} m nodes, "
            f"{res.step_m:.3g} m between samples; the objective above is on the mission's grid)")


def _plan_team(mission: Mission, output: Path | None, png: Path | None, progress: Callable[[float, str], None]) -> None:
    """A mission with a team: the team plan file (every vehicle's plan and the separation certificate)."""
    import json

    from planner import plan_team, save_team_plan, team_plan_to_dict

    if png is not None:
        click.echo("gcs plan: --png draws one vehicle's plan; a team plan is not drawn (omit --png)", err=True)
        sys.exit(EXIT_REJECTED)
    result = plan_team(mission, progress=progress)
    if output is None:
        click.echo(json.dumps(team_plan_to_dict(result.plan), indent=2))
    else:
        save_team_plan(result.plan, output)
    p = result.plan
    pairs = ", ".join(f"{c.first}-{c.second} >= {c.min_separation_lower_bound_m:.2f} m" for c in p.certificate.pairs)
    click.echo(f"{p.mission}: team of {len(p.vehicles)}: {result.message}; team J {p.objective:.4f}; {pairs}; "
               f"planned in {p.solver.time_s:.3f} s", err=True)
    sys.exit(EXIT_FEASIBLE if result.success else EXIT_INFEASIBLE)


def _curve_text(plan: PlanFile) -> str:
    if plan.segments is None:
        return f"degree {plan.degree}"
    return f"{len(plan.segments)} segments of degree {plan.max_degree}"
