"""`gcs simulate MISSION.json PLAN.json`: Monte Carlo of the thesis's detection experiments."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click
import numpy as np

if TYPE_CHECKING:
    from planner import CompositeTrajectory, Context, Trajectory


def _pair(value: str | None) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        x, y = (float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected X,Y in metres, got {value!r}") from None
    return x, y


@click.command()
@click.argument("mission_path", metavar="MISSION.json", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("plan_path", metavar="PLAN.json", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--runs", type=click.IntRange(1, 100_000), default=500, show_default=True)
@click.option("--target", "target", metavar="X,Y|prior|centre", default="prior", show_default=True,
              help="hidden target start: drawn from the prior in every run (seeded by --seed), X,Y in metres, or "
                   "'centre' for the prior's centre (beta), mode (beta_area) or position (known)")
@click.option("--p-detect", type=click.FloatRange(0, 1), help="p_D of the correction (default: the sensor model r)")
@click.option("--p-false", type=click.FloatRange(0, 1), help="p_F of the correction (default: false_alarm_ratio * p_D)")
@click.option("--sim-p-detect", type=click.FloatRange(0, 1), help="p_D of the simulated camera when it differs from the model (mismatch, thesis fig. 5.10)")
@click.option("--sim-p-false", type=click.FloatRange(0, 1), help="p_F of the simulated camera when it differs from the model")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), help="RESULT.json")
@click.option("--png", type=click.Path(dir_okay=False, path_type=Path), help="picture of maps, peaks and detection over time")
@click.option("--closed-loop", is_flag=True, help="also fly every run replanned from its live map (receding horizon) and the best certified search pattern: RESULT.json gets 'compare'")
@click.option("--replan-settings", type=click.Path(dir_okay=False, path_type=Path), help="JSON object of replan settings for --closed-loop (default: planner.replanning.receding.ReplanSettings, no wall-clock budget)")
@click.option("--workers", type=click.IntRange(1, 2), default=1, show_default=True, help="processes for --closed-loop")
@click.option("--single", "single_path", type=click.Path(dir_okay=False, path_type=Path),
              help="team plans: the one-vehicle plan to compare with (default: planned here for the first vehicle)")
def simulate(mission_path: Path, plan_path: Path, runs: int, target: str | None, p_detect: float | None,
             p_false: float | None, sim_p_detect: float | None, sim_p_false: float | None, seed: int,
             output: Path | None, png: Path | None, closed_loop: bool, replan_settings: Path | None,
             workers: int, single_path: Path | None) -> None:
    """Fly PLAN.json many times over a hidden target and report where the map's peak ends.

    Vectorised across runs; reproducible from --seed. For a moving (unknown)
    target the true target random-walks and the filter predicts. A team plan
    file is judged by detection instead: the team, one vehicle flying as long,
    and the team flying split-area lawnmowers, on common random numbers.
    """
    if _is_team_file(plan_path):
        _simulate_team(mission_path, plan_path, runs=runs, seed=seed, p_detect=sim_p_detect or p_detect,
                       output=output, single_path=single_path)
        return
    from tqdm import tqdm

    from estimator.errors import EstimatorError
    from estimator.montecarlo import run_monte_carlo
    from planner import (
        BetaAreaTarget,
        BetaTarget,
        KnownTarget,
        MissionError,
        PlanFileError,
        UnknownTarget,
        build_context,
        load_mission,
        load_plan,
    )

    try:
        mission = load_mission(mission_path)
        plan = load_plan(plan_path)
    except MissionError as exc:
        click.echo(f"gcs simulate: rejected {mission_path}: {exc}", err=True)
        sys.exit(2)
    except PlanFileError as exc:
        click.echo(f"gcs simulate: cannot read plan {plan_path}: {exc}", err=True)
        sys.exit(2)
    if mission.target is None:
        click.echo("gcs simulate: the mission has no target to search for", err=True)
        sys.exit(2)
    if closed_loop:
        from gcs.cli.closed_loop import load_replan_settings

        settings = load_replan_settings(replan_settings, plan_accel_m_s2=plan.certificate.accel_max_m_s2,
                                        mission=mission)
    ctx = build_context(mission)
    t = mission.target
    target_xy = None if target in ("prior", "centre", "center") else _pair(target)
    if target in ("centre", "center"):
        if isinstance(t, KnownTarget):
            target_xy = t.position_m
        elif isinstance(t, BetaTarget):
            target_xy = t.center_m
        elif isinstance(t, BetaAreaTarget):
            target_xy = t.mode_m
    moving = isinstance(t, UnknownTarget)
    k_t = mission.planner.time_samples
    times = np.linspace(0.0, plan.duration_s, k_t)
    traj = plan.trajectory()
    psi = traj.heading_psi(times)
    if mission.start_psi_rad is not None:
        psi[0] = mission.start_psi_rad
    bar = tqdm(total=k_t, desc="frames", unit="frame", disable=not sys.stderr.isatty(), file=sys.stderr)

    def progress(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    try:
        res = run_monte_carlo(
            ctx.grid, ctx.target_prior(), ctx.sensor, poses_xy_m=traj.position(times), psi_rad=psi, times_s=times,
            obstacles=ctx.obstacles, target_xy_m=target_xy, runs=runs, seed=seed,
            sim_p_detect=sim_p_detect if sim_p_detect is not None else p_detect,
            sim_p_false=sim_p_false if sim_p_false is not None else p_false,
            p_detect=p_detect, p_false=p_false,
            target_speed_max_m_s=t.speed_max_m_s if isinstance(t, UnknownTarget) else None, predict=moving, target_moves=moving,
            snapshot_times_s=[0.0, plan.duration_s / 2, plan.duration_s], progress=progress,
        )
    except EstimatorError as exc:
        bar.close()
        click.echo(f"gcs simulate: {exc}", err=True)
        sys.exit(2)
    bar.close()
    miss_curve = _miss_curve(ctx, traj, times, psi)
    summary = res.summary()
    result = {
        **summary,
        "mission": mission.name,
        "seed": seed,
        "target_m": list(target_xy) if target_xy is not None else None,
        "moving_target": moving,
        "correction_model": {"p_detect": p_detect, "p_false": p_false},
        "simulation_model": {"p_detect": sim_p_detect if sim_p_detect is not None else p_detect,
                             "p_false": sim_p_false if sim_p_false is not None else p_false},
        "times_s": times.tolist(),
        "detection_share_by_time": res.detection_curve.tolist(),
        "plan_detection_probability_by_time": (1.0 - miss_curve).tolist(),
        "plan_objective": plan.objective,
        "peak_positions_m": res.peak_positions_m.tolist(),
        "peak_probabilities": res.peak_probabilities.tolist(),
    }
    if closed_loop:
        from gcs.cli.closed_loop import compare_block

        result["compare"] = compare_block(
            mission, plan, runs=runs, seed=seed, target_xy=target_xy, settings=settings, p_detect=p_detect,
            p_false=p_false, sim_p_detect=sim_p_detect if sim_p_detect is not None else p_detect,
            sim_p_false=sim_p_false if sim_p_false is not None else p_false, workers=workers,
        )
    if output is not None:
        tmp = output.with_suffix(output.suffix + ".tmp")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        tmp.replace(output)
    if png is not None:
        from gcs.simulate_plot import render_simulation_png

        render_simulation_png(mission, plan, res, miss_curve, target_xy, png)
    click.echo(
        f"{mission.name}: {runs} runs in {res.elapsed_s:.2f} s; peak on target {summary['peak_on_target_share']:.1%}, "
        f"within one cell {summary['peak_within_one_cell_share']:.1%}, median peak probability "
        f"{summary['peak_probability_median']:.3f}; detected by t_f {summary['detected_by_end_share']:.1%} "
        f"(plan's 1 - J = {1 - (plan.objective or 1.0):.3f})"
    )
    if closed_loop:
        c = result["compare"]
        click.echo("detected by t_f: " + ", ".join(
            f"{k} {c[k]['detected_share']:.1%} [{c[k]['detected_share_ci95'][0]:.1%}, {c[k]['detected_share_ci95'][1]:.1%}]"
            for k in ("closed_loop", "open_loop", "pattern")))


def _is_team_file(path: Path) -> bool:
    from planner import is_team_plan

    try:
        return is_team_plan(json.loads(path.read_text()))
    except (OSError, ValueError):
        return False  # load_plan reports what is wrong with it


def _simulate_team(mission_path: Path, plan_path: Path, *, runs: int, seed: int, p_detect: float | None,
                   output: Path | None, single_path: Path | None) -> None:
    """``gcs simulate`` of a team plan file: detection share and time to detection of the three policies."""
    from planner import (
        MissionError,
        PlanFileError,
        compare_team,
        load_mission,
        load_plan,
        load_team_plan,
        plan_mission,
    )

    try:
        mission = load_mission(mission_path)
        team = load_team_plan(plan_path)
        single = load_plan(single_path) if single_path is not None else None
    except MissionError as exc:
        click.echo(f"gcs simulate: rejected {mission_path}: {exc}", err=True)
        sys.exit(2)
    except PlanFileError as exc:
        click.echo(f"gcs simulate: cannot read plan: {exc}", err=True)
        sys.exit(2)
    if mission.target is None or mission.team is None:
        click.echo("gcs simulate: a team plan needs its mission's team and target", err=True)
        sys.exit(2)
    if single is None:
        click.echo(f"gcs simulate: planning {team.vehicles[0].name} alone over the whole mission to compare", err=True)
        single = plan_mission(mission.member(0)).plan
    try:
        result = compare_team(mission, team, single_plan=single, runs=runs, seed=seed, p_detect=p_detect)
    except ValueError as exc:
        click.echo(f"gcs simulate: {exc}", err=True)
        sys.exit(2)
    compare = result.summary()
    summary = {"mission": mission.name, "seed": seed, "team_objective": team.objective,
               "team_feasible": team.feasible, "compare": compare}
    if output is not None:
        tmp = output.with_suffix(output.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
        tmp.replace(output)
    c = compare
    click.echo(f"{mission.name}: {runs} runs; detected by t_f: " + ", ".join(
        f"{k} {c[k]['detected_share']:.1%} [{c[k]['detected_share_ci95'][0]:.1%}, {c[k]['detected_share_ci95'][1]:.1%}]"
        + (f", median {c[k]['time_to_detection_median_s']:.1f} s" if c[k]["time_to_detection_median_s"] is not None else "")
        for k in ("team", "single", "split_lawnmowers")))


def _miss_curve(ctx: Context, traj: Trajectory | CompositeTrajectory, times: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """J(t_k): the plan's expected miss probability using only the frames up to t_k (docs/maths.md#objective)."""
    from planner import exposure_by_time

    exposure = exposure_by_time(traj, times, sensor=ctx.sensor, obstacles=ctx.obstacles, cells_xy=ctx.grid.cells_xy,
                                start_psi_rad=float(psi[0]))
    return np.exp(-exposure) @ ctx.target_prior().ravel()
