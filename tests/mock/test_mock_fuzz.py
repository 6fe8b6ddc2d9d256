"""Malformed MAVLink never crashes sitl_mock, never stalls other instances, and afterwards
arming and setpoints still work."""

from __future__ import annotations

import contextlib
import math
import random
import socket
import struct
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.endpoint import VehicleEndpoint
from sitl_mock.params import ParamStore
from sitl_mock.vehicle import Mode, Vehicle

mav = mavutil.mavlink

# messages the mock acts on get most of the valid-CRC random payloads
HANDLED = [
    apm.MAVLINK_MSG_ID_COMMAND_LONG,
    apm.MAVLINK_MSG_ID_COMMAND_INT,
    apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    apm.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    apm.MAVLINK_MSG_ID_PARAM_SET,
    apm.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    apm.MAVLINK_MSG_ID_SET_MODE,
    apm.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
    apm.MAVLINK_MSG_ID_TIMESYNC,
    apm.MAVLINK_MSG_ID_HEARTBEAT,
    apm.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
    apm.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
]
ALL_IDS = sorted(apm.mavlink_map)


def v2_frame(msg_id: int, payload: bytes, seq: int, crc_ok: bool = True) -> bytes:
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, 255, 190, msg_id & 0xFFFF, msg_id >> 16
    )
    crc_extra = apm.mavlink_map[msg_id].crc_extra if msg_id in apm.mavlink_map else 0
    crc = apm.x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", crc_extra))
    value = crc.crc if crc_ok else crc.crc ^ 0x5A5A
    return header + payload + struct.pack("<H", value)


def v1_frame(msg_id: int, payload: bytes, seq: int) -> bytes:
    header = struct.pack("<BBBBBB", 0xFE, len(payload), seq & 0xFF, 255, 190, msg_id & 0xFF)
    crc = apm.x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", apm.mavlink_map[msg_id].crc_extra))
    return header + payload + struct.pack("<H", crc.crc)


def nasty_float(rng: random.Random) -> float:
    return rng.choice(
        [math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, 1.0, -1.0, 3e9, rng.uniform(-1e6, 1e6)]
    )


def targeted_payload(msg_id: int, sysid: int, rng: random.Random) -> bytes:
    """A decodable message for us with absurd field values (NaN, inf, huge)."""
    f = nasty_float
    tx = apm.MAVLink(None, 255, 190)
    if msg_id == apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
        m = apm.MAVLink_set_position_target_local_ned_message(
            0,
            sysid,
            1,
            rng.choice([1, 7, 8, 9, 0, 200]),
            rng.choice([3135, 3576, 3527, 3520, 0, 65535]),
            *(f(rng) for _ in range(11)),
        )
    elif msg_id == apm.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
        m = apm.MAVLink_set_attitude_target_message(
            0,
            sysid,
            1,
            rng.randrange(256),
            [f(rng) for _ in range(4)],
            f(rng),
            f(rng),
            f(rng),
            f(rng),
        )
    elif msg_id == apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
        m = apm.MAVLink_set_position_target_global_int_message(
            0,
            sysid,
            1,
            rng.choice([0, 3, 5, 6, 10, 11, 99]),
            rng.choice([3576, 3135, 0]),
            rng.randrange(-(2**31), 2**31),
            rng.randrange(-(2**31), 2**31),
            *(f(rng) for _ in range(9)),
        )
    else:  # COMMAND_LONG for commands we implement, with absurd parameters
        cmd = rng.choice([400, 22, 21, 20, 176, 512, 520, 410, 510, 0, 65535])
        m = apm.MAVLink_command_long_message(sysid, 1, cmd, 0, *(f(rng) for _ in range(7)))
    return bytes(m.pack(tx))


def malformed_frames(n: int, sysid: int, seed: int = 1) -> list[bytes]:
    rng = random.Random(seed)
    good = bytes(apm.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(apm.MAVLink(None, 255, 190)))
    out: list[bytes] = []
    for i in range(n):
        kind = i % 6
        if kind == 0:  # random bytes, sometimes with start markers in them
            b = bytearray(rng.randbytes(rng.randrange(1, 120)))
            for _ in range(rng.randrange(3)):
                b[rng.randrange(len(b))] = rng.choice([0xFD, 0xFE])
            out.append(bytes(b))
        elif kind == 1:  # truncated valid frames
            out.append(good[: rng.randrange(1, len(good))])
        elif kind == 2:  # bad CRC
            mid = rng.choice(HANDLED)
            out.append(v2_frame(mid, rng.randbytes(rng.randrange(1, 60)), i, crc_ok=False))
        elif kind == 3:  # valid CRC, random payload: reaches the decoders
            mid = rng.choice(HANDLED) if rng.random() < 0.7 else rng.choice(ALL_IDS)
            out.append(v2_frame(mid, rng.randbytes(rng.randrange(1, 255)), i))
        elif kind == 4:  # unknown message ids and MAVLink 1 with random payloads
            if rng.random() < 0.5:
                out.append(v2_frame(rng.randrange(60000, 2**24), rng.randbytes(20), i))
            else:
                mid = rng.choice([m for m in HANDLED if m < 256])
                out.append(v1_frame(mid, rng.randbytes(rng.randrange(1, 60)), i))
        else:  # decodable messages for us with NaN/inf/huge fields
            mid = rng.choice(
                [
                    apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                    apm.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
                    apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
                    apm.MAVLINK_MSG_ID_COMMAND_LONG,
                ]
            )
            out.append(targeted_payload(mid, sysid, rng))
    return out


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=0, max_size=600), chunk=st.integers(1, 64))
def test_endpoint_accepts_any_bytes_in_any_chunking(data: bytes, chunk: int) -> None:
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 0.0)
    ep = VehicleEndpoint(Vehicle(store), 0, 0)
    out: list[bytes] = []
    link = ep.add_link("fuzz", out.append)
    for i in range(0, len(data), chunk):
        ep.receive(link, data[i : i + chunk])
    ep.vehicle.step(0.005)
    ep.tick()


