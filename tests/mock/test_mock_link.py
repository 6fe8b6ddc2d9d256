"""sitl_mock over real TCP with pymavlink as the client: identity, streams, commands, params."""

from __future__ import annotations

import itertools
import math
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.server import Server

mav = mavutil.mavlink
Connect = Callable[..., Any]
MakeServer = Callable[..., Server]

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
GUIDED, LAND, RTL, BRAKE = 4, 9, 6, 17


def port(srv: Server, i: int = 0) -> int:
    return srv.cfg.base_port + 10 * i


def test_each_instance_serves_its_own_port_and_sysid(server: MakeServer, connect: Connect) -> None:
    srv = server(instances=3, sysid_base=11)
    for i in range(3):
        c = connect(port(srv, i))
        hb = c.heartbeat()
        assert hb.get_srcSystem() == 11 + i and hb.get_srcComponent() == 1
        assert hb.type == mav.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == 0  # STABILIZE
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_heartbeat_is_1hz_in_simulated_time_and_time_boot_follows_the_sim_clock(
    server: MakeServer, connect: Connect
) -> None:
    srv = server(speedup=5.0)
    c = connect(port(srv))
    c.heartbeat()
    c.set_interval(mav.MAVLINK_MSG_ID_SYSTEM_TIME, 10)
    t0 = c.fresh("SYSTEM_TIME")
    w0 = time.monotonic()
    n_hb = 0
    end = w0 + 1.0
    while time.monotonic() < end:
        if c.m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1) is not None:
            n_hb += 1
    t1 = c.fresh("SYSTEM_TIME")
    wall = time.monotonic() - w0
    sim = (t1.time_boot_ms - t0.time_boot_ms) / 1000.0
    assert sim / wall == pytest.approx(5.0, rel=0.15)
    assert 4 <= n_hb <= 6  # 1 Hz simulated = 5 per wall second


def test_data_streams_are_off_until_requested_then_run_at_the_asked_rate(
    server: MakeServer, connect: Connect
) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    seen: set[str] = set()
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        m = c.m.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            seen.add(m.get_type())
    assert seen <= {"HEARTBEAT", "STATUSTEXT"}
    c.m.mav.request_data_stream_send(c.target_system, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)
    a = c.wait("LOCAL_POSITION_NED")
    c.wait("GLOBAL_POSITION_INT")
    times = [a.time_boot_ms] + [c.wait("LOCAL_POSITION_NED").time_boot_ms for _ in range(10)]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert sum(gaps) / len(gaps) == pytest.approx(100, abs=10)
    c.m.mav.request_data_stream_send(c.target_system, 1, mav.MAV_DATA_STREAM_POSITION, 10, 0)
    time.sleep(0.2)
    c.drain()
    assert c.m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5) is None


def test_request_data_stream_all_turns_on_what_a_gcs_expects(
    server: MakeServer, connect: Connect
) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    c.m.mav.request_data_stream_send(c.target_system, 1, mav.MAV_DATA_STREAM_ALL, 4, 1)
    want = {
        "SYS_STATUS",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "VFR_HUD",
        "EKF_STATUS_REPORT",
        "SYSTEM_TIME",
        "GPS_RAW_INT",
        "RC_CHANNELS",
        "BATTERY_STATUS",
    }
    seen: set[str] = set()
    end = time.monotonic() + 3.0
    while time.monotonic() < end and not want <= seen:
        m = c.m.recv_match(blocking=True, timeout=0.2)
        if m is not None:
            seen.add(m.get_type())
    assert want <= seen


def test_set_message_interval_per_message_minus_one_off_zero_default(
    server: MakeServer, connect: Connect
) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    assert c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20) == ACCEPTED
    times = [c.wait("LOCAL_POSITION_NED").time_boot_ms for _ in range(11)]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert sum(gaps) / len(gaps) == pytest.approx(50, abs=5)
    c.m.mav.command_long_send(
        c.target_system,
        1,
        mav.MAV_CMD_GET_MESSAGE_INTERVAL,
        0,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    # like ArduPilot: MESSAGE_INTERVAL first, then the ACK
    mi = c.wait("MESSAGE_INTERVAL", lambda m: m.message_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert mi.interval_us == 50000
    ack = c.wait("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_GET_MESSAGE_INTERVAL)
    assert ack.result == ACCEPTED
    assert c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1) == ACCEPTED
    time.sleep(0.1)
    c.drain()
    assert c.m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5) is None
    # 0 = default rate, which is the stream's rate: off until the POSITION stream is on
    assert c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0) == ACCEPTED
    assert c.m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5) is None
    c.m.mav.request_data_stream_send(c.target_system, 1, mav.MAV_DATA_STREAM_POSITION, 2, 1)
    assert c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0) == ACCEPTED
    t = [c.wait("LOCAL_POSITION_NED").time_boot_ms for _ in range(3)]
    assert t[2] - t[1] == pytest.approx(500, abs=30)
    # a message id with no ap_message is denied
    assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000) == DENIED


