"""The ground station's side of MAVLink to a PX4 or ArduPilot quadcopter (docs/architecture.md#the-link-to-a-vehicle).

A MAVLink client and nothing more (it knows nothing of planning: flights are
:mod:`gcs.flight`, adaptive replanning :mod:`gcs.adaptive`). One module per
capability, in the spirit of MAVSDK-Python:

- ``transport``      byte pipes (UDP in/out, TCP, serial) and pymavlink connection strings;
- ``codec``          pymavlink's generated MAVLink 2 codec on a transport, signing, the .tlog format;
- ``connection``     ``VehicleLink``: reader thread, GCS heartbeat, heartbeat-loss watchdog, waiters;
- ``telemetry``      the immutable ``VehicleState`` and its subscribers;
- ``flavors``        what differs between PX4 and ArduCopter, as data on a ``Flavor``;
- ``commands``       COMMAND_LONG with ACK matching and retries; arm, set_mode, takeoff;
- ``readiness``      the telemetry streams a flight needs and the ready-to-arm checks;
- ``params``         PARAM_* read and write; ``limits`` the vehicle's speed limits against a plan's;
- ``failsafe``       the vehicle's own offboard-loss action while a ground station streams;
- ``operator``       one-shot operator commands (arm, take off, hold, land, return) with their effect awaited;
- ``setpoints``      a curve -> SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (frames, yaw, feed-forward);
- ``playback``       the clock warp that starts and ends a curve from rest on its own path;
- ``streamer``       the fixed-rate, drift-free setpoint thread with its mode checks;
- ``vehicle_clock``  the flight clock on the vehicle's own ``time_boot_ms`` (plans paced on the vehicle's time);
- ``mission_upload`` waypoint sampling with a chord-error bound and the mission protocol;
- ``signing``        MAVLink 2 signing: key files, persisted timestamps, refusal counters;
- ``provisioning``   SETUP_SIGNING: a key given to a disarmed vehicle, and proof that it signs;
- ``errors``         the one exception hierarchy (``LinkError`` and its subclasses).

Frames: mission x east / y north, psi CCW from +x; MAVLink NED with yaw = pi/2 - psi.

This module is the face other packages import (``from gcs.link import VehicleLink``).
Its names load on first use, so ``import gcs.link`` costs nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gcs.faces import lazy_face

if TYPE_CHECKING:
    from gcs.link import commands, provisioning, signing
    from gcs.link.codec import read_tlog
    from gcs.link.connection import VehicleLink
    from gcs.link.drag import (
        DragEstimate,
        DragEstimator,
        DragFigure,
        drag_from_summary,
        simulator_drag,
        thrust_accel_xy,
    )
    from gcs.link.errors import (
        CommandDenied,
        CommandTimeout,
        ConnectionLost,
        LinkError,
        MissingTelemetry,
        MissionUploadError,
        ModeChangeRejected,
        NotReadyToArm,
        OperatorCommandFailed,
        ParameterError,
        ParameterNotFound,
        ParameterSetFailed,
        PhaseTimeout,
        PlanExceedsLimits,
        PreflightError,
        UnexpectedMode,
    )
    from gcs.link.failsafe import offboard_loss_hold
    from gcs.link.flavors import ARDUPILOT, FLAVORS, PX4, Flavor, flavor_from_autopilot, is_armed
    from gcs.link.limits import (
        QUANTITIES,
        FlightKind,
        VehicleLimits,
        bound_by_drag,
        check_plan,
        check_vehicle_for_plan,
        drag_refusal,
        holdable_speed_m_s,
        raised_limits,
        read_vehicle_limits,
    )
    from gcs.link.mission_upload import (
        mission_complete,
        mission_items,
        sample_waypoints,
        upload_mission,
    )
    from gcs.link.operator import Operator, VehicleStatus
    from gcs.link.params import ParamClient
    from gcs.link.playback import TimeWarp
    from gcs.link.readiness import Stream, check_streams, request_streams, streams_for, wait_ready
    from gcs.link.setpoints import (
        LocalTangentPlane,
        SetpointEncoder,
        Setpoints,
        VehicleHome,
        hold_setpoint,
        plan_setpoints,
    )
    from gcs.link.streamer import ConstantSource, PlanSource, SetpointStreamer
    from gcs.link.telemetry import Telemetry, VehicleState
    from gcs.link.transport import (
        Endpoint,
        SerialTransport,
        TcpTransport,
        Transport,
        UdpInTransport,
        UdpOutTransport,
        open_transport,
        parse_connection_string,
    )
    from gcs.link.vehicle_clock import VehicleClock

_MODULE_OF = {
    "commands": "gcs.link.commands",
    "read_tlog": "gcs.link.codec",
    "VehicleLink": "gcs.link.connection",
    "CommandDenied": "gcs.link.errors",
    "CommandTimeout": "gcs.link.errors",
    "ConnectionLost": "gcs.link.errors",
    "LinkError": "gcs.link.errors",
    "MissingTelemetry": "gcs.link.errors",
    "MissionUploadError": "gcs.link.errors",
    "ModeChangeRejected": "gcs.link.errors",
    "NotReadyToArm": "gcs.link.errors",
    "OperatorCommandFailed": "gcs.link.errors",
    "ParameterError": "gcs.link.errors",
    "ParameterNotFound": "gcs.link.errors",
    "ParameterSetFailed": "gcs.link.errors",
    "PhaseTimeout": "gcs.link.errors",
    "PlanExceedsLimits": "gcs.link.errors",
    "PreflightError": "gcs.link.errors",
    "UnexpectedMode": "gcs.link.errors",
    "DragEstimate": "gcs.link.drag",
    "DragEstimator": "gcs.link.drag",
    "DragFigure": "gcs.link.drag",
    "drag_from_summary": "gcs.link.drag",
    "simulator_drag": "gcs.link.drag",
    "thrust_accel_xy": "gcs.link.drag",
    "offboard_loss_hold": "gcs.link.failsafe",
    "ARDUPILOT": "gcs.link.flavors",
    "FLAVORS": "gcs.link.flavors",
    "PX4": "gcs.link.flavors",
    "Flavor": "gcs.link.flavors",
    "flavor_from_autopilot": "gcs.link.flavors",
    "is_armed": "gcs.link.flavors",
    "VehicleLimits": "gcs.link.limits",
    "QUANTITIES": "gcs.link.limits",
    "FlightKind": "gcs.link.limits",
    "check_plan": "gcs.link.limits",
    "check_vehicle_for_plan": "gcs.link.limits",
    "drag_refusal": "gcs.link.limits",
    "bound_by_drag": "gcs.link.limits",
    "holdable_speed_m_s": "gcs.link.limits",
    "raised_limits": "gcs.link.limits",
    "read_vehicle_limits": "gcs.link.limits",
    "mission_complete": "gcs.link.mission_upload",
    "mission_items": "gcs.link.mission_upload",
    "sample_waypoints": "gcs.link.mission_upload",
    "upload_mission": "gcs.link.mission_upload",
    "Operator": "gcs.link.operator",
    "VehicleStatus": "gcs.link.operator",
    "ParamClient": "gcs.link.params",
    "TimeWarp": "gcs.link.playback",
    "Stream": "gcs.link.readiness",
    "check_streams": "gcs.link.readiness",
    "request_streams": "gcs.link.readiness",
    "streams_for": "gcs.link.readiness",
    "wait_ready": "gcs.link.readiness",
    "signing": "gcs.link.signing",
    "provisioning": "gcs.link.provisioning",
    "LocalTangentPlane": "gcs.link.setpoints",
    "SetpointEncoder": "gcs.link.setpoints",
    "Setpoints": "gcs.link.setpoints",
    "VehicleHome": "gcs.link.setpoints",
    "hold_setpoint": "gcs.link.setpoints",
    "plan_setpoints": "gcs.link.setpoints",
    "ConstantSource": "gcs.link.streamer",
    "PlanSource": "gcs.link.streamer",
    "SetpointStreamer": "gcs.link.streamer",
    "Telemetry": "gcs.link.telemetry",
    "VehicleState": "gcs.link.telemetry",
    "VehicleClock": "gcs.link.vehicle_clock",
    "Endpoint": "gcs.link.transport",
    "SerialTransport": "gcs.link.transport",
    "TcpTransport": "gcs.link.transport",
    "Transport": "gcs.link.transport",
    "UdpInTransport": "gcs.link.transport",
    "UdpOutTransport": "gcs.link.transport",
    "open_transport": "gcs.link.transport",
    "parse_connection_string": "gcs.link.transport",
}

__all__ = [
    "ARDUPILOT",
    "CommandDenied",
    "CommandTimeout",
    "ConnectionLost",
    "ConstantSource",
    "DragEstimate",
    "DragEstimator",
    "DragFigure",
    "Endpoint",
    "FLAVORS",
    "Flavor",
    "FlightKind",
    "LinkError",
    "LocalTangentPlane",
    "MissingTelemetry",
    "MissionUploadError",
    "ModeChangeRejected",
    "NotReadyToArm",
    "Operator",
    "OperatorCommandFailed",
    "PX4",
    "ParamClient",
    "ParameterError",
    "ParameterNotFound",
    "ParameterSetFailed",
    "PhaseTimeout",
    "PlanExceedsLimits",
    "PlanSource",
    "PreflightError",
    "QUANTITIES",
    "SerialTransport",
    "SetpointEncoder",
    "SetpointStreamer",
    "Setpoints",
    "Stream",
    "TcpTransport",
    "Telemetry",
    "TimeWarp",
    "Transport",
    "UdpInTransport",
    "UdpOutTransport",
    "UnexpectedMode",
    "VehicleClock",
    "VehicleHome",
    "VehicleLimits",
    "VehicleLink",
    "VehicleState",
    "VehicleStatus",
    "bound_by_drag",
    "check_plan",
    "check_streams",
    "check_vehicle_for_plan",
    "commands",
    "drag_from_summary",
    "drag_refusal",
    "flavor_from_autopilot",
    "hold_setpoint",
    "holdable_speed_m_s",
    "is_armed",
    "mission_complete",
    "mission_items",
    "offboard_loss_hold",
    "open_transport",
    "parse_connection_string",
    "plan_setpoints",
    "provisioning",
    "raised_limits",
    "read_tlog",
    "read_vehicle_limits",
    "request_streams",
    "sample_waypoints",
    "signing",
    "simulator_drag",
    "streams_for",
    "thrust_accel_xy",
    "upload_mission",
    "wait_ready",
]


__getattr__ = lazy_face(__name__, _MODULE_OF)
