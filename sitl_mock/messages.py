"""The messages a simulated vehicle sends, built from its state: one function per message id.

Pure apart from :meth:`Vehicle.telemetry` (one sensor sample per step, shared by every message
of that step): :func:`build` takes the sample once, then the message's row of
:data:`BUILDERS` turns it into a pymavlink message. A new message is one function and one row;
``endpoint.SENDABLE`` and the stream groups decide when it goes out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.sensors import Telemetry
from sitl_mock.vehicle import Vehicle

FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # "4.5.7-official"


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What a builder reads: the vehicle, this step's telemetry sample, and the link's clock."""

    vehicle: Vehicle
    tm: Telemetry
    t_ms: int
    """time_boot_ms as the 32-bit field carries it."""
    boot_unix_us: int
    """The server's wall clock at boot [µs since the epoch] (SYSTEM_TIME and friends)."""
    instance: int


def _i16(x: float) -> int:
    if not math.isfinite(x):
        return 0
    return max(-32768, min(32767, int(x)))


def heartbeat(v: Vehicle) -> Any:
    """HEARTBEAT: type, autopilot, mode flags, custom mode, MAV_STATE."""
    base = apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | apm.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    base |= apm.MAV_MODE_FLAG_STABILIZE_ENABLED
    if v.mode in (4, 3, 6):
        base |= apm.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= apm.MAV_MODE_FLAG_SAFETY_ARMED
    return apm.MAVLink_heartbeat_message(
        apm.MAV_TYPE_QUADROTOR,
        apm.MAV_AUTOPILOT_ARDUPILOTMEGA,
        base,
        int(v.mode),
        int(v.system_status),
        3,
    )


def autopilot_version(instance: int) -> Any:
    """AUTOPILOT_VERSION: the capabilities ArduCopter reports, a "MOCK" uid per instance."""
    caps = (
        apm.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | apm.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | apm.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | apm.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | apm.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | apm.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | apm.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | apm.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
        | apm.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | apm.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | apm.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    )
    uid = 0x4D4F434B00000000 | (instance & 0xFFFF)  # "MOCK" + instance
    return apm.MAVLink_autopilot_version_message(
        caps,
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0x1209,
        0x5740,
        uid,
        [0] * 18,
    )


def _local_position_ned(s: Snapshot) -> Any:
    t_ms, pos, vel = s.t_ms, s.tm.pos_ned_m, s.tm.vel_ned_m_s
    return apm.MAVLink_local_position_ned_message(t_ms, *pos, *vel)


def _attitude(s: Snapshot) -> Any:
    tm, t_ms = s.tm, s.t_ms
    return apm.MAVLink_attitude_message(
        t_ms, tm.roll_rad, tm.pitch_rad, tm.yaw_rad, 0.0, 0.0, 0.0
    )


def _global_position_int(s: Snapshot) -> Any:
    v, tm, t_ms, pos, vel = s.vehicle, s.tm, s.t_ms, s.tm.pos_ned_m, s.tm.vel_ned_m_s
    lat, lon, alt = v.ned_to_global(pos)
    rel = v.home_ned_m[2] - pos[2]
    hdg = int(math.degrees(tm.yaw_rad) % 360.0 * 100) % 36000
    return apm.MAVLink_global_position_int_message(
        t_ms,
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        int(rel * 1000),
        _i16(vel[0] * 100),
        _i16(vel[1] * 100),
        _i16(vel[2] * 100),
        hdg,
    )


