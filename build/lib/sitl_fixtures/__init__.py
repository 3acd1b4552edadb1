"""A fake PX4 / ArduCopter autopilot on MAVLink 2 and a simulated camera.

Independent of `gcs`, `planner` and `estimator` (docs/architecture.md#packages): built
only on pymavlink and numpy, so tests against it exercise the real protocol.

    from sitl_fixtures import FakeAutopilot
    with FakeAutopilot(flavor="px4", listen="udpin:127.0.0.1:0", time_scale=5.0) as fake:
        host, port = fake.address

Conventions: vehicle truth in NED metres about home (x north, y east, z
down); simulated seconds for physics and the OFFBOARD timeout; wall seconds
for everything on the link (heartbeats, stream intervals, faults, mission
retries). Errors derive from `sitl_fixtures.errors.SitlError`.
"""

from sitl_fixtures.autopilot import FakeAutopilot, VehicleTruth
from sitl_fixtures.camera import CameraSpec, Frame, SimulatedCamera
from sitl_fixtures.errors import ConfigError, NotRunningError, SitlError, TransportError
from sitl_fixtures.faults import Faults
from sitl_fixtures.mission import MissionItem

__all__ = [
    "CameraSpec",
    "Frame",
    "SimulatedCamera",
    "ConfigError",
    "FakeAutopilot",
    "Faults",
    "MissionItem",
    "NotRunningError",
    "SitlError",
    "TransportError",
    "VehicleTruth",
]
