"""`python -m sitl_fixtures`: run a fake autopilot until SIGINT / SIGTERM.

Options: --flavor, --listen, --time-scale, --seed, --home-lat/--home-lon/--home-alt,
--peer, --param NAME=VALUE (repeatable), --signing-store PATH, --usb, --ready-after SECONDS (simulated seconds
before the estimator has settled and arming is possible; default the measured value), --drag-per-s K (the
airframe's linear drag, 1/s: PX4 SIH's is 1) and --max-accel M_S2 (the airframe's own acceleration cap).

Prints one line when the socket is bound:
``fake px4 autopilot listening on udpin:127.0.0.1:14550 (time_scale 1)``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading

from sitl_fixtures import modes
from sitl_fixtures.autopilot import FakeAutopilot
from sitl_fixtures.errors import ConfigError, SitlError
from sitl_fixtures.profiles import PROFILES


def build_parser() -> argparse.ArgumentParser:
    """The command-line options."""
    parser = argparse.ArgumentParser(prog="python -m sitl_fixtures", description=__doc__)
    parser.add_argument("--flavor", choices=tuple(PROFILES), default=modes.PX4,
                        help="px4 (v1.15), ardupilot, or px4-signing (PX4 after v1.15, with MAVLink signing)")
    parser.add_argument("--listen", default="udpin:127.0.0.1:14550")
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--home-lat", type=float, default=45.0)
    parser.add_argument("--home-lon", type=float, default=7.0)
    parser.add_argument("--home-alt", type=float, default=0.0)
    parser.add_argument("--peer", default=None, metavar="127.0.0.1:PORT",
                        help="udpin only: send to this address before any GCS is heard")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="set a parameter before the first heartbeat (repeatable), "
                             "e.g. COM_OF_LOSS_T=1.0")
    parser.add_argument("--ready-after", type=float, default=None, metavar="SECONDS",
                        help="simulated seconds after boot before arming is possible "
                             "(default: the measured value, PX4 35, ArduCopter 44)")
    parser.add_argument("--signing-store", default=None, metavar="PATH",
                        help="the vehicle's MAVLink signing key storage (kept across restarts; set by SETUP_SIGNING)")
    parser.add_argument("--drag-per-s", type=float, default=0.0, metavar="K",
                        help="the airframe's linear drag a = -k v in 1/s (PX4 SIH: 1.0; default 0)")
    parser.add_argument("--max-accel", type=float, default=6.0, metavar="M_S2",
                        help="the airframe's own horizontal acceleration cap (default 6 m/s^2)")
    parser.add_argument("--usb", action="store_true",
                        help="the port is the autopilot's USB channel: unsigned packets accepted there")
    return parser


def parse_params(items: list[str]) -> list[tuple[str, float]]:
    """["COM_OF_LOSS_T=1.0"] -> [("COM_OF_LOSS_T", 1.0)]."""
    out = []
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out.append((name.strip(), float(value)))
        except ValueError:
            raise ConfigError(f"--param must look like NAME=VALUE, got {item!r}") from None
    return out


def apply_params(fake: FakeAutopilot, params: list[tuple[str, float]]) -> None:
    """Set each parameter (no range check, as on the firmware), or raise ConfigError naming
    an unknown name or a value that is not a finite number."""
    for name, value in params:
        if fake.params.index_of(name) is None:
            raise ConfigError(f"--param {name}: the {fake.flavor} fake has no such parameter")
        if not math.isfinite(value):
            raise ConfigError(f"--param {name}={value!r}: the value must be a finite number")
        fake.params.set_by_name(name, value)


def parse_peer(text: str | None) -> tuple[str, int] | None:
    """"127.0.0.1:14551" -> ("127.0.0.1", 14551); None stays None."""
    if text is None:
        return None
    host, _, port = text.rpartition(":")
    try:
        return host, int(port)
    except ValueError:
        raise ConfigError(f"--peer must look like 127.0.0.1:PORT, got {text!r}") from None


def run(fake: FakeAutopilot, *, announce: bool = True) -> None:
    """Start `fake`, print the ready line, block until SIGINT or SIGTERM, then stop it."""
    done = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: done.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        fake.start()
        host, port = fake.address
        kind = fake.listen.split(":", 1)[0]
        if announce:
            print(f"fake {fake.flavor} autopilot listening on {kind}:{host}:{port} "
                  f"(time_scale {fake.time_scale:g})", flush=True)
        done.wait()
    finally:
        fake.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code (2 for bad arguments)."""
    args = build_parser().parse_args(argv)
    try:
        fake = FakeAutopilot(
            flavor=args.flavor, listen=args.listen, time_scale=args.time_scale,
            seed=args.seed, home_lat_deg=args.home_lat, home_lon_deg=args.home_lon,
            home_alt_m=args.home_alt, peer=parse_peer(args.peer), ready_after_s=args.ready_after,
            signing_store=args.signing_store, usb=args.usb, drag_per_s=args.drag_per_s,
            max_accel_m_s2=args.max_accel,
        )
        apply_params(fake, parse_params(args.param))
        run(fake)
    except SitlError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