def _sys_status(s: Snapshot) -> Any:
    v, tm = s.vehicle, s.tm
    # gyro, accel, mag, baro, GPS, RC, motors, AHRS, battery, pre-arm (as ArduCopter)
    sensors = 0x0020_FC2F | apm.MAV_SYS_STATUS_PREARM_CHECK
    health = sensors | apm.MAV_SYS_STATUS_GEOFENCE  # no fence, so no breach
    if not v.ekf_ready:
        health &= ~(apm.MAV_SYS_STATUS_AHRS | apm.MAV_SYS_STATUS_PREARM_CHECK)
    return apm.MAVLink_sys_status_message(
        sensors,
        sensors,
        health,
        250,
        12600 - int(400 * tm.thrust_frac),
        int(100 + 1500 * tm.thrust_frac),
        95,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def _system_time(s: Snapshot) -> Any:
    v, t_ms = s.vehicle, s.t_ms
    return apm.MAVLink_system_time_message(s.boot_unix_us + int(v.time_s * 1e6), t_ms)


def _vfr_hud(s: Snapshot) -> Any:
    v, tm, pos, vel = s.vehicle, s.tm, s.tm.pos_ned_m, s.tm.vel_ned_m_s
    gs = math.hypot(vel[0], vel[1])
    return apm.MAVLink_vfr_hud_message(
        gs,
        gs,
        int(math.degrees(tm.yaw_rad) % 360.0),
        int(100 * tm.thrust_frac),
        v.ekf_origin.alt_m - pos[2],
        -vel[2],
    )


def _ekf_status_report(s: Snapshot) -> Any:
    v = s.vehicle
    var = 0.05 if v.ekf_ready else 1.5
    return apm.MAVLink_ekf_status_report_message(v.ekf_flags, var, var, var, var, 0.0, 0.0)


def _home_position(s: Snapshot) -> Any:
    v = s.vehicle
    lat, lon, alt = v.ned_to_global(v.home_ned_m)
    return apm.MAVLink_home_position_message(
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        *v.home_ned_m,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        s.boot_unix_us + int(v.time_s * 1e6),
    )


def _gps_global_origin(s: Snapshot) -> Any:
    v = s.vehicle
    o = v.ekf_origin
    return apm.MAVLink_gps_global_origin_message(
        int(o.lat_deg * 1e7),
        int(o.lon_deg * 1e7),
        int(o.alt_m * 1000),
        s.boot_unix_us + int(v.time_s * 1e6),
    )


def _gps_raw_int(s: Snapshot) -> Any:
    v, pos, vel = s.vehicle, s.tm.pos_ned_m, s.tm.vel_ned_m_s
    lat, lon, alt = v.ned_to_global(pos)
    return apm.MAVLink_gps_raw_int_message(
        int(v.time_s * 1e6),
        3 if v.ekf_ready else 1,
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        121,
        65535,
        int(math.hypot(vel[0], vel[1]) * 100),
        65535,
        10,
    )


def _autopilot_version(s: Snapshot) -> Any:
    return autopilot_version(s.instance)


def _battery_status(s: Snapshot) -> Any:
    tm = s.tm
    volt = 12600 - int(400 * tm.thrust_frac)
    return apm.MAVLink_battery_status_message(
        0,
        0,
        0,
        32767,
        [volt] + [65535] * 9,
        int(100 + 1500 * tm.thrust_frac),
        -1,
        -1,
        95,
    )


def _extended_sys_state(s: Snapshot) -> Any:
    v = s.vehicle
    if not v.armed or v.land_complete:
        landed = apm.MAV_LANDED_STATE_ON_GROUND
    else:
        landed = apm.MAV_LANDED_STATE_IN_AIR
    return apm.MAVLink_extended_sys_state_message(0, landed)


def _vibration(s: Snapshot) -> Any:
    v = s.vehicle
    return apm.MAVLink_vibration_message(int(v.time_s * 1e6), 0.01, 0.01, 0.01, 0, 0, 0)


def _wind(s: Snapshot) -> Any:
    v = s.vehicle
    g = v.state.gust_ned_m_s
    ws = v.derived.phys.wind_steady_ned_m_s
    wn, we, wd = g[0] + ws[0], g[1] + ws[1], g[2] + ws[2]
    direction = math.degrees(math.atan2(-we, -wn)) % 360.0
    return apm.MAVLink_wind_message(direction, math.hypot(wn, we), -wd)


def _raw_imu(s: Snapshot) -> Any:
    v = s.vehicle
    return apm.MAVLink_raw_imu_message(
        int(v.time_s * 1e6), 0, 0, -1000, 0, 0, 0, 200, 0, 400
    )


def _scaled_pressure(s: Snapshot) -> Any:
    t_ms, pos = s.t_ms, s.tm.pos_ned_m
    return apm.MAVLink_scaled_pressure_message(t_ms, 1013.25 - 0.12 * -pos[2], 0.0, 2500)


def _power_status(s: Snapshot) -> Any:
    return apm.MAVLink_power_status_message(5000, 0, 0)


def _meminfo(s: Snapshot) -> Any:
    return apm.MAVLink_meminfo_message(0, 65535, 131072)


def _mission_current(s: Snapshot) -> Any:
    return apm.MAVLink_mission_current_message(0)


def _servo_output_raw(s: Snapshot) -> Any:
    v, tm = s.vehicle, s.tm
    pwm = 1000 + int(1000 * tm.thrust_frac) if v.armed else 1000
    return apm.MAVLink_servo_output_raw_message(
        int(v.time_s * 1e6) & 0xFFFFFFFF, 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0
    )


def _rc_channels(s: Snapshot) -> Any:
    v, t_ms = s.vehicle, s.t_ms
    ch = [1500, 1500, v.rc_throttle_pwm, 1500] + [1500] * 4 + [0] * 10
    return apm.MAVLink_rc_channels_message(t_ms, 8, *ch, 255)


def _position_target_local_ned(s: Snapshot) -> Any:
    """The target the loops fly (their references) and the client's acceleration and yaw."""
    tg, ctrl = s.vehicle.target, s.vehicle.ctrl
    return apm.MAVLink_position_target_local_ned_message(
        s.t_ms,
        apm.MAV_FRAME_LOCAL_NED,
        0,
        *tuple(ctrl.p_ref),
        *tuple(ctrl.v_ref),
        *tg.accel_ned_m_s2,
        tg.yaw_rad or 0.0,
        tg.yaw_rate_rad_s,
    )


def _position_target_global_int(s: Snapshot) -> Any:
    tg, ctrl = s.vehicle.target, s.vehicle.ctrl
    p_ref = tuple(ctrl.p_ref)
    lat, lon, alt = s.vehicle.ned_to_global((p_ref[0], p_ref[1], p_ref[2]))
    return apm.MAVLink_position_target_global_int_message(
        s.t_ms,
        apm.MAV_FRAME_GLOBAL_INT,
        0,
        int(lat * 1e7),
        int(lon * 1e7),
        alt,
        *tuple(ctrl.v_ref),
        *tg.accel_ned_m_s2,
        tg.yaw_rad or 0.0,
        tg.yaw_rate_rad_s,
    )


BUILDERS: dict[int, Callable[[Snapshot], Any]] = {
    apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    apm.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    apm.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    apm.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
    apm.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status_report,
    apm.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    apm.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
    apm.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
    apm.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    apm.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    apm.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    apm.MAVLINK_MSG_ID_VIBRATION: _vibration,
    apm.MAVLINK_MSG_ID_WIND: _wind,
    apm.MAVLINK_MSG_ID_RAW_IMU: _raw_imu,
    apm.MAVLINK_MSG_ID_SCALED_PRESSURE: _scaled_pressure,
    apm.MAVLINK_MSG_ID_POWER_STATUS: _power_status,
    apm.MAVLINK_MSG_ID_MEMINFO: _meminfo,
    apm.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
    apm.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: _servo_output_raw,
    apm.MAVLINK_MSG_ID_RC_CHANNELS: _rc_channels,
    apm.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
    apm.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: _position_target_global_int,
}


def build(v: Vehicle, msg_id: int, boot_unix_us: int, instance: int) -> Any:
    """The message ``msg_id`` as the vehicle would send it now (None: not one we send)."""
    if msg_id == apm.MAVLINK_MSG_ID_HEARTBEAT:
        return heartbeat(v)
    tm = v.telemetry()  # taken for any other id, as the sensor sample is per step
    builder = BUILDERS.get(msg_id)
    if builder is None:
        return None
    return builder(Snapshot(v, tm, tm.time_boot_ms & 0xFFFFFFFF, boot_unix_us, instance))
