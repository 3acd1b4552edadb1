"""One parametrised ``vehicle`` fixture: the fake autopilot in both flavours and the real
PX4 (SIH) and ArduCopter SITL from the SITL builds beside the checkout (``GCS_SITL_DIR``,
by default ``../shared/sitl``), all behind a cuttable UDP relay.

The SITL processes are started once per test module and flavour (PX4 SIH at
``SITL_PX4_SPEEDUP``, ArduCopter at ``SITL_ARDUPILOT_SPEEDUP``), all of those the module's selected tests
need at once when the module begins (they settle, 20-40 s, while the fake's tests run), and
stopped by process id when the module ends (so they do not load the machine while other
tests run); the tests of a flavour run in file order on the same vehicle, so each one
leaves it in a stated state (holding in the air, or landed and disarmed).

Only the tests marked ``sitl_default`` (the plan refused for the limits, the take-off and a
planned plan: one real flight per autopilot) are in the default run, on all four vehicles; the
rest of the matrix is marked ``slow`` (``make test-slow``). The fake's flights are covered in
tests/link and tests/sitl as well. Where ``../shared/sitl`` is
absent (a user's clone) the SITL variants skip and say so; with ``GCS_REQUIRE_SITL=1``
(set by ``.ci/run`` whenever the binaries are there) they fail instead of skipping.
``GCS_SITL_DIR`` points at another SITL directory.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from relay import UdpRelay

from gcs.link import FLAVORS, Flavor, VehicleLink, open_transport
from sitl_fixtures import FakeAutopilot, real_sitl
from tests.real_sitl import SITL_DIR, require_sitl

ROOT = Path(__file__).resolve().parents[2]
SITL_ARDUPILOT_SPEEDUP = 4.0
SITL_PX4_SPEEDUP = 2.0  # lockstep PX4_SIM_SPEED_FACTOR; at 4 its on-time tracking misses 1.5 m
FAKE_TIME_SCALE = 4.0
BACKENDS = ["fake-px4", "fake-ardupilot", "sitl-px4", "sitl-ardupilot"]


@dataclass
class Vehicle:
    """What a flight test needs of a vehicle, whatever is behind it."""

    name: str
    flavor_name: str
    time_scale: float
    relay: UdpRelay
    fake: FakeAutopilot | None = None
    sitl: real_sitl.SitlProcess | None = None
    links: list[VehicleLink] = field(default_factory=list)

    @property
    def flavor(self) -> Flavor:
        return FLAVORS[self.flavor_name]

    @property
    def is_sitl(self) -> bool:
        return self.sitl is not None

    def link(self, tmp_path: Path, **options: object) -> VehicleLink:
        options.setdefault("tlog_path", tmp_path / f"{self.name}-{len(self.links)}.tlog")
        link = VehicleLink(open_transport(self.relay.gcs_url), **options)  # type: ignore[arg-type]
        link.start()
        self.links.append(link)
        return link

    def close_links(self) -> None:
        for link in self.links:
            link.close()
        self.links.clear()

    def pilot_set_mode(self, mode: str) -> None:
        """A second ground station (system 254) switches the mode, as a pilot's RC or GCS would."""
        base, custom, sub = self.flavor.encode_mode(mode)
        pilot = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
        state_sys = self.links[-1].state.system_id if self.links else 1
        state_comp = self.links[-1].state.component_id if self.links else 1
        msg = pilot.command_long_encode(state_sys, state_comp, 176, 0, base, custom, sub, 0, 0, 0, 0)
        for _ in range(3):  # no ack comes back to this sender: send a few times
            self.relay.inject(msg.pack(pilot))
            time.sleep(0.1)