def test_endpoint_survives_ten_thousand_malformed_frames_and_rejects_non_finite_targets() -> None:
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 0.0)
    v = Vehicle(store)
    ep = VehicleEndpoint(v, 0, 0)
    link = ep.add_link("fuzz", lambda b: None)
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(2.0)
    for _ in range(400):
        v.step(0.005)
    for j, frame in enumerate(malformed_frames(10_000, sysid=1)):
        ep.receive(link, frame)
        if j % 50 == 0:
            v.step(0.005)
            ep.tick()
            v.set_mode(Mode.GUIDED)  # the fuzz lands, RTLs and changes modes; come back
    s = v.state
    assert all(math.isfinite(x) for x in (*s.pos_ned_m, *s.vel_ned_m_s, s.thrust_n))
    assert v.counters.targets_rejected_nonfinite > 100
    assert link.stats.rx_bad > 1000
    assert link.stats.rx_unknown > 100


def _raw_command(
    sock: socket.socket, parser: Any, tx: Any, cmd: int, p: list[float], timeout: float
) -> int:
    """Send COMMAND_LONG on a raw socket until its ACK is parsed back (bounded)."""
    end = time.monotonic() + timeout
    quiet_since = time.monotonic()
    while time.monotonic() - quiet_since < 0.3 and time.monotonic() < end:
        try:  # let the replies to the fuzz (ACKs of garbage commands) pass first
            if sock.recv(65536):
                quiet_since = time.monotonic()
        except TimeoutError:
            pass
    while time.monotonic() < end:
        sock.sendall(bytes(apm.MAVLink_command_long_message(1, 1, cmd, 0, *p).pack(tx)))
        stop = time.monotonic() + 0.3
        while time.monotonic() < stop:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    return int(m.result)
    raise AssertionError(f"no ACK for command {cmd} on the fuzzed link")


@pytest.mark.slow
def test_fuzzed_link_recovers_other_instances_keep_real_time_then_flight_works(
    server: Callable[..., Any], connect: Callable[..., Any]
) -> None:
    srv = server(instances=2, speedup=2.0, ready_delay_s=0.0)
    base = srv.cfg.base_port
    watcher = connect(base + 10)  # instance 1 must keep running while instance 0 is fuzzed
    watcher.heartbeat()
    watcher.set_interval(mav.MAVLINK_MSG_ID_SYSTEM_TIME, 20)
    t_sim0 = watcher.fresh("SYSTEM_TIME").time_boot_ms
    t_wall0 = time.monotonic()

    frames = malformed_frames(10_000, sysid=1, seed=7)
    # every 200 frames a valid "GUIDED" so that garbage targets meet the GUIDED handlers
    guided = bytes(
        apm.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).pack(
            apm.MAVLink(None, 255, 190)
        )
    )
    with socket.create_connection(("127.0.0.1", base), timeout=2) as s:
        s.settimeout(0.05)
        blob = b"".join(f + (guided if i % 200 == 0 else b"") for i, f in enumerate(frames))
        for i in range(0, len(blob), 4096):
            s.sendall(blob[i : i + 4096])
            with contextlib.suppress(TimeoutError):
                s.recv(65536)  # keep our receive buffer drained
        # the same link still works: a valid command gets its ACK
        parser = apm.MAVLink(None)
        parser.robust_parsing = True
        tx = apm.MAVLink(None, 255, 190)
        mode_cmd = [float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 4.0, 0, 0, 0, 0, 0]
        assert _raw_command(s, parser, tx, mav.MAV_CMD_DO_SET_MODE, mode_cmd, 10.0) == 0

    t_sim1 = watcher.fresh("SYSTEM_TIME").time_boot_ms
    ratio = (t_sim1 - t_sim0) / 1000.0 / (time.monotonic() - t_wall0)
    assert ratio > 1.6  # speedup 2: the other instance was never starved

    ep = srv.instances[0].endpoint
    assert ep.vehicle.counters.targets_rejected_nonfinite > 0
    # a fresh client on the fuzzed instance: arm, take off, accel setpoints
    c = connect(base)
    c.heartbeat()
    c.set_param("SIM_LOSS_PCT", 0)
    c.set_param("SIM_LINK_DROP_S", 0)
    assert c.set_mode(4) == 0
    c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    c.arm()
    assert c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5) == 0
    c.set_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    c.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.45, timeout=15)
    for _ in range(20):
        c.accel(-1.0)
        time.sleep(0.05)
    assert c.local_position().vz < -0.5
    assert np.isfinite(ep.vehicle.state.pos_ned_m).all()
