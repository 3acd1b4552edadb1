"""`gcs fake-autopilot`: run the scripted fake autopilot until Ctrl-C.

A thin wrapper over `sitl_fixtures` (which never imports `gcs`).
"""

from __future__ import annotations

import click


@click.command("fake-autopilot")
@click.option("--flavor", type=click.Choice(["px4", "ardupilot", "px4-signing"]), default="px4", show_default=True,
              help="px4 (v1.15: no signing), ardupilot, or px4-signing (PX4 after v1.15, with MAVLink signing).")
@click.option("--listen", default="udpin:127.0.0.1:14550", show_default=True,
              help="udpin:127.0.0.1:PORT or tcpin:127.0.0.1:PORT (port 0 picks a free one).")
@click.option("--time-scale", type=float, default=1.0, show_default=True,
              help="Simulated seconds per wall second.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--home-lat", type=float, default=45.0, show_default=True, help="Home latitude, degrees.")
@click.option("--home-lon", type=float, default=7.0, show_default=True, help="Home longitude, degrees.")
@click.option("--param", "params", multiple=True, metavar="NAME=VALUE",
              help="Set a parameter before the first heartbeat (repeatable), e.g. MPC_XY_VEL_MAX=8.")
@click.option("--ready-after", type=float, default=None, metavar="SECONDS",
              help="Simulated seconds before the vehicle can arm (default: measured, PX4 35, ArduCopter 44).")
@click.option("--signing-store", default=None, metavar="PATH",
              help="The vehicle's MAVLink signing key storage (kept across restarts; set by SETUP_SIGNING).")
@click.option("--usb", is_flag=True, help="The port is the autopilot's USB channel: unsigned packets accepted there.")
def fake_autopilot(flavor: str, listen: str, time_scale: float, seed: int,
                   home_lat: float, home_lon: float, params: tuple[str, ...],
                   ready_after: float | None, signing_store: str | None = None, usb: bool = False) -> None:
    """Run a fake PX4 or ArduCopter autopilot on 127.0.0.1 until Ctrl-C."""
    from sitl_fixtures.__main__ import apply_params, parse_params, run
    from sitl_fixtures.autopilot import FakeAutopilot
    from sitl_fixtures.errors import SitlError

    try:
        fake = FakeAutopilot(flavor=flavor, listen=listen, time_scale=time_scale, seed=seed,
                             home_lat_deg=home_lat, home_lon_deg=home_lon, ready_after_s=ready_after,
                             signing_store=signing_store, usb=usb)
        apply_params(fake, parse_params(list(params)))
        run(fake)
    except SitlError as exc:
        raise click.UsageError(str(exc)) from exc