def _start_backend(name: str, tmp_root: Path) -> Vehicle:
    kind, flavor = name.split("-", 1)
    if kind == "fake":
        # PX4's COM_OF_LOSS_T is simulated seconds: scaled, OFFBOARD is lost after 1 s of wall time as
        # on the real PX4 SIH (real time); unscaled, a 250 ms gap of a busy machine ends the flight
        params = {"COM_OF_LOSS_T": 1.0 * FAKE_TIME_SCALE} if flavor == "px4" else {}
        fake = FakeAutopilot(flavor=flavor, listen="udpin:127.0.0.1:0", time_scale=FAKE_TIME_SCALE,  # type: ignore[arg-type]
                             seed=0, params=params)
        fake.start()
        relay = UdpRelay(vehicle_addr=("127.0.0.1", fake.address[1]))
        return Vehicle(name, flavor, FAKE_TIME_SCALE, relay, fake=fake)
    require_sitl(flavor)
    speedup = SITL_ARDUPILOT_SPEEDUP if flavor == "ardupilot" else SITL_PX4_SPEEDUP
    sitl = real_sitl.start(flavor, SITL_DIR, tmp_root / name, speedup=speedup)  # type: ignore[arg-type]
    relay = UdpRelay(vehicle_port=sitl.gcs_port)
    return Vehicle(name, flavor, speedup, relay, sitl=sitl)


HERE = Path(__file__).resolve().parent


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark ``slow`` the flight tests not marked ``sitl_default``; one xdist group per vehicle.

    A vehicle's tests run in file order on one worker (each leaves the vehicle in a stated
    state for the next); the four vehicles fly on different workers at once.
    """
    for item in items:
        if not item.path.is_relative_to(HERE):
            continue
        if not item.get_closest_marker("sitl_default"):
            item.add_marker(pytest.mark.slow)
        callspec = getattr(item, "callspec", None)
        backend = callspec.params.get("vehicle") if callspec is not None else None
        if backend is not None:
            item.add_marker(pytest.mark.xdist_group(f"flight-{backend}"))


_BACKENDS: dict[str, Future[Vehicle]] = {}


@pytest.fixture(scope="module")
def _backend_pool(request: pytest.FixtureRequest,
                  tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Future[Vehicle]]]:
    """The module's vehicles, by backend name; the real SITL ones its selected tests use boot now."""
    pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="sitl-boot")
    for name in _sitl_backends_selected(request):
        _BACKENDS[name] = pool.submit(_start_backend, name, tmp_path_factory.mktemp("sitl"))
    yield _BACKENDS
    pool.shutdown(wait=True)
    for future in _BACKENDS.values():
        if future.exception() is not None:
            continue
        vehicle = future.result()
        vehicle.close_links()
        vehicle.relay.close()
        if vehicle.fake is not None:
            vehicle.fake.stop()
        if vehicle.sitl is not None:
            vehicle.sitl.stop()
    _BACKENDS.clear()


def _sitl_backends_selected(request: pytest.FixtureRequest) -> list[str]:
    """The real-SITL backends that the selected tests of the requesting module fly on.

    Under xdist a worker does not know which groups it will be given: none boots ahead, and
    each SITL boots on the worker that flies it, at its first test.
    """
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return []
    names = set()
    for item in request.session.items:
        callspec = getattr(item, "callspec", None)
        if item.path == request.path and callspec is not None:
            names.add(str(callspec.params.get("vehicle", "")))
    return sorted(n for n in names if n.startswith("sitl-"))


@pytest.fixture(params=BACKENDS)
def vehicle(request: pytest.FixtureRequest, _backend_pool: dict[str, Future[Vehicle]],
            tmp_path_factory: pytest.TempPathFactory) -> Iterator[Vehicle]:
    name = request.param
    if name not in _backend_pool:
        done: Future[Vehicle] = Future()
        try:
            done.set_result(_start_backend(name, tmp_path_factory.mktemp("sitl")))
        except (Exception, pytest.skip.Exception, pytest.fail.Exception) as exc:
            # a skip or a failure: every later test on this backend says the same, at once
            done.set_exception(exc)
        _backend_pool[name] = done
    veh = _backend_pool[name].result()
    if veh.sitl is not None and not veh.sitl.alive():
        pytest.fail(f"{name} SITL died earlier in the session; log:\n{veh.sitl.log_tail()}")
    veh.relay.restore()
    yield veh
    veh.relay.restore()
    veh.close_links()