def test_intervals_are_per_link(server: MakeServer, connect: Connect) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
        u.bind(("127.0.0.1", 0))
        u.settimeout(0.2)
        srv = server(udp_out=("127.0.0.1", u.getsockname()[1]))
        c = connect(port(srv))
        c.heartbeat()
        c.set_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 50)
        c.wait("ATTITUDE")
        parser = apm.MAVLink(None)
        parser.robust_parsing = True
        got: set[str] = set()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            try:
                data = u.recv(65536)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                got.add(m.get_type())
        assert "HEARTBEAT" in got  # the UDP link is alive
        assert "ATTITUDE" not in got  # but the TCP link's interval is not its business


def test_timesync_is_answered(server: MakeServer, connect: Connect) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    c.m.mav.timesync_send(0, 123456789)
    ts = c.wait("TIMESYNC", lambda m: m.ts1 == 123456789)
    assert ts.tc1 > 0


def test_heartbeat_drop_silences_the_1hz_stream_but_not_a_requested_heartbeat(
    server: MakeServer, connect: Connect
) -> None:
    srv = server(speedup=5.0)
    c = connect(port(srv))
    c.heartbeat()
    c.set_interval(mav.MAVLINK_MSG_ID_SYSTEM_TIME, 10)
    c.set_param("SIM_HB_DROP_S", 10.0)  # simulated seconds: 2 s wall
    c.drain()
    assert c.m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0) is None
    assert c.fresh("SYSTEM_TIME") is not None  # everything else still flows
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HEARTBEAT) == ACCEPTED
    assert c.wait("HEARTBEAT", timeout=0.5) is not None
    time.sleep(1.0)  # the drop is over: the 1 Hz stream is back
    assert c.m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None


def test_request_message_and_autopilot_capabilities(server: MakeServer, connect: Connect) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    assert c.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACCEPTED
    av = c.wait("AUTOPILOT_VERSION")
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION) == ACCEPTED
    home = c.wait("HOME_POSITION")
    assert home.latitude == pytest.approx(-35.363261e7, abs=2)
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    c.wait("AUTOPILOT_VERSION")
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, 9999) == FAILED
    assert c.command(mav.MAV_CMD_DO_FLIGHTTERMINATION + 31000) == UNSUPPORTED  # no such command


def test_arming_waits_for_the_ready_delay_with_statustext_and_ekf_flags(
    server: MakeServer, connect: Connect
) -> None:
    srv = server(speedup=2.0, ready_delay_s=2.0)
    c = connect(port(srv))
    c.heartbeat()
    c.set_interval(mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 10)
    ekf = c.wait("EKF_STATUS_REPORT")
    assert not ekf.flags & mav.EKF_POS_HORIZ_ABS
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == FAILED
    st = c.wait("STATUSTEXT")
    assert st.text.startswith("PreArm:")
    ekf = c.wait("EKF_STATUS_REPORT", lambda m: m.flags & mav.EKF_POS_HORIZ_ABS, timeout=4.0)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    hb = c.wait("HEARTBEAT", lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == mav.MAV_STATE_ACTIVE


def test_mavutil_helpers_work(server: MakeServer) -> None:
    srv = server()
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port(srv)}", source_system=255)
    try:
        assert m.wait_heartbeat(timeout=5) is not None
        assert m.flightmode == "STABILIZE"
        m.set_mode("GUIDED")
        m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        end = time.monotonic() + 5
        while m.flightmode != "GUIDED" and time.monotonic() < end:
            m.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        assert m.flightmode == "GUIDED"
        time.sleep(0.3)  # past the 1 s simulated ready delay
        m.arducopter_arm()
        m.motors_armed_wait()
        assert m.motors_armed()
        m.arducopter_disarm()
        m.motors_disarmed_wait()
    finally:
        m.close()


