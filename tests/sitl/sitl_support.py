"""Constants of the fake-autopilot tests (imported as ``sitl_support``; a conftest is not a module to import)."""

from pymavlink import mavutil

mavlink = mavutil.mavlink

POSITION_ONLY = 0b110111111000  # SET_POSITION_TARGET_* type mask: position only (velocity, acceleration, yaw ignored)
