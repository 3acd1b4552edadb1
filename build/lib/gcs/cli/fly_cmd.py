"""``gcs fly``: fly a plan file on a vehicle over MAVLink (docs/architecture.md#the-link-to-a-vehicle).

Before take-off the vehicle's own speed, acceleration and yaw-rate parameters
are read and held against the plan's certificate (:mod:`gcs.link.limits`): a
plan the vehicle cannot follow on time is refused with exit 2, unless
``--set-vehicle-limits`` raises those parameters for the flight (restored after
it, also when it fails).

The way from the vehicle to the plan's start is planned around the mission's
obstacles and certified (``planner.plan_transit``): with no certified way the
flight is refused before take-off (exit 1, ``preflight_failed``, naming the
obstacle clearance). The tracking error is watched against the safety distance
(``--on-tracking``, ``--tracking-window``).

Exit codes: 0 the plan was flown and the vehicle holds at its end; 1 the flight
did not complete or left its certificate (``tracking_exceeded``; the message says
why and what the vehicle was told to do);
2 bad input (unreadable plan or mission, malformed connection string), a plan
beyond the vehicle's limits, or a plan whose duration plus the way home (straight back to
the start at v_max) exceeds the mission's ``vehicle.endurance_s`` less ``reserve_s``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import click

from gcs.cli.signing_opt import signing_config, signing_key_option
from gcs.flight import FailurePolicy, Flight, FlightOptions, FlightProgress, FlightReport
from gcs.link import (
    ConnectionLost,
    LinkError,
    VehicleLink,
    check_vehicle_for_plan,
    offboard_loss_hold,
    open_transport,
    parse_connection_string,
    raised_limits,
)

if TYPE_CHECKING:
    from gcs.adaptive import AdaptiveController, SplicedPlan
    from planner import CompositeTrajectory, Mission, PlanFile, Trajectory


def _load_inputs(plan_path: Path, mission_path: Path):  # noqa: ANN202 - (Trajectory, Mission)
    from planner import MissionError, PlanFileError, load_mission, load_plan

    try:
        plan = load_plan(plan_path)
    except PlanFileError as exc:
        raise click.BadParameter(f"cannot load plan: {exc}", param_hint="PLAN") from None
    try:
        mission = load_mission(mission_path)
    except MissionError as exc:
        raise click.BadParameter(f"{mission_path}: {exc}", param_hint="--mission") from None
    return plan, mission


def _rechecked(plan: Any, mission: Any, plan_path: Path, mission_path: Path, *, allow_uncertified: bool) -> Any:
    """The plan with its certificate recomputed against the mission (planner.recheck_plan).

    A file whose claims the curves do not support (an edited ``feasible`` flag or bound, a plan
    for other limits) is refused naming the difference; --allow-uncertified flies a plan the
    file itself calls infeasible, never one whose file claims more than holds.
    """
    from planner import recheck_plan

    check = recheck_plan(mission, plan)
    if check.differences:
        raise click.BadParameter(
            f"plan {plan_path} does not hold what it claims against {mission_path}: {'; '.join(check.differences)}",
            param_hint="PLAN")
    if not check.feasible and not allow_uncertified:
        raise click.BadParameter(
            f"plan {plan_path} breaks the limits of {mission_path}: {'; '.join(check.violations)}; "
            "pass --allow-uncertified to fly it anyway", param_hint="PLAN")
    return plan.model_copy(update={"certificate": check.certificate, "feasible": check.feasible})


def _parse_drag_ff(text: str) -> float | None:
    """``--drag-ff``: 'auto' (None: estimate in flight) or a drag in [0, 5] 1/s."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise click.BadParameter(f"must be 'auto' or a number of 1/s in [0, 5], got {text!r}",
                                 param_hint="--drag-ff") from None
    if not (math.isfinite(value) and 0.0 <= value <= 5.0):
        raise click.BadParameter(f"must be 'auto' or a number of 1/s in [0, 5], got {text!r}", param_hint="--drag-ff")
    return value


