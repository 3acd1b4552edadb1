"""Frames (docs/formats.md#frames-and-units), custom-mode encodings, waypoint sampling bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from link_support import CaptureTransport
from numpy.testing import assert_allclose

from gcs.flight.report import distance_to_curve, tracking_stats
from gcs.link import (
    ARDUPILOT,
    PX4,
    LocalTangentPlane,
    SetpointEncoder,
    flavor_from_autopilot,
    hold_setpoint,
    mission_items,
    plan_setpoints,
    sample_waypoints,
)
from gcs.link.codec import make_codec
from gcs.link.setpoints import TYPE_MASK_FULL, TYPE_MASK_POSITION_YAW, wrap_pi, yaw_from_psi
from planner import Trajectory

BEND = Trajectory([[5, 100], [60, 100], [100, 170], [150, 100], [195, 100]], 30.0)


def test_yaw_is_half_pi_minus_psi_wrapped_to_open_closed_pi():
    psi = np.array([0.0, math.pi / 2, -math.pi / 2, math.pi, 3 * math.pi / 4])
    assert_allclose(yaw_from_psi(psi), [math.pi / 2, 0.0, math.pi, -math.pi / 2, -math.pi / 4], atol=1e-12)
    assert wrap_pi(np.array([-math.pi]))[0] == math.pi
    assert_allclose(wrap_pi(np.array([3 * math.pi, -3 * math.pi / 2])), [math.pi, math.pi / 2])


def test_plan_setpoints_map_east_north_to_ned_with_feed_forward():
    # a straight eastward line: x 0 -> 32 m in 4 s, y = 8
    line = Trajectory([[0, 8], [32, 8]], 4.0)
    sp = plan_setpoints(line, np.array([0.0, 2.0]), altitude_m=16.0)
    assert_allclose(sp.position_ned_m, [[8, 0, -16], [8, 16, -16]])
    assert_allclose(sp.velocity_ned_m_s, [[0, 8, 0], [0, 8, 0]])
    assert_allclose(sp.accel_ned_m_s2, np.zeros((2, 3)))
    assert_allclose(sp.yaw_rad, [math.pi / 2] * 2)  # heading east
    assert_allclose(sp.yaw_rate_rad_s, [0, 0])
    assert sp.type_mask == TYPE_MASK_FULL


def test_yaw_rate_is_minus_omega_on_the_bend():
    t = np.linspace(0.0, 30.0, 31)
    sp = plan_setpoints(BEND, t, altitude_m=20.0)
    assert_allclose(sp.yaw_rate_rad_s, -BEND.turn_rate(t))
    # finite difference of the yaw agrees with the yaw rate (unwrap avoids the +-pi seam)
    dt = 1e-4
    yaw2 = plan_setpoints(BEND, t[1:-1] + dt, altitude_m=20.0).yaw_rad
    yaw1 = plan_setpoints(BEND, t[1:-1] - dt, altitude_m=20.0).yaw_rad
    fd = np.unwrap(np.stack([yaw1, yaw2]), axis=0)
    assert_allclose((fd[1] - fd[0]) / (2 * dt), sp.yaw_rate_rad_s[1:-1], atol=1e-5)


def test_yaw_is_carried_over_where_the_curve_stops():
    # starts at rest (repeated control point): the first yaw is the one just after
    stop_start = Trajectory([[0, 0], [0, 0], [0, 10], [10, 10]], 4.0)
    sp = plan_setpoints(stop_start, np.array([0.0, 0.05]), altitude_m=5.0)
    assert np.isfinite(sp.yaw_rad).all()
    assert sp.yaw_rad[0] == sp.yaw_rad[1]
    assert sp.yaw_rate_rad_s[0] == 0.0


def test_hold_setpoint_ignores_velocity_acceleration_and_yaw_rate():
    sp = hold_setpoint(np.array([1.0, 2.0, -3.0]), yaw_rad=0.5)
    assert sp.type_mask == TYPE_MASK_POSITION_YAW == 2552
    assert_allclose(sp.position_ned_m, [[1, 2, -3]])


def _round_trip(msg):
    cap = CaptureTransport()
    mav = make_codec(cap, system_id=255, component_id=190)
    mav.send(msg)
    parser = make_codec(CaptureTransport(), system_id=1, component_id=1)
    (decoded,) = parser.parse_buffer(cap.packets[0])
    return decoded


def test_local_ned_message_on_the_wire():
    mav = make_codec(CaptureTransport(), system_id=255, component_id=190)
    sp = plan_setpoints(BEND, np.array([15.0]), altitude_m=20.0)
    msg = SetpointEncoder(mav).encode(sp, time_boot_ms=1234, target_system=1, target_component=1)
    got = _round_trip(msg)
    assert got.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (got.coordinate_frame, got.type_mask, got.time_boot_ms) == (1, 0, 1234)
    assert_allclose([got.x, got.y, got.z], sp.position_ned_m[0], rtol=1e-6)
    assert_allclose([got.vx, got.vy, got.vz], sp.velocity_ned_m_s[0], rtol=1e-6)
    assert_allclose([got.afx, got.afy, got.afz], sp.accel_ned_m_s2[0], rtol=1e-6, atol=1e-6)
    assert_allclose([got.yaw, got.yaw_rate], [sp.yaw_rad[0], sp.yaw_rate_rad_s[0]], rtol=1e-6)


def test_global_int_message_and_tangent_plane():
    plane = LocalTangentPlane(lat_deg=45.0, lon_deg=7.0)
    lat, lon = plane.to_geodetic(np.array([[0.0, 0.0], [0.0, 1000.0], [1000.0, 0.0]]))
    assert_allclose([lat[0], lon[0]], [45.0, 7.0], atol=1e-12)
    # 1 km north is 1000 / 111132 deg of latitude at 45 deg (meridian arc, WGS-84)
    assert_allclose(lat[1] - 45.0, 1000.0 / 111_132.0, rtol=2e-4)
    assert_allclose(lon[2] - 7.0, 1000.0 / (111_412.8 * math.cos(math.radians(45.0))), rtol=2e-3)
    back = plane.to_mission(lat, lon)
    assert_allclose(back, [[0, 0], [0, 1000], [1000, 0]], atol=1e-6)
    mav = make_codec(CaptureTransport(), system_id=255, component_id=190)
    sp = plan_setpoints(BEND, np.array([0.0]), altitude_m=20.0)
    got = _round_trip(SetpointEncoder(mav, plane=plane).encode(sp, time_boot_ms=0, target_system=1, target_component=1))
    assert got.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
    assert got.coordinate_frame == 6
    assert_allclose(plane.to_mission(np.array([got.lat_int * 1e-7]), np.array([got.lon_int * 1e-7])), [[5, 100]], atol=0.02)
    assert got.alt == pytest.approx(20.0)


def test_px4_custom_mode_bits_and_ardupilot_numbers():
    assert PX4.heartbeat_custom_mode("OFFBOARD") == 6 << 16
    assert PX4.heartbeat_custom_mode("AUTO.LOITER") == (4 << 16) | (3 << 24)
    assert PX4.decode_mode((4 << 16) | (5 << 24)) == "AUTO.RTL"
    assert PX4.encode_mode("auto.mission") == (1, 4, 4)
    assert ARDUPILOT.heartbeat_custom_mode("GUIDED") == 4
    assert ARDUPILOT.decode_mode(17) == "BRAKE"
    for flavor in (PX4, ARDUPILOT):
        for mode in flavor.modes:
            assert flavor.decode_mode(flavor.heartbeat_custom_mode(mode)) == mode
    assert PX4.decode_mode(99 << 16).startswith("UNKNOWN(")
    assert flavor_from_autopilot(12) is PX4 and flavor_from_autopilot(3) is ARDUPILOT
    assert flavor_from_autopilot(8) is None
    with pytest.raises(ValueError, match="unknown PX4 mode 'GUIDED'"):
        PX4.encode_mode("GUIDED")


@pytest.mark.parametrize("tolerance_m", [2.0, 0.5, 0.125])
def test_waypoint_polyline_stays_within_tolerance_of_the_curve(tolerance_m):
    t_wp, wp = sample_waypoints(BEND, tolerance_m=tolerance_m)
    assert_allclose(wp[0], [5, 100])
    assert_allclose(wp[-1], [195, 100])
    # densely sample the curve and measure the distance to the polyline
    dense_t = np.linspace(0.0, 30.0, 6001)
    dense = BEND.position(dense_t)
    a, b = wp[:-1], wp[1:]
    ab = b - a
    u = np.clip(np.einsum("mkd,kd->mk", dense[:, None] - a, ab) / np.einsum("kd,kd->k", ab, ab), 0, 1)
    dist = np.linalg.norm(dense[:, None] - (a + u[..., None] * ab), axis=2).min(axis=1)
    assert dist.max() <= tolerance_m
    assert dist.max() > tolerance_m / 16  # not absurdly over-sampled


def test_mission_items_local_and_global_with_ardupilot_home_slot():
    wp = np.array([[5.0, 100.0], [195.0, 100.0]])
    local = mission_items(wp, altitude_m=20.0)
    assert [(it.seq, it.frame, it.x, it.y) for it in local] == [(0, 1, 1_000_000, 50_000), (1, 1, 1_000_000, 1_950_000)]
    plane = LocalTangentPlane(lat_deg=45.0, lon_deg=7.0)
    glob = mission_items(wp, altitude_m=20.0, plane=plane, home_item=True)
    assert [it.seq for it in glob] == [0, 1, 2] and glob[1].frame == 6
    assert_allclose(plane.to_mission(np.array([glob[2].x * 1e-7]), np.array([glob[2].y * 1e-7])), [[195, 100]], atol=0.02)


def test_tracking_statistics_against_hand_computed_offsets():
    t = np.linspace(0.0, 30.0, 61)
    # samples 1 m north of the plan: every error is exactly 1 m
    pos = BEND.position(t) + np.array([0.0, 1.0])
    stats = tracking_stats(BEND, plan_time_s=t, position_m=pos, altitude_m=np.full(61, 19.5), target_altitude_m=20.0)
    assert stats.samples == 61
    assert_allclose([stats.median_m, stats.p95_m, stats.max_m, stats.rms_m], [1, 1, 1, 1], atol=1e-12)
    assert stats.path_max_m <= 1.0 + 1e-9
    assert stats.altitude_error_max_m == pytest.approx(0.5)
    assert_allclose(distance_to_curve(BEND, BEND.position(t)), 0.0, atol=0.02)
    assert tracking_stats(BEND, plan_time_s=np.array([-1.0]), position_m=np.zeros((1, 2)), altitude_m=np.zeros(1), target_altitude_m=1.0) is None


def test_time_warp_starts_and_ends_at_rest_on_the_path_never_faster():
    from gcs.link import TimeWarp

    warp = TimeWarp.for_plan(BEND, accel_m_s2=2.0)
    v0, v1 = BEND.speed(np.array([0.0, 30.0]))
    assert warp.ramp_in_s == pytest.approx(v0 / 2.0) and warp.ramp_out_s == pytest.approx(v1 / 2.0)
    assert warp.total_s == pytest.approx(30.0 + (warp.ramp_in_s + warp.ramp_out_s) / 2)
    tau = np.linspace(0.0, warp.total_s, 4001)
    t, rate, rate_dot = warp.evaluate(tau)
    assert t[0] == 0.0 and t[-1] == pytest.approx(30.0) and np.all(np.diff(t) >= 0)
    assert rate[0] == 0.0 and rate[-1] == pytest.approx(0.0, abs=1e-12) and rate.max() <= 1.0
    assert_allclose(np.gradient(t, tau), rate, atol=2e-3)  # rate is dt/dtau
    sp = plan_setpoints(BEND, t, altitude_m=20.0, rate=rate, rate_dot_per_s=rate_dot)
    speed = np.linalg.norm(sp.velocity_ned_m_s, axis=1)
    assert np.all(speed <= BEND.speed(t) + 1e-9)  # never faster than planned: certificates hold
    assert_allclose(sp.position_ned_m[:, :2][:, ::-1], BEND.position(t))  # on the path
    # acceleration feed-forward is the derivative of the velocity feed-forward (chain rule)
    fd = np.gradient(sp.velocity_ned_m_s, tau, axis=0)
    inner = (tau > warp.ramp_in_s + 0.05) & (tau < warp.total_s - warp.ramp_out_s - 0.05)
    ramp = (tau > 0.05) & (tau < warp.ramp_in_s - 0.05)
    for mask in (inner, ramp):
        assert_allclose(fd[mask], sp.accel_ned_m_s2[mask], atol=0.02)


def test_time_warp_rejects_ramps_longer_than_the_plan():
    from gcs.link import TimeWarp

    with pytest.raises(ValueError, match="exceed the plan"):
        TimeWarp(4.0, ramp_in_s=6.0, ramp_out_s=6.0)
    short = TimeWarp.for_plan(Trajectory([[0, 0], [100, 0]], 2.0), accel_m_s2=1.0)  # 50 m/s, 50 s ramps
    assert (short.ramp_in_s + short.ramp_out_s) / 2 <= 0.5 * 2.0 + 1e-12


def test_the_hand_made_test_curve_is_within_the_matrice_100_limits():
    # docs/formats.md#mission-file-v1 vehicle preset dji-matrice-100: 17 m/s, 150 deg/s (thesis table 5.1)
    t = np.linspace(0.0, 30.0, 3001)
    assert BEND.speed(t).max() < 17.0  # 7.33 m/s at the start
    assert np.degrees(np.abs(BEND.turn_rate(t))).max() < 150.0