@pytest.mark.slow
def test_full_flight_guided_takeoff_accel_targets_timeout_brake_land_disarm(
    server: MakeServer, connect: Connect
) -> None:
    srv = server(speedup=5.0)
    c = connect(port(srv))
    c.heartbeat()
    c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    # the SET_MODE message is acked with command id 11, like ArduPilot does
    c.m.mav.set_mode_send(c.target_system, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
    assert c.wait("COMMAND_ACK", lambda m: m.command == 11).result == ACCEPTED
    c.arm()
    assert c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == ACCEPTED
    c.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.95, timeout=10)
    time.sleep(0.5)
    assert c.local_position().z == pytest.approx(-2.0, abs=0.1)
    # stream upward acceleration targets at 20 Hz (wall) for 1 s → climbs
    z0 = c.local_position().z
    for _ in range(20):
        c.accel(-0.8)
        time.sleep(0.05)
    p = c.local_position()
    assert p.z < z0 - 1.0 and p.vz < -1.0
    # stop streaming: after GUID_TIMEOUT (3 s sim = 0.6 s wall) it brakes to a hover
    c.wait("LOCAL_POSITION_NED", lambda m: abs(m.vz) < 0.05, timeout=5)
    z_hold = c.local_position().z
    time.sleep(0.6)
    assert c.local_position().z == pytest.approx(z_hold, abs=0.1)
    assert c.command(mav.MAV_CMD_NAV_LAND) == ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == LAND)
    c.wait("HEARTBEAT", lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)
    assert c.local_position().z == pytest.approx(0.0, abs=0.05)


def test_command_results_match_arducopter(server: MakeServer, connect: Connect) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    assert c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == FAILED  # disarmed
    assert c.set_mode(77) == FAILED
    assert c.command(mav.MAV_CMD_DO_SET_MODE, 0, GUIDED) == FAILED  # no custom-mode flag
    assert c.set_mode(GUIDED) == ACCEPTED
    c.arm()
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED  # already armed
    assert (
        c.command_int(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_LOCAL_NED, 0, 0, 0, 0, 0, 0, 2)
        == DENIED
    )
    assert (
        c.command_int(
            mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0, 0, 0, 0, 3
        )
        == ACCEPTED
    )
    c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    c.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.0, timeout=10)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == FAILED  # flying
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACCEPTED  # forced
    c.wait("HEARTBEAT", lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED  # already disarmed
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 5) == UNSUPPORTED
    assert c.set_mode(LAND) == ACCEPTED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == FAILED  # LAND is not armable


def test_commands_for_another_system_are_not_acted_on(server: MakeServer, connect: Connect) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    c.m.mav.command_long_send(42, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
    assert c.m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5) is None
    assert c.wait("HEARTBEAT").custom_mode == 0


def test_guided_velocity_target_over_the_link_and_type_mask_rules(
    server: MakeServer, connect: Connect
) -> None:
    srv = server()
    v = srv.instances[0].vehicle
    c = connect(port(srv))
    c.heartbeat()
    c.set_mode(GUIDED)
    c.arm()
    c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)
    c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    c.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.95, timeout=10)
    for _ in range(10):
        c.m.mav.set_position_target_local_ned_send(
            0, c.target_system, 1, mav.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
        )
        time.sleep(0.05)
    c.wait("LOCAL_POSITION_NED", lambda m: m.vx > 0.8, timeout=3)
    # position target in BODY_OFFSET_NED, then NaN (rejected) and an unsupported frame (hold)
    before = v.counters.targets_rejected_nonfinite
    c.m.mav.set_position_target_local_ned_send(
        0, c.target_system, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, 0, 0, math.nan, 0, 0
    )
    c.m.mav.set_position_target_local_ned_send(
        0, c.target_system, 1, 12, 3576, 5, 5, -5, 0, 0, 0, 0, 0, 0, 0, 0
    )
    c.fresh("HEARTBEAT")
    assert v.counters.targets_rejected_nonfinite == before + 1
    assert v.counters.targets_rejected_frame >= 1


def test_position_target_global_int_and_attitude_target(
    server: MakeServer, connect: Connect
) -> None:
    srv = server()
    v = srv.instances[0].vehicle
    c = connect(port(srv))
    c.heartbeat()
    c.set_mode(GUIDED)
    c.arm()
    c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)
    c.set_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20)
    c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1900, timeout=10)
    lat, lon, _ = v.ned_to_global((3.0, 0.0, 0.0))
    c.m.mav.set_position_target_global_int_send(
        0,
        c.target_system,
        1,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        3576,
        int(lat * 1e7),
        int(lon * 1e7),
        2.5,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    c.wait(
        "GLOBAL_POSITION_INT",
        lambda m: abs(m.lat - int(lat * 1e7)) < 20 and abs(m.relative_alt - 2500) < 60,
        timeout=10,
    )
    roll = math.radians(8)
    c.m.mav.set_attitude_target_send(
        0, c.target_system, 1, 0b111, [math.cos(roll / 2), math.sin(roll / 2), 0, 0], 0, 0, 0, 0.5
    )
    c.set_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 20)
    att = c.wait("ATTITUDE", lambda m: abs(m.roll - roll) < 0.02, timeout=3)
    assert att.roll == pytest.approx(roll, abs=0.02)


