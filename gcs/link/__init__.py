"""The ground station's side of MAVLink to a PX4 or ArduPilot quadcopter (docs/architecture.md#the-link-to-a-vehicle).

A MAVLink client and nothing more: flights are :mod:`gcs.flight`, adaptive replanning
:mod:`gcs.adaptive`. One module per capability, in the spirit of MAVSDK-Python:

- ``transport``      byte pipes (UDP in/out, TCP, serial) and pymavlink connection strings;
- ``codec``          pymavlink's generated MAVLink 2 codec on a transport, signing, the .tlog format;
- ``connection``     ``VehicleLink``: reader thread, GCS heartbeat, heartbeat-loss watchdog, waiters;
- ``telemetry``      the immutable ``VehicleState`` and its subscribers;
- ``flavors``        PX4 / ArduCopter custom modes, takeoff style, hold and RTL modes;
- ``commands``       COMMAND_LONG with ACK matching and retries; arm, set_mode, takeoff;
- ``setpoints``      BP -> SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (frames, yaw, feed-forward);
- ``playback``       the clock warp that starts and ends the plan from rest on its own path;
- ``streamer``       the fixed-rate, drift-free setpoint thread with its mode checks;
- ``mission_upload`` waypoint sampling with a chord-error bound and the mission protocol;
- ``errors``         the one exception hierarchy (``LinkError`` and its subclasses).

Frames: mission x east / y north, psi CCW from +x; MAVLink NED with yaw = pi/2 - psi.
Nothing is imported here, so ``import gcs.link`` costs nothing; import the modules.
"""