@click.command("fly")
@click.argument("plan_path", metavar="PLAN.json", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--mission", "mission_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Mission file v1 (flight altitude, optional geodetic origin).")
@click.option("--connect", "url", required=True,
              help="pymavlink connection string: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, /dev/tty...,BAUD")
@click.option("--rate", "rate_hz", default=20.0, show_default=True, type=float, help="Setpoint rate, Hz.")
@click.option("--time-scale", default=1.0, show_default=True, type=float,
              help="Plan seconds per wall second (match a simulator's time scale; 1 on a real vehicle).")
@click.option("--log-dir", default=Path("flight-logs"), show_default=True,
              type=click.Path(file_okay=False, path_type=Path), help="Where the .tlog and the JSON summary go.")
@click.option("--policy", type=click.Choice(["hold", "rtl"]), default="hold", show_default=True,
              help="What to command when the link returns after a heartbeat loss.")
@click.option("--heartbeat-timeout", "heartbeat_timeout_s", default=3.0, show_default=True, type=float,
              help="Seconds without a vehicle heartbeat before the link is declared lost.")
@click.option("--connect-timeout", "connect_timeout_s", default=10.0, show_default=True, type=float,
              help="Seconds to wait for the vehicle's first heartbeat.")
@click.option("--ready-timeout", "ready_timeout_s", default=120.0, show_default=True, type=float,
              help="Seconds to wait for the vehicle's pre-arm checks to pass (PX4 and ArduCopter need 20-40 s after boot).")
@click.option("--lead", "lead_s", default=0.0, show_default=True, type=float,
              help="Send setpoints this many seconds ahead of the plan clock, to cancel the autopilot's tracking lag.")
@click.option("--drag-ff", "drag_ff", default="auto", show_default=True,
              help="Airframe linear drag k (1/s), fed forward as k*v in the acceleration setpoint: 'auto' estimates "
                   "it in flight from the vehicle's velocity and attitude (climb, transit, plan); a number fixes it "
                   "(PX4 SIH: 1.0); 0 turns the feed-forward off.")
@click.option("--mission-upload", is_flag=True, help="Fly the plan as an uploaded AUTO mission of waypoints.")
@click.option("--allow-uncertified", is_flag=True, help="Fly a plan whose certificate says infeasible.")
@click.option("--set-vehicle-limits", "set_vehicle_limits", is_flag=True,
              help="When the plan needs more speed, acceleration or yaw rate than the vehicle's parameters allow, "
                   "raise those parameters for this flight (read back, restored after it) instead of refusing.")
@click.option("--airborne", is_flag=True,
              help="Take over a vehicle already flying (armed, above 2 m, in the setpoint or hold mode) "
                   "instead of refusing it: no arming, no take-off.")
@click.option("--adaptive", is_flag=True,
              help="Replan in flight from the live target map (receding horizon), fed by --scans.")
@click.option("--scans", "scans_path", type=click.Path(dir_okay=False, path_type=Path),
              help="With --adaptive: JSON-lines file the camera appends scans to, one object per line: "
                   '{"vehicle": {"position_m": [x, y], "heading_deg": h}, "detections": [[x, y], ...]}.')
@click.option("--replan-settings", "replan_settings_path", type=click.Path(dir_okay=False, path_type=Path),
              help="With --adaptive: JSON object of planner.replanning.receding.ReplanSettings.")
@click.option("--on-tracking", "on_tracking", type=click.Choice(["hold", "slow"]), default="hold", show_default=True,
              help="When the vehicle is off the setpoint by more than the mission's safety_distance_m for longer "
                   "than --tracking-window: hold where it is, or fly the rest of the plan at half the speed "
                   "(holding if it happens again). Either way the outcome is tracking_exceeded, exit 1.")
@click.option("--tracking-window", "tracking_window_s", default=1.0, show_default=True, type=float,
              help="Wall seconds the tracking error may stay above the safety distance before --on-tracking acts.")
@click.option("--plan-clock", "plan_clock", type=click.Choice(["vehicle", "wall"]), default="vehicle",
              show_default=True,
              help="The clock the plan is played on: the vehicle's own time_boot_ms (a simulator that lags behind "
                   "--time-scale is commanded the plan at its own time), or this computer's.")
@signing_key_option
def fly(
    plan_path: Path, mission_path: Path, url: str, rate_hz: float, time_scale: float, log_dir: Path,
    policy: Literal["hold", "rtl"], heartbeat_timeout_s: float, connect_timeout_s: float, ready_timeout_s: float, lead_s: float,
    drag_ff: str, mission_upload: bool, allow_uncertified: bool, set_vehicle_limits: bool, airborne: bool,
    adaptive: bool, scans_path: Path | None, replan_settings_path: Path | None, on_tracking: str = "hold",
    tracking_window_s: float = 1.0, signing_key_path: Path | None = None, plan_clock: str = "vehicle",
) -> None:
    """Fly PLAN.json on the vehicle at --connect, with progress and a log of the flight.

    Before take-off the plan's certificate is checked against the vehicle's own limits
    (PX4 MPC_XY_VEL_MAX, MPC_TILTMAX_AIR, MC_YAWRATE_MAX...; ArduCopter WPNAV_SPEED,
    WPNAV_ACCEL, ANGLE_MAX, ATC_SLEW_YAW...): a plan beyond them exits 2 naming the
    parameter, unless --set-vehicle-limits.
    """
    drag_per_s = _parse_drag_ff(drag_ff)
    plan, mission = _load_inputs(plan_path, mission_path)
    if not plan.feasible and not allow_uncertified:
        raise click.BadParameter(
            f"plan {plan_path} is not certified feasible ({'; '.join(plan.certificate.violations) or 'feasible: false'}); "
            "pass --allow-uncertified to fly it anyway", param_hint="PLAN")
    if plan.mission != mission.name:
        click.echo(f"warning: plan is for mission {plan.mission!r}, mission file is {mission.name!r}", err=True)
    plan = _rechecked(plan, mission, plan_path, mission_path, allow_uncertified=allow_uncertified)
    from planner import endurance_refusal

    short = endurance_refusal(mission, plan)
    if short is not None:
        click.echo(f"error: {plan_path} does not fit the vehicle's endurance: {short}", err=True)
        sys.exit(2)
    try:
        parse_connection_string(url)
        failure_policy = FailurePolicy(on_heartbeat_loss=policy, heartbeat_timeout_s=heartbeat_timeout_s)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    if not (2.0 < rate_hz <= 200.0):
        raise click.BadParameter(f"--rate must be in (2, 200] Hz, got {rate_hz}", param_hint="--rate")
    if not time_scale > 0:
        raise click.BadParameter(f"--time-scale must be > 0, got {time_scale}", param_hint="--time-scale")
    signing = signing_config(signing_key_path)

    controller = _adaptive_controller(plan, mission, mission_path, scans_path, replan_settings_path, lead_s=lead_s,
                                      mission_upload=mission_upload) if adaptive else None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    tlog_path = log_dir / f"flight-{stamp}.tlog"
    summary_path = log_dir / f"flight-{stamp}.summary.json"
    try:
        link = VehicleLink(open_transport(url), tlog_path=tlog_path, heartbeat_timeout_s=heartbeat_timeout_s,
                           signing=signing)
    except LinkError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    origin = mission.frame.origin if mission.frame is not None else None
    from planner import plan_transit

    try:
        options = FlightOptions(
            altitude_m=mission.flight_altitude_m, origin=origin, rate_hz=rate_hz, time_scale=time_scale,
            policy=failure_policy, summary_path=summary_path, mission_upload=mission_upload,
            connect_timeout_s=connect_timeout_s, ready_timeout_s=ready_timeout_s, lead_s=lead_s,
            drag_per_s=drag_per_s, airborne_handover=airborne, mission=mission,
            transit_planner=functools.partial(plan_transit, mission),
            on_tracking=on_tracking, tracking_window_s=tracking_window_s,  # type: ignore[arg-type]
            plan_clock=plan_clock,  # type: ignore[arg-type]
        )
    except ValueError as exc:
        link.close()
        raise click.BadParameter(str(exc)) from None
    try:
        try:
            check = check_vehicle_for_plan(link, plan.certificate, mission_upload=mission_upload,
                                           timeout_s=connect_timeout_s)
        except ConnectionLost as exc:
            click.echo(f"outcome: link_failed (no vehicle): ConnectionLost: {exc}")
            sys.exit(1)
        except LinkError as exc:
            click.echo(f"error: reading the vehicle's limits failed: {exc}", err=True)
            sys.exit(1)
        if check.unchecked:
            click.echo(f"note: no parameter of this vehicle bounds {', '.join(check.unchecked)}: not checked",
                       err=True)
        if not check.ok and not set_vehicle_limits:
            click.echo(f"error: {check.refusal(connect=url)}", err=True)
            sys.exit(2)
        guard: contextlib.AbstractContextManager[dict[str, tuple[float, float]]] = (
            raised_limits(link, check) if not check.ok else contextlib.nullcontext({}))
        # a streamed flight whose ground station dies leaves the vehicle holding (gcs.link.failsafe)
        failsafe: contextlib.AbstractContextManager[str | None] = (
            offboard_loss_hold(link) if not mission_upload else contextlib.nullcontext(None))
        report: FlightReport | None = None
        try:
            with guard as changed, failsafe as failsafe_note:
                for name, (old, new) in changed.items():
                    click.echo(f"vehicle limit {name} raised from {old:g} to {new:g} for this flight", err=True)
                if failsafe_note:
                    click.echo(f"offboard-loss failsafe set to hold for this flight: {failsafe_note}", err=True)
                if not changed:  # the tilt limit read: a plan the airframe's drag cannot hold is refused at its start
                    options = dataclasses.replace(options, vehicle_limits=check.limits)
                if controller is None:
                    report = _fly_with_progress(link, plan.trajectory(), options)
                else:
                    controller.start()
                    try:
                        report = _fly_with_progress(link, controller.plan, options, on_progress=controller.on_progress)
                    finally:
                        controller.stop()
                        _write_replans(controller, log_dir / f"flight-{stamp}.replans.json")
        except LinkError as exc:  # a limit not raised, or not restored: say which
            if report is not None:
                _print_report(report)
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)
        for name, (old, _new) in changed.items():
            click.echo(f"vehicle limit {name} restored to {old:g}", err=True)
        if failsafe_note:
            click.echo(f"offboard-loss failsafe restored ({failsafe_note.split(' -> ')[0]})", err=True)
    finally:
        link.close()
    _print_report(report)
    sys.exit(0 if report.ok else 1)


