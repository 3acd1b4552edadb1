"""``gcs vehicle-limits`` and ``gcs vehicle ACTION``: read a vehicle's limits, command it by hand.

``gcs vehicle-limits --connect URL`` prints, as JSON on stdout, the mission file
v1 ``vehicle`` block that matches the vehicle's own limits (paste it into the
mission and replan), and on stderr every parameter behind it. With a drag figure
(``--drag K``, ``--drag-from`` a previous flight's summary, or read from the
vehicle: PX4 SIH's SIH_KDV / SIH_MASS) ``v_max_m_s`` is also bounded by the speed
that drag lets the tilt limit hold in straight level flight, ``tilt / k`` (the
bound ``gcs fly`` refuses a plan beyond at its start).

``gcs vehicle takeoff|land|rtl|hold|arm|disarm --connect URL`` runs one operator
command (:mod:`gcs.link.operator`), waits until its effect is seen and prints the
state the vehicle is left in. Exit codes: 0 done; 1 the vehicle refused or the
effect was not seen (the message says which); 2 bad input.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from gcs.cli.signing_opt import signing_config, signing_key_option, stamp_path
from gcs.link import LinkError, VehicleLink, open_transport, parse_connection_string, provisioning
from gcs.link import signing as link_signing

if TYPE_CHECKING:
    from gcs.link import DragFigure, FlightKind


def _open(url: str, signing: link_signing.SigningConfig | None = None) -> VehicleLink:
    try:
        parse_connection_string(url)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--connect") from None
    try:
        return VehicleLink(open_transport(url), signing=signing)
    except LinkError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)


@click.command("vehicle-limits")
@click.option("--connect", "url", required=True, help="pymavlink connection string of the vehicle.")
@click.option("--timeout", "timeout_s", default=10.0, show_default=True, type=click.FloatRange(min=0.1),
              help="Seconds to wait for the vehicle's heartbeat.")
@click.option("--mission-upload", is_flag=True, help="The limits of a plan flown as an AUTO mission.")
@click.option("--drag", "drag_per_s", type=click.FloatRange(min=0.0, max=5.0), default=None,
              help="The airframe's linear drag k (1/s, e.g. PX4 SIH's 1.0): v_max_m_s is also bounded by tilt / k.")
@click.option("--drag-from", "drag_from", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A previous flight's summary (gcs fly --log-dir: *.summary.json) on this airframe: "
                   "the drag it estimated bounds v_max_m_s.")
def vehicle_limits(url: str, timeout_s: float, mission_upload: bool, drag_per_s: float | None,
                   drag_from: Path | None) -> None:
    """Print the mission `vehicle` block (JSON) that matches the vehicle's own limits.

    The drag figure, first found of: --drag, --drag-from, the simulator's own (PX4 SIH's
    SIH_KDV / SIH_MASS, read from the vehicle). Without one, v_max_m_s is the speed parameter's
    and `gcs fly` estimates the drag in flight (refusing, at the plan's start, a plan faster than it allows).
    """
    from gcs.link import (
        QUANTITIES,
        DragFigure,
        ParamClient,
        bound_by_drag,
        drag_from_summary,
        read_vehicle_limits,
        simulator_drag,
    )

    kind: FlightKind = "mission" if mission_upload else "setpoints"
    if drag_per_s is not None and drag_from is not None:
        raise click.BadParameter("give one drag figure: --drag or --drag-from, not both", param_hint="--drag")
    figure: DragFigure | None = None
    if drag_per_s is not None:
        figure = DragFigure(float(drag_per_s), "given with --drag")
    elif drag_from is not None:
        try:
            figure = drag_from_summary(drag_from)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--drag-from") from None
    link = _open(url)
    try:
        limits = read_vehicle_limits(link, timeout_s=timeout_s)
        if figure is None:  # PX4 SIH says its own drag; a real airframe has no SIH_* (half a second asked)
            figure = simulator_drag(ParamClient(link, timeout_s=0.5, retries=1))
    except LinkError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    finally:
        link.close()
    block = limits.vehicle_block(kind)
    block, drag_note = bound_by_drag(block, limits, figure)
    if figure is None:
        drag_note += " (give --drag K or --drag-from a flight summary of this airframe to bound it)"
    click.echo(json.dumps({"vehicle": block}, indent=2))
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
    click.echo(drag_note, err=True)


@click.command("vehicle")
@click.argument("action", type=click.Choice(["takeoff", "land", "rtl", "hold", "arm", "disarm", "setup-signing"]))
@click.option("--connect", "url", required=True, help="pymavlink connection string of the vehicle.")
@click.option("--altitude", "altitude_m", type=float, default=None,
              help="Take-off altitude above home, metres (takeoff only; required there).")
@click.option("--wait", "wait_landed", is_flag=True, help="rtl: also wait until landed at home and disarmed.")
@click.option("--time-scale", default=1.0, show_default=True, type=click.FloatRange(min=0.01, min_open=False),
              help="Simulated seconds per wall second (a simulator's time scale; 1 on a real vehicle).")
@click.option("--timeout", "timeout_s", default=10.0, show_default=True, type=click.FloatRange(min=0.1),
              help="Seconds to wait for the vehicle's heartbeat.")
@signing_key_option
@click.option("--generate", is_flag=True,
              help="setup-signing: write a new random key to --signing-key FILE (mode 0600; it must not exist).")
def vehicle(action: str, url: str, altitude_m: float | None, wait_landed: bool, time_scale: float,
            timeout_s: float, signing_key_path: Path | None, generate: bool) -> None:
    """Run one operator command (take-off, land, RTL, hold, arm, disarm) and print the resulting state.

    ``setup-signing`` gives the vehicle the key in --signing-key FILE (SETUP_SIGNING; --connect must
    be a link you trust, e.g. USB: the key crosses it in clear), while it is disarmed, and checks that
    it then signs with it. PX4 v1.15 has no signing: that is an error naming its version.
    """
    from gcs.link import Operator

    if action == "setup-signing":
        _setup_signing(url, signing_key_path, generate=generate, timeout_s=timeout_s)
        return
    if generate:
        raise click.BadParameter(f"--generate is for setup-signing only, not {action}", param_hint="--generate")
    signing = signing_config(signing_key_path)

    if action == "takeoff" and altitude_m is None:
        raise click.BadParameter("takeoff needs --altitude METRES", param_hint="--altitude")
    if action != "takeoff" and altitude_m is not None:
        raise click.BadParameter(f"--altitude is for takeoff only, not {action}", param_hint="--altitude")
    if wait_landed and action != "rtl":
        raise click.BadParameter(f"--wait is for rtl only, not {action}", param_hint="--wait")
    link = _open(url, signing)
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


def _setup_signing(url: str, key_path: Path | None, *, generate: bool, timeout_s: float) -> None:
    if key_path is None:
        raise click.BadParameter("setup-signing needs --signing-key FILE", param_hint="--signing-key")
    if generate:
        if key_path.exists():
            raise click.BadParameter(f"{key_path} exists: --generate never overwrites a key",
                                     param_hint="--signing-key")
        key = link_signing.generate_key()
    else:
        config = signing_config(key_path)
        assert config is not None
        key = config.key
    link = _open(url)
    try:
        link.start()
        link.wait_heartbeat(timeout_s=timeout_s)
        provisioning.provision(link, link_signing.SigningConfig(key=key, timestamp_path=stamp_path(key_path)))
    except link_signing.SigningError as exc:
        click.echo(f"error: setup-signing failed: {exc}", err=True)
        sys.exit(1)
    except LinkError as exc:
        click.echo(f"error: setup-signing failed: {type(exc).__name__}: {exc}", err=True)
        sys.exit(1)
    finally:
        link.close()
    if generate:
        link_signing.write_key_file(key_path, key)
    click.echo(f"signing set up: the vehicle signs with key {link_signing.key_fingerprint(key)} (fingerprint) from {key_path}")
