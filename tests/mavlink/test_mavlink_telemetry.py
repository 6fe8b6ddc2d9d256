"""decode(): dispatch on message id into typed SI dataclasses; non-finite values rejected."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink import telemetry as tm
from swarm_service.mavlink.errors import TelemetryRejected
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED, PX4_OFFBOARD, profile_for_autopilot
from swarm_service.mavlink.profiles.arducopter import COPTER_MODES
from swarm_service.mavlink.profiles.px4 import px4_custom_mode

MAV = dialect.MAVLink(None, 7, 1)


def _roundtrip(msg: dialect.MAVLink_message) -> dialect.MAVLink_message:
    """Encode with pymavlink and decode again, so header sysid/compid are real."""
    return dialect.MAVLink(None, 0, 0).decode(bytearray(msg.pack(MAV)))


def test_message_ids_match_the_dialect() -> None:
    assert tm.MSG_ID_HEARTBEAT == dialect.MAVLINK_MSG_ID_HEARTBEAT
    assert tm.MSG_ID_SYS_STATUS == dialect.MAVLINK_MSG_ID_SYS_STATUS
    assert tm.MSG_ID_PARAM_VALUE == dialect.MAVLINK_MSG_ID_PARAM_VALUE
    assert tm.MSG_ID_ATTITUDE == dialect.MAVLINK_MSG_ID_ATTITUDE
    assert tm.MSG_ID_LOCAL_POSITION_NED == dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert tm.MSG_ID_COMMAND_ACK == dialect.MAVLINK_MSG_ID_COMMAND_ACK
    assert tm.MSG_ID_AUTOPILOT_VERSION == dialect.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    assert tm.MSG_ID_EKF_STATUS_REPORT == dialect.MAVLINK_MSG_ID_EKF_STATUS_REPORT
    assert tm.MSG_ID_STATUSTEXT == dialect.MAVLINK_MSG_ID_STATUSTEXT


def test_copter_mode_table_matches_the_dialect_enum() -> None:
    for value, entry in dialect.enums["COPTER_MODE"].items():
        if entry.name.endswith("ENUM_END"):
            continue
        assert COPTER_MODES[value] == entry.name.removeprefix("COPTER_MODE_")


def test_capability_bits_match_the_dialect_enum() -> None:
    for value, entry in dialect.enums["MAV_PROTOCOL_CAPABILITY"].items():
        name = entry.name.removeprefix("MAV_PROTOCOL_CAPABILITY_")
        if name.startswith("RESERVED") or name == "ENUM_END":
            continue
        assert tm.CAPABILITY_BITS[value] == name


def test_ardupilot_heartbeat_decodes_mode_and_armed() -> None:
    hb = tm.decode(_roundtrip(dialect.MAVLink_heartbeat_message(2, 3, 128 | 1 | 88, 4, 4, 3)))
    assert isinstance(hb, tm.Heartbeat)
    assert (hb.sysid, hb.compid) == (7, 1)
    assert hb.armed and hb.mode_name == "GUIDED"
    assert profile_for_autopilot(hb.autopilot) is ARDUCOPTER_GUIDED
    disarmed = tm.decode(_roundtrip(dialect.MAVLink_heartbeat_message(2, 3, 1, 9, 3, 3)))
    assert isinstance(disarmed, tm.Heartbeat)
    assert not disarmed.armed and disarmed.mode_name == "LAND"


def test_px4_heartbeat_decodes_main_and_sub_mode() -> None:
    offboard = px4_custom_mode(6)
    assert offboard == 6 << 16
    hb = tm.decode(_roundtrip(dialect.MAVLink_heartbeat_message(2, 12, 129, offboard, 4, 3)))
    assert isinstance(hb, tm.Heartbeat) and hb.mode_name == "OFFBOARD"
    assert profile_for_autopilot(hb.autopilot) is PX4_OFFBOARD
    land = px4_custom_mode(4, 6)
    hb = tm.decode(_roundtrip(dialect.MAVLink_heartbeat_message(2, 12, 1, land, 4, 3)))
    assert isinstance(hb, tm.Heartbeat) and hb.mode_name == "AUTO.LAND"


def test_local_position_is_converted_to_up_positive_altitude_and_climb_rate() -> None:
    msg = dialect.MAVLink_local_position_ned_message(2500, 1.0, -2.0, -3.5, 0.1, 0.2, -0.7)
    lp = tm.decode(_roundtrip(msg))
    assert isinstance(lp, tm.LocalPosition)
    assert lp.time_boot_s == pytest.approx(2.5)
    assert (lp.north_m, lp.east_m) == (1.0, -2.0)
    assert lp.altitude_m == pytest.approx(3.5)
    assert lp.climb_rate_mps == pytest.approx(0.7)


def test_sys_status_converts_units_and_maps_unknown_to_none() -> None:
    msg = dialect.MAVLink_sys_status_message(1, 2, 3, 250, 12600, 1530, 87, 10, 4, 0, 0, 0, 0)
    s = tm.decode(_roundtrip(msg))
    assert isinstance(s, tm.SysStatus)
    assert s.load_fraction == pytest.approx(0.25)
    assert s.battery_voltage_v == pytest.approx(12.6)
    assert s.battery_current_a == pytest.approx(15.3)
    assert s.battery_remaining_pct == 87
    unknown = dialect.MAVLink_sys_status_message(0, 0, 0, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0)
    u = tm.decode(_roundtrip(unknown))
    assert isinstance(u, tm.SysStatus)
    assert (u.battery_voltage_v, u.battery_current_a, u.battery_remaining_pct) == (None,) * 3


def test_autopilot_version_decodes_capability_names() -> None:
    caps = (1 << 13) | (1 << 7) | (1 << 3)
    msg = dialect.MAVLink_autopilot_version_message(
        caps, (4 << 24) | (5 << 16) | (7 << 8), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 42
    )
    v = tm.decode(_roundtrip(msg))
    assert isinstance(v, tm.AutopilotVersion)
    assert v.capability_names == {"MAVLINK2", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT"}
    assert v.supports_mavlink2 and v.supports_local_ned_targets and v.supports_command_int
    assert v.flight_sw_version_text == "4.5.7"


def test_command_ack_statustext_param_and_ekf_decode() -> None:
    ack = tm.decode(_roundtrip(dialect.MAVLink_command_ack_message(400, 4, 0, 0, 7, 191)))
    assert isinstance(ack, tm.CommandAck)
    assert (ack.command, ack.result, ack.target_component) == (400, 4, 191)
    text = tm.decode(_roundtrip(dialect.MAVLink_statustext_message(3, b"PreArm: EKF", 0, 0)))
    assert isinstance(text, tm.StatusText) and text.text == "PreArm: EKF"
    pv = tm.decode(_roundtrip(dialect.MAVLink_param_value_message(b"GUID_TIMEOUT", 3.0, 9, 10, 2)))
    assert isinstance(pv, tm.ParamValue)
    assert (pv.name, pv.value, pv.index, pv.count) == ("GUID_TIMEOUT", 3.0, 2, 10)
    flags = tm.EKF_ATTITUDE | tm.EKF_POS_HORIZ_ABS | tm.EKF_POS_VERT_ABS
    ekf = tm.decode(
        _roundtrip(dialect.MAVLink_ekf_status_report_message(flags, 0.1, 0.2, 0.3, 0.4, 0.0))
    )
    assert isinstance(ekf, tm.EkfStatus)
    assert ekf.attitude_ok and ekf.horiz_pos_abs_ok and ekf.vert_pos_ok and ekf.initialised
    const = tm.decode(
        _roundtrip(dialect.MAVLink_ekf_status_report_message(flags | 128, 0, 0, 0, 0, 0))
    )
    assert isinstance(const, tm.EkfStatus) and not const.horiz_pos_abs_ok


def test_attitude_decodes_radians() -> None:
    att = tm.decode(_roundtrip(dialect.MAVLink_attitude_message(100, 0.1, -0.2, 3.0, 0, 0, 0.5)))
    assert isinstance(att, tm.Attitude)
    assert att.roll_rad == pytest.approx(0.1) and att.yaw_rate_radps == pytest.approx(0.5)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_rejected_naming_the_field(bad: float) -> None:
    msg = dialect.MAVLink_local_position_ned_message(0, 0.0, 0.0, bad, 0.0, 0.0, 0.0)
    with pytest.raises(TelemetryRejected, match=r"LOCAL_POSITION_NED\.z"):
        tm.decode(_roundtrip(msg))
    att = dialect.MAVLink_attitude_message(0, 0.0, bad, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(TelemetryRejected, match=r"ATTITUDE\.pitch"):
        tm.decode(_roundtrip(att))


def test_messages_we_do_not_decode_give_none() -> None:
    msg = dialect.MAVLink_vfr_hud_message(1.0, 2.0, 90, 50, 3.0, 0.5)
    assert tm.decode(_roundtrip(msg)) is None


def test_dispatch_uses_the_numeric_id_not_the_type_name() -> None:
    class Impostor:
        """Claims to be a HEARTBEAT by name, but has the id of LOCAL_POSITION_NED."""

        x, y, z, vx, vy, vz, time_boot_ms = 1.0, 2.0, -3.0, 0.0, 0.0, 0.0, 0

        def get_type(self) -> str:
            return "HEARTBEAT"

        def get_msgId(self) -> int:
            return 32

        def get_srcSystem(self) -> int:
            return 1

        def get_srcComponent(self) -> int:
            return 1

    assert isinstance(tm.decode(Impostor()), tm.LocalPosition)