def test_parameters_list_read_set(server: MakeServer, connect: Connect) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    c.m.mav.param_request_list_send(c.target_system, 1)
    first = c.wait("PARAM_VALUE")
    got = {first.param_index: first.param_id}
    while len(got) < first.param_count:
        pv = c.wait("PARAM_VALUE", timeout=3)
        got[pv.param_index] = pv.param_id
    names = set(got.values())
    for n in (
        "MAV_SYSID",
        "MAV_GCS_SYSID",
        "GUID_TIMEOUT",
        "FS_GCS_ENABLE",
        "FS_GCS_TIMEOUT",
        "PILOT_SPEED_UP",
        "PILOT_SPEED_DN",
        "WPNAV_SPEED",
        "WPNAV_SPEED_UP",
        "SIM_LOSS_PCT",
        "SIM_WIND_GUST",
    ):
        assert n in names
    c.m.mav.param_request_read_send(c.target_system, 1, b"GUID_TIMEOUT", -1)
    pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT")
    assert pv.param_value == pytest.approx(3.0)
    idx = pv.param_index
    c.m.mav.param_request_read_send(c.target_system, 1, b"", idx)
    assert c.wait("PARAM_VALUE", lambda m: m.param_index == idx).param_id == "GUID_TIMEOUT"
    c.m.mav.param_set_send(c.target_system, 1, b"GUID_TIMEOUT", 1.5, mav.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT").param_value == 1.5
    # integers are rounded, NaN and unknown names are ignored silently
    c.m.mav.param_set_send(c.target_system, 1, b"FS_GCS_ENABLE", 2.7, mav.MAV_PARAM_TYPE_INT8)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "FS_GCS_ENABLE").param_value == 3.0
    c.m.mav.param_set_send(c.target_system, 1, b"GUID_TIMEOUT", math.nan, mav.MAV_PARAM_TYPE_REAL32)
    c.m.mav.param_set_send(c.target_system, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
    assert c.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5) is None
    assert srv.instances[0].vehicle.params.get("GUID_TIMEOUT") == 1.5


def test_old_and_renamed_parameter_names_read_and_write_as_aliases(
    server: MakeServer, connect: Connect
) -> None:
    srv = server()
    c = connect(port(srv))
    c.heartbeat()
    # 4.6's SYSID_THISMAV is 4.7's MAV_SYSID, answered under the name asked for
    c.m.mav.param_request_read_send(c.target_system, 1, b"SYSID_THISMAV", -1)
    pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV")
    assert pv.param_value == 1.0 and pv.param_index == 65535
    # the released 4.7's PSC_D_ACC_P is PSC_ACCZ_P in m/s² and throttle fractions (×0.1)
    c.m.mav.param_request_read_send(c.target_system, 1, b"PSC_D_ACC_P", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "PSC_D_ACC_P").param_value == (
        pytest.approx(0.05)
    )
    # writing an alias sets the parameter; every link hears the primary name
    c.m.mav.param_set_send(c.target_system, 1, b"SYSID_MYGCS", 42.0, mav.MAV_PARAM_TYPE_INT16)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "MAV_GCS_SYSID").param_value == 42.0
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_MYGCS").param_value == 42.0
    c.m.mav.param_set_send(c.target_system, 1, b"WP_ACC_Z", 1.5, mav.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "WPNAV_ACCEL_Z").param_value == 150.0
    params = srv.instances[0].vehicle.params
    assert params.get("MAV_GCS_SYSID") == 42.0 and params.get("WPNAV_ACCEL_Z") == 150.0


def test_parameters_persist_across_restart(server: Any, connect: Connect, state_dir: Path) -> None:
    srv = server(instances=2, state_dir=state_dir)
    c = connect(port(srv, 1))
    c.heartbeat()
    c.m.mav.param_set_send(c.target_system, 1, b"WPNAV_SPEED_UP", 123.0, mav.MAV_PARAM_TYPE_REAL32)
    c.wait("PARAM_VALUE", lambda m: m.param_id == "WPNAV_SPEED_UP")
    c.close()
    server.stop(srv)  # stops the loop, closes sockets, writes the stores
    saved = state_dir / "instance1" / "params.json"
    assert saved.exists() and "WPNAV_SPEED_UP" in saved.read_text()
    srv2 = server(instances=2, state_dir=state_dir)
    assert srv2.instances[1].vehicle.params.get("WPNAV_SPEED_UP") == 123.0
    assert srv2.instances[0].vehicle.params.get("WPNAV_SPEED_UP") == 250.0