def _adaptive_controller(plan: PlanFile, mission: Mission, mission_path: Path, scans_path: Path | None,
                         settings_path: Path | None, *, lead_s: float,
                         mission_upload: bool) -> AdaptiveController:
    """The replanning thread of ``--adaptive`` (:mod:`gcs.adaptive.controller`), or exit 2 on bad options.
    The replans themselves run in a worker process (:mod:`gcs.adaptive.worker`), so they never
    hold this process's interpreter lock while the setpoint stream needs it."""
    from gcs.adaptive import AdaptiveController, ReplanWorker, ScanFile, SplicedPlan
    from planner import AdaptiveSearch, ReplanError, ReplanSettings

    if scans_path is None:
        raise click.BadParameter("--adaptive needs a scan source: --scans FILE.jsonl", param_hint="--scans")
    if mission_upload:
        raise click.BadParameter("--adaptive streams setpoints; it cannot fly an uploaded mission",
                                 param_hint="--mission-upload")
    try:
        data = {} if settings_path is None else json.loads(settings_path.read_text())
        if not isinstance(data, dict):
            raise ReplanError(f"expected a JSON object of settings, got {type(data).__name__}")
        # the switch must lie beyond the setpoints already sent: the streamer's lead plus one plan second
        data.setdefault("lead_s", lead_s + 1.0)
        # replans need no more acceleration than the first plan, which the vehicle was checked for
        data.setdefault("accel_max_m_s2", plan.certificate.accel_max_m_s2)
        settings = ReplanSettings.from_dict(data)
        if settings.horizon_s is not None:
            raise ReplanError("a flight replans to the plan's end: horizon_s must be null")
        trajectory = plan.trajectory()
    except (OSError, json.JSONDecodeError, ReplanError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--replan-settings") from None
    worker = ReplanWorker(json.loads(mission_path.read_text()))
    try:
        search = AdaptiveSearch(mission, trajectory, settings=settings, solver=worker.replan)
    except (ReplanError, TypeError) as exc:
        worker.close()
        raise click.BadParameter(str(exc), param_hint="--replan-settings") from None
    return AdaptiveController(search, SplicedPlan(trajectory), ScanFile(scans_path), worker=worker)


def _write_replans(controller: AdaptiveController, path: Path) -> None:
    summary = controller.summary()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1) + "\n")
    peak = summary["map_peak"]
    click.echo(f"replans: {len(summary['replans'])} tried, {summary['replans_accepted']} accepted; "
               f"{summary['scans_used']} scans; map peak at ({peak['position_m'][0]:.0f}, {peak['position_m'][1]:.0f}) m "
               f"p = {peak['probability']:.3f}; log {path}")


