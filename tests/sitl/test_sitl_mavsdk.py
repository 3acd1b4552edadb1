"""MAVSDK (a ground-station library written elsewhere) flies the fake in both flavours.

MAVSDK 4 (`mavsdk` on PyPI) is the native C++ library behind ctypes: no
mavsdk_server process and no gRPC port, only the MAVLink connection
``udpout://127.0.0.1:PORT`` to the fake. The script is MAVSDK's ordinary one:
connect, wait for health (is_armable, is_global_position_ok), arm, take off,
offboard as in MAVSDK's own example (one setpoint, then ``offboard.start()``),
upload and run a mission, return to launch, land over home.

ArduPilot differences, as on the real ArduCopter:

- ArduCopter sends nothing it is not asked for, and MAVSDK 4 does not ask for
  SYS_STATUS or the positions on its own (measured on ArduCopter SITL: health
  false and no position 50 s after boot): the test asks with MAVSDK's
  ``telemetry.set_rate_*`` calls (SET_MESSAGE_INTERVAL) before health can
  become true. Setting the MAVn_* stream-rate parameters at run time would not
  do: ArduCopter reads them at boot.
- MAVSDK's offboard plugin drives ArduCopter in GUIDED (its "offboard" there);
  position setpoints work, which is what is tested.
- MAVSDK sends 0, not NaN, in unused COMMAND_LONG params to ArduPilot (NaN
  aborts ArduCopter SITL; see sitl_fixtures/README.md).
- MAVSDK's Mission plugin uploads the items from slot 0, which ArduCopter keeps as
  home: the first item is not flown (measured); the test puts a placeholder first.
  Its mission progress stays unknown on ArduCopter, which streams MISSION_CURRENT
  only in the EXTENDED_STATUS group, so the test watches the vehicle there.
- ``set_return_to_launch_altitude`` writes RTL_ALT_M, which ArduCopter
  4.7.0-dev does not have (its RTL_ALT is in centimetres): the test sets
  RTL_ALT with the Param plugin instead.
- ``offboard.stop()`` and ``action.hold()`` put ArduCopter in BRAKE, and after
  a landing it stays in LAND: it cannot arm in either, so the test flies once.

The same script (health, take-off, offboard from one setpoint, mission, RTL,
land) was run against real PX4 v1.15.2 SIH and passed; there, as here, the
vehicle is in HOLD after the landing and arms again.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import pytest

# A dev dependency (pyproject.toml): imported, not skipped, so a missing MAVSDK fails loudly.
from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.offboard import Offboard, PositionNedYaw
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import Telemetry

from sitl_fixtures import FakeAutopilot

TIME_SCALE = 8.0
READY_AFTER_S = 16.0  # simulated seconds: 2 s of wall time before the vehicle can arm
ALT_M = 5.0
HOME = (45.0, 7.0)
M_PER_DEG_LAT = 111_132.0
# What MAVSDK's telemetry needs from ArduCopter, asked for with its set_rate_* calls (Hz).
ARDUPILOT_RATES = {"health": 2.0, "gps_info": 2.0, "position": 10.0,
                   "position_velocity_ned": 10.0, "attitude_euler": 10.0, "home": 1.0,
                   "in_air": 2.0, "landed_state": 2.0, "battery": 1.0}


def _until(what: str, predicate: Callable[[], bool], timeout_s: float,
           describe: Callable[[], object] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            detail = "" if describe is None else f" ({describe()})"
            raise AssertionError(f"{what}: not within {timeout_s} s{detail}")
        time.sleep(0.05)


@pytest.fixture
def fake_and_system(request: pytest.FixtureRequest):
    flavor = request.param
    # COM_OF_LOSS_T is simulated time: keep it 1 s of wall time, as on a real PX4, so the
    # 20 Hz setpoint resend of MAVSDK's offboard plugin is comfortably inside it.
    params = {"COM_OF_LOSS_T": TIME_SCALE} if flavor == "px4" else {}
    fake = FakeAutopilot(flavor=flavor, listen="udpin:127.0.0.1:0", time_scale=TIME_SCALE,
                         ready_after_s=READY_AFTER_S, seed=0, params=params).start()
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert drone.add_any_connection(f"udpout://127.0.0.1:{fake.address[1]}") == \
            ConnectionResult.SUCCESS
        system = drone.first_autopilot(5.0)
        assert system is not None, "MAVSDK found no autopilot on the fake"
        yield fake, system
    finally:
        drone.destroy()
        fake.stop()


@pytest.mark.parametrize("fake_and_system", ["px4", "ardupilot"], indirect=True)
def test_mavsdk_connects_arms_flies_offboard_mission_land_and_rtl(fake_and_system):
    fake, system = fake_and_system
    telemetry, action = Telemetry(system), Action(system)
    offboard, mission, param = Offboard(system), Mission(system), Param(system)

    # Health: not armable while the estimator settles, armable once it has.
    samples: list[tuple[float, bool]] = []

    def healthy() -> bool:
        health = telemetry.health()
        samples.append((fake.state.time_s, health.is_armable))
        return health.is_armable and health.is_global_position_ok

    if fake.flavor == "ardupilot":
        for name, rate_hz in ARDUPILOT_RATES.items():
            getattr(telemetry, f"set_rate_{name}")(rate_hz)
    else:
        assert fake.state.time_s < READY_AFTER_S
        with pytest.raises(ActionError):  # TEMPORARILY_REJECTED: "Resolve system health failures"
            action.arm()
        _until("a health report", lambda: healthy() or telemetry.health().is_home_position_ok, 3.0)
    _until("health armable and global position ok", healthy, 10.0)
    assert fake.state.ready
    assert all(t >= READY_AFTER_S * fake.profile.prearm_at for t, ok in samples if ok)
    if fake.flavor == "px4":
        assert any(not ok for t, ok in samples if t < READY_AFTER_S)

    # Arm and take off (PX4: TAKEOFF mode to MIS_TAKEOFF_ALT; ArduCopter: GUIDED + NAV_TAKEOFF).
    action.set_takeoff_altitude(ALT_M)
    action.arm()
    _until("armed in telemetry", telemetry.armed, 3.0)
    action.takeoff()
    _until("take-off", lambda: -fake.state.position_ned_m[2] > ALT_M - 0.5, 10.0)

    # Offboard as in MAVSDK's example: one setpoint, then start.
    offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALT_M, 0.0))
    offboard.start()
    assert fake.state.mode == fake.profile.setpoint_mode
    offboard.set_position_ned(PositionNedYaw(10.0, 0.0, -ALT_M, 0.0))
    _until("offboard to (10, 0)",
           lambda: math.dist(fake.state.position_ned_m[:2], (10.0, 0.0)) < 0.5, 10.0)
    offboard.stop()

    # Mission: two waypoints, 20 m north and 5 m north of home, flown in AUTO. MAVSDK's Mission
    # plugin does not add ArduPilot's home slot: ArduCopter takes item 0 as home and flies from
    # item 1 (measured), so on ArduPilot a placeholder goes first.
    north = HOME[0] + 20.0 / M_PER_DEG_LAT
    items = [MissionItem(latitude_deg=lat, longitude_deg=HOME[1], relative_altitude_m=ALT_M,
                         speed_m_s=5.0, is_fly_through=True, acceptance_radius_m=1.0)
             for lat in (north, HOME[0] + 5.0 / M_PER_DEG_LAT)]
    if fake.flavor == "ardupilot":
        items.insert(0, items[-1])
    mission.upload_mission(MissionPlan(items))
    mission.start_mission()
    assert fake.wait_for(lambda s: s.mode == "AUTO", 2.0)
    passed_north = []
    _until("20 m north", lambda: passed_north.append(fake.state.position_ned_m[0]) or
           max(passed_north) > 19.0, 15.0)
    if fake.flavor == "px4":
        _until("mission finished", mission.is_mission_finished, 15.0)
    else:
        # ArduCopter streams MISSION_CURRENT only when asked (EXTENDED_STATUS), which MAVSDK's
        # Mission plugin does not do, so its progress stays unknown there (measured):
        # watch the vehicle instead.
        # (MAVSDK adds a DO_CHANGE_SPEED after each waypoint with a speed.)
        _until("mission finished", lambda: fake.state.mission_current ==
               len(fake.state.mission_items) - 1 and
               math.dist(fake.state.position_ned_m[:2], (5.0, 0.0)) < 1.0, 15.0, lambda: fake.state)
    assert math.dist(fake.state.position_ned_m[:2], (5.0, 0.0)) < 1.5

    # Return to launch: climb to the RTL altitude, fly home; over home, land.
    if fake.flavor == "px4":
        action.set_return_to_launch_altitude(ALT_M + 3.0)
    else:
        # MAVSDK 4.1 writes RTL_ALT_M, a name this ArduCopter 4.7.0-dev lacks (it has RTL_ALT,
        # centimetres): set that one directly.
        param.set_param_int("RTL_ALT", round((ALT_M + 3.0) * 100))
    action.return_to_launch()
    assert fake.wait_for(lambda s: s.mode == "RTL", 2.0)
    _until("RTL home", lambda: math.dist(fake.state.position_ned_m[:2], (0.0, 0.0)) < 1.0, 20.0)
    action.land()
    assert fake.wait_for(lambda s: s.mode == "LAND", 2.0)
    _until("landed and disarmed", lambda: fake.state.landed and not fake.state.armed, 20.0)
    assert math.dist(fake.state.position_ned_m[:2], (0.0, 0.0)) < 1.0
    # After the landing PX4 is in HOLD and arms again (measured); ArduCopter stays in LAND,
    # where it refuses to arm until another mode is chosen.
    if fake.flavor == "px4":
        assert fake.wait_for(lambda s: s.mode == "HOLD", 2.0)
        action.arm()
        assert fake.state.armed
    else:
        assert fake.state.mode == "LAND"
        with pytest.raises(ActionError):
            action.arm()
