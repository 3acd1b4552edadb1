"""``gcs vehicle-limits`` and ``gcs vehicle ACTION``: read a vehicle's limits, command it by hand.

``gcs vehicle-limits --connect URL`` prints, as JSON on stdout, the mission file
v1 ``vehicle`` block that matches the vehicle's own limits (paste it into the
mission and replan), and on stderr every parameter behind it.

``gcs vehicle takeoff|land|rtl|hold|arm|disarm --connect URL`` runs one operator
command (:mod:`gcs.link.operator`), waits until its effect is seen and prints the
state the vehicle is left in. Exit codes: 0 done; 1 the vehicle refused or the
effect was not seen (the message says which); 2 bad input.
"""

from __future__ import annotations

import json
import sys
from typing import TYPE_CHECKING

import click

from gcs.link import LinkError, VehicleLink, open_transport, parse_connection_string

if TYPE_CHECKING:
    from gcs.link import FlightKind


def _open(url: str) -> VehicleLink:
    try:
        parse_connection_string(url)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--connect") from None
    try:
        return VehicleLink(open_transport(url))
    except LinkError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)


@click.command("vehicle-limits")
@click.option("--connect", "url", required=True, help="pymavlink connection string of the vehicle.")
@click.option("--timeout", "timeout_s", default=10.0, show_default=True, type=click.FloatRange(min=0.1),
              help="Seconds to wait for the vehicle's heartbeat.")
@click.option("--mission-upload", is_flag=True, help="The limits of a plan flown as an AUTO mission.")
def vehicle_limits(url: str, timeout_s: float, mission_upload: bool) -> None:
    """Print the mission `vehicle` block (JSON) that matches the vehicle's own limits."""
    from gcs.link import QUANTITIES, read_vehicle_limits

    kind: FlightKind = "mission" if mission_upload else "setpoints"
    link = _open(url)
    try:
        limits = read_vehicle_limits(link, timeout_s=timeout_s)
    except LinkError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    finally:
        link.close()
    click.echo(json.dumps({"vehicle": limits.vehicle_block(kind)}, indent=2))
    for quantity in QUANTITIES:
        bounding = limits.bounding(quantity, kind)
        shown = "; ".join(p.describe() for p in bounding) or "no parameter bounds it"
        click.echo(f"{quantity}: {shown}", err=True)
    accel = limits.limit("accel_xy", kind)
    if accel is not None:
        click.echo(f"note: the mission file has no acceleration limit; gcs fly refuses a plan whose "
                   f"accel_max_m_s2 exceeds {accel.value:.2f} m/s^2 ({accel.param})", err=True)
    if limits.limit("yaw_rate", kind) is None:
        click.echo("note: no yaw-rate parameter bounds this vehicle: turn_rate_max_deg_s is a placeholder", err=True)
    if limits.missing:
        click.echo(f"not on this vehicle: {', '.join(limits.missing)}", err=True)


@click.command("vehicle")
@click.argument("action", type=click.Choice(["takeoff", "land", "rtl", "hold", "arm", "disarm"]))
@click.option("--connect", "url", required=True, help="pymavlink connection string of the vehicle.")
@click.option("--altitude", "altitude_m", type=float, default=None,
              help="Take-off altitude above home, metres (takeoff only; required there).")
@click.option("--wait", "wait_landed", is_flag=True, help="rtl: also wait until landed at home and disarmed.")
@click.option("--time-scale", default=1.0, show_default=True, type=click.FloatRange(min=0.01, min_open=False),
              help="Simulated seconds per wall second (a simulator's time scale; 1 on a real vehicle).")
@click.option("--timeout", "timeout_s", default=10.0, show_default=True, type=click.FloatRange(min=0.1),
              help="Seconds to wait for the vehicle's heartbeat.")
def vehicle(action: str, url: str, altitude_m: float | None, wait_landed: bool, time_scale: float,
            timeout_s: float) -> None:
    """Run one operator command (take-off, land, RTL, hold, arm, disarm) and print the resulting state."""
    from gcs.link import Operator

    if action == "takeoff" and altitude_m is None:
        raise click.BadParameter("takeoff needs --altitude METRES", param_hint="--altitude")
    if action != "takeoff" and altitude_m is not None:
        raise click.BadParameter(f"--altitude is for takeoff only, not {action}", param_hint="--altitude")
    if wait_landed and action != "rtl":
        raise click.BadParameter(f"--wait is for rtl only, not {action}", param_hint="--wait")
    link = _open(url)
    operator = Operator(link, time_scale=time_scale, connect_timeout_s=timeout_s)
    try:
        status = operator.run(action, altitude_m=altitude_m, wait_landed=wait_landed)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    except LinkError as exc:
        state = link.state
        click.echo(f"error: {action} failed: {type(exc).__name__}: {exc}", err=True)
        if state.heartbeat_time_s is not None:
            from gcs.link import VehicleStatus

            click.echo(f"vehicle: {VehicleStatus.of(state).describe()}", err=True)
        sys.exit(1)
    finally:
        link.close()
    click.echo(f"{action} done; vehicle {status.describe()}")
    click.echo(json.dumps(status.to_dict()))