def _fly_with_progress(link: VehicleLink, trajectory: Trajectory | CompositeTrajectory | SplicedPlan, options: FlightOptions, *,
                       on_progress: Callable[[FlightProgress], None] | None = None) -> FlightReport:
    from tqdm import tqdm

    bar = tqdm(total=round(float(trajectory.duration_s), 1), unit="plan s", desc="connect",
               bar_format="{desc:<12} {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} plan s [{elapsed}] {postfix}",
               mininterval=0.5)
    lock = threading.Lock()
    shown: list[str] = []

    def progress(p: FlightProgress) -> None:
        if on_progress is not None:
            on_progress(p)
        with lock:
            changed = bar.desc != p.phase or (p.detail and p.detail not in shown[-1:])
            if p.detail and p.detail not in shown[-1:]:
                shown.append(p.detail)
                bar.write(f"{p.phase}: {p.detail}")  # every wait reason and vehicle message, on its own line
            bar.set_description_str(p.phase, refresh=False)
            bar.update(round(p.plan_time_s, 1) - bar.n)  # tqdm rate-limits this to mininterval
            if changed:
                bar.refresh()

    link.start()
    flight = Flight(link, trajectory, options, progress=progress)
    reports: list[FlightReport] = []
    worker = threading.Thread(target=lambda: reports.append(flight.run()), name="flight", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.2)
    except KeyboardInterrupt:  # Ctrl-C: the operator wants the vehicle to hold, not to keep flying
        click.echo("\ninterrupted: commanding hold", err=True)
        flight.hold()
        worker.join(30.0)
    finally:
        bar.close()
    if not reports:
        raise click.ClickException("the flight thread did not finish within 30 s of the interrupt")
    return reports[0]


def _print_report(report: FlightReport) -> None:
    click.echo(f"outcome: {report.outcome} ({report.flavor or 'no vehicle'}): {report.message}")
    if report.tracking is not None:
        tr = report.tracking
        click.echo(
            f"tracking error over {tr.samples} samples: median {tr.median_m:.2f} m, "
            f"p95 {tr.p95_m:.2f} m, max {tr.max_m:.2f} m (path p95 {tr.path_p95_m:.2f} m)"
        )
    click.echo(f"setpoints sent: {report.setpoints_sent}; wall time {report.duration_wall_s:.1f} s")
    if report.tlog_path:
        click.echo(f"tlog: {report.tlog_path}")
    if report.summary_path:
        click.echo(f"summary: {report.summary_path}")