def test_gcs_failsafe_lands_when_gcs_heartbeats_stop(server: MakeServer, connect: Connect) -> None:
    srv = server(speedup=5.0)
    c = connect(port(srv))
    c.heartbeat()
    c.set_param("FS_GCS_ENABLE", 5)
    c.set_param("FS_GCS_TIMEOUT", 2.0)
    c.set_mode(GUIDED)
    c.arm()
    c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:  # 10 s simulated with heartbeats at 10 Hz simulated
        c.send_heartbeat()
        time.sleep(0.02)
        hb = c.m.recv_match(type="HEARTBEAT", blocking=False)
        assert hb is None or hb.custom_mode == GUIDED
    # silence: 2 s simulated = 0.4 s wall → LAND, with a STATUSTEXT saying why
    texts: list[str] = []

    def landing(m: Any) -> bool:
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
            return False
        return bool(m.custom_mode == LAND)

    hb = c.wait(["HEARTBEAT", "STATUSTEXT"], landing, timeout=3)
    assert hb.system_status == mav.MAV_STATE_CRITICAL
    assert any("GCS Failsafe" in t for t in texts)


def test_one_client_at_a_time_and_reconnect_works(server: MakeServer, connect: Connect) -> None:
    srv = server()
    a = connect(port(srv))
    a.heartbeat()
    # a second client connects at TCP level but is not served while the first is connected
    with socket.create_connection(("127.0.0.1", port(srv)), timeout=2) as b:
        b.settimeout(0.6)
        with pytest.raises(TimeoutError):
            b.recv(100)
        a.close()
        data = b.recv(100)  # served as soon as the first one left
        assert data[:1] in (b"\xfe", b"\xfd")
    c = connect(port(srv))
    c.heartbeat()
    assert c.set_mode(GUIDED) == ACCEPTED


def test_replies_switch_to_mavlink2_after_a_mavlink2_frame(server: MakeServer) -> None:
    srv = server()
    with socket.create_connection(("127.0.0.1", port(srv)), timeout=2) as s:
        s.settimeout(2)
        first = s.recv(1)
        assert first == b"\xfe"  # MAVLink 1 until the peer speaks MAVLink 2
        tx = apm.MAVLink(None, srcSystem=255, srcComponent=190)
        s.sendall(apm.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(tx))
        rx = apm.MAVLink(None)
        rx.robust_parsing = True
        end = time.monotonic() + 3
        v2 = False
        while time.monotonic() < end and not v2:
            for m in rx.parse_buffer(s.recv(4096)) or []:
                if m.get_type() == "HEARTBEAT" and m.get_msgbuf()[0] == 0xFD:
                    v2 = True
        assert v2


@pytest.mark.slow
def test_fault_injection_link_drop_loss_latency_bias_freeze(
    server: MakeServer, connect: Connect
) -> None:
    srv = server(speedup=5.0)
    c = connect(port(srv))
    c.heartbeat()
    c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50)

    set_param = c.set_param

    def count(seconds: float) -> int:
        n, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            if c.m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.05) is not None:
                n += 1
        return n

    base = count(0.5)  # 50 Hz sim → ~125 in 0.5 s wall
    set_param("SIM_LOSS_PCT", 50)
    lossy = count(0.5)
    assert 0.3 * base < lossy < 0.7 * base
    set_param("SIM_LOSS_PCT", 0)
    # link drop: 2 s simulated (0.4 s wall) of silence both ways, then traffic again
    set_param("SIM_LINK_DROP_S", 2.0)
    time.sleep(0.05)
    c.drain()
    assert count(0.3) == 0
    assert count(0.5) > 20
    # latency: a TIMESYNC round trip takes at least the added latency
    set_param("SIM_LAT_MS", 500)  # 0.1 s wall at speedup 5
    t = time.monotonic()
    c.m.mav.timesync_send(0, 77)
    c.wait("TIMESYNC", lambda m: m.ts1 == 77)
    assert time.monotonic() - t >= 0.09
    set_param("SIM_LAT_MS", 0)
    # bias and freeze show in the reported position
    z0 = sum(c.local_position().z for _ in range(5)) / 5
    set_param("SIM_BIAS_Z", 1.0)
    z1 = sum(c.local_position().z for _ in range(5)) / 5
    assert z1 - z0 == pytest.approx(-1.0, abs=0.05)
    set_param("SIM_TELEM_FRZ", 1)
    vals = {c.local_position().z for _ in range(5)}
    assert len(vals) == 1
