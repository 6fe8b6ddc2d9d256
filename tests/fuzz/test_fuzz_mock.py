"""sitl_mock under hostile MAVLink, filling the gaps of tests/mock/test_mock_fuzz.py (which
sends ~1e4 malformed frames over TCP, random payloads mostly not addressed to the vehicle):

* field-aware, CRC-valid messages (MAVLink 1 and 2) for *every* message id the mock handles,
  addressed to the vehicle so that they reach the handlers, with NaN/inf/extreme values;
* the same over UDP as well as TCP, at once, against a running server, while the physics
  rate is measured (steps per wall second must stay >= 90 % of nominal) and the links keep
  answering afterwards.
"""

from __future__ import annotations

import contextlib
import math
import random
import socket
import time
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.endpoint import VehicleEndpoint
from sitl_mock.params import PARAM_DEFS, ParamStore
from sitl_mock.vehicle import Mode, Vehicle

from .conftest import crc_frame, pack, random_message  # type: ignore[import-not-found]

#: Message ids with a handler in VehicleEndpoint.dispatch (checked below).
HANDLED = (
    apm.MAVLINK_MSG_ID_HEARTBEAT,
    apm.MAVLINK_MSG_ID_COMMAND_LONG,
    apm.MAVLINK_MSG_ID_COMMAND_INT,
    apm.MAVLINK_MSG_ID_SET_MODE,
    apm.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
    apm.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    apm.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    apm.MAVLINK_MSG_ID_PARAM_SET,
    apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    apm.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    apm.MAVLINK_MSG_ID_TIMESYNC,
    apm.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    apm.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
    apm.MAVLINK_MSG_ID_AUTOPILOT_VERSION_REQUEST,
    apm.MAVLINK_MSG_ID_SYSTEM_TIME,
)
#: Commands the mock implements (plus two it does not), so random COMMAND_* reach them.
COMMANDS = (11, 20, 21, 22, 176, 183, 246, 300, 400, 410, 511, 512, 520, 0, 65535)
#: Parameters whose fuzzing would only make the link itself unusable (as on ArduPilot).
LINK_PARAMS = {"MAV_SYSID", "SIM_LOSS_PCT", "SIM_LINK_DROP_S", "SIM_LAT_MS", "SIM_JIT_MS"}
PARAM_NAMES = [d.name for d in PARAM_DEFS if d.name not in LINK_PARAMS]


def test_every_dispatched_message_id_is_fuzzed() -> None:
    ep = VehicleEndpoint(Vehicle(ParamStore()), 0, 0)
    assert {apm.mavlink_map[i].msgname for i in HANDLED} == set(ep.dispatch)


def targeted(msgid: int, rng: random.Random, sysid: int = 1, *, params: bool) -> Any:
    """A message of ``msgid`` for the vehicle (target fields set) with random fields."""
    cls = apm.mavlink_map[msgid]
    fixed: dict[str, Any] = {}
    if "target_system" in cls.fieldnames:
        fixed["target_system"] = rng.choice((sysid, sysid, 0))
    if "target_component" in cls.fieldnames:
        fixed["target_component"] = rng.choice((1, 1, 0))
    if "command" in cls.fieldnames:
        fixed["command"] = rng.choice(COMMANDS)
    if msgid in (apm.MAVLINK_MSG_ID_PARAM_SET, apm.MAVLINK_MSG_ID_PARAM_REQUEST_READ):
        known = PARAM_NAMES if params else []
        name = rng.choice(known) if known and rng.random() < 0.7 else "FUZZ_" + str(rng.random())
        fixed["param_id"] = name.encode()[:16]
    if msgid == apm.MAVLINK_MSG_ID_SET_MODE:
        fixed["custom_mode"] = rng.choice((0, 2, 3, 4, 5, 6, 9, 16, 17, 99, 2**32 - 1))
    return random_message(msgid, rng, nasty_p=0.25, **fixed)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_targeted_random_messages_for_every_handled_id_never_break_the_vehicle(
    seed: int, v1: bool
) -> None:
    rng = random.Random(seed)
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 0.0)
    store.set("SIM_WIND_GUST", 0.2)  # an airspeed for the drag to act on (calm by default)
    v = Vehicle(store)
    ep = VehicleEndpoint(v, 0, 0)
    sent: list[bytes] = []
    link = ep.add_link("fuzz", sent.append)
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(2.0)
    for _ in range(200):
        v.step(0.005)
    frames = 0
    for i in range(150):
        mid = rng.choice(HANDLED)
        if v1 and mid > 255:
            continue
        ep.receive(link, pack(targeted(mid, rng, params=True), sysid=255, compid=190, seq=i,
                              v1=v1))
        frames += 1
        for _ in range(2):
            v.step(0.005)
            ep.tick()
    for _ in range(400):  # and it keeps flying (or lies landed) for two more seconds
        v.step(0.005)
        ep.tick()
    s = v.state
    assert all(math.isfinite(x) for x in (*s.pos_ned_m, *s.vel_ned_m_s, s.thrust_n)), s
    assert link.stats.rx_msgs == frames  # every frame parsed: CRC_EXTRA and lengths right
    assert link.stats.rx_bad == 0
    assert sent, "the mock answered nothing"


# ------------------------------------------------------------------ a running server


_GUIDED = bytes(apm.MAVLink_set_mode_message(1, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).pack(
    apm.MAVLink(None, 255, 190)))


def _hostile_blob(rng: random.Random, sysid: int, n: int) -> bytes:
    out: list[bytes] = [_GUIDED]  # so that hostile targets meet the GUIDED handlers
    for i in range(n):
        k = rng.randrange(5)
        if k == 0:  # line noise with start markers
            b = bytearray(rng.randbytes(rng.randrange(1, 150)))
            for _ in range(rng.randrange(3)):
                b[rng.randrange(len(b))] = rng.choice((0xFD, 0xFE))
            out.append(bytes(b))
        elif k == 1:  # CRC-valid random payload on a handled id (v1 and v2)
            mid = rng.choice([m for m in HANDLED if m < 256])
            out.append(crc_frame(mid, rng.randbytes(rng.randrange(1, 120)), sysid=255,
                                 compid=190, seq=i, v1=rng.random() < 0.4))
        elif k == 2:  # bad CRC, unknown ids
            out.append(crc_frame(rng.choice(HANDLED), rng.randbytes(30), sysid=255, compid=190,
                                 crc_ok=False))
            out.append(crc_frame(rng.randrange(60000, 2**24), rng.randbytes(20), sysid=255))
        else:  # field-aware, addressed to the vehicle, NaN/inf/extremes (no link params)
            mid = rng.choice(HANDLED)
            v1 = mid < 256 and rng.random() < 0.3
            out.append(pack(targeted(mid, rng, sysid, params=False), sysid=255, compid=190,
                            seq=i, v1=v1))
    return b"".join(out)


def _ack(sock: socket.socket, send: Callable[[bytes], None], cmd: int, params: list[float],
         timeout_s: float) -> int:
    """Send COMMAND_LONG as (254, 191) until its ACK comes back on this socket (bounded)."""
    parser = apm.MAVLink(None)
    parser.robust_parsing = True
    tx = apm.MAVLink(None, 254, 191)  # not the fuzz's (255, 190): its ACKs are told apart
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        send(bytes(apm.MAVLink_command_long_message(1, 1, cmd, 0, *params).pack(tx)))
        stop = time.monotonic() + 0.3
        while time.monotonic() < stop:
            try:
                data = sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                continue
            for m in parser.parse_buffer(data) or []:
                if (m.get_type() == "COMMAND_ACK" and m.command == cmd
                        and (m.target_system, m.target_component) == (254, 191)):
                    return int(m.result)
    raise AssertionError(f"no ACK for command {cmd}")


@pytest.mark.slow
def test_mock_under_tcp_and_udp_fuzz_keeps_its_physics_rate_and_answers_afterwards(
    server: Callable[..., Any],
) -> None:
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.05)
    udp_port = udp.getsockname()[1]
    srv = server(instances=1, speedup=1.0, ready_delay_s=0.0, udp_out=("127.0.0.1", udp_port))
    inst = srv.instances[0]
    ep = inst.endpoint
    rng = random.Random(21)
    with contextlib.ExitStack() as stack:
        stack.callback(udp.close)
        tcp = stack.enter_context(socket.create_connection(("127.0.0.1", srv.cfg.base_port),
                                                           timeout=2))
        tcp.settimeout(0.05)
        udp.settimeout(5.0)
        _, mock_addr = udp.recvfrom(65536)  # the mock's UDP output reached us: its address
        udp.settimeout(0.05)
        deadline = time.monotonic() + 5
        while inst.client is None or inst.client.link is None:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        tcp_link, udp_link = inst.client.link, inst.udp_link
        assert udp_link is not None
        blobs = [_hostile_blob(rng, ep.sysid, 40) for _ in range(200)]  # built before timing
        steps0, t0 = srv.stats.steps, time.monotonic()
        slipped0 = srv.stats.slipped_s
        sent = 0
        for i, blob in enumerate(blobs):
            if i % 2:
                for j in range(0, len(blob), 1400):
                    udp.sendto(blob[j : j + 1400], mock_addr)
            else:
                tcp.sendall(blob)
            sent += len(blob)
            for s in (tcp, udp):  # keep our receive buffers drained
                with contextlib.suppress(TimeoutError, BlockingIOError):
                    s.recv(65536)
            time.sleep(0.02)
        wall = time.monotonic() - t0
        rate = (srv.stats.steps - steps0) / wall
        nominal = srv.cfg.physics_hz * srv.cfg.speedup
        print(f"mock physics {rate:.1f} steps/s (nominal {nominal:.0f}) during {wall:.1f} s "
              f"of fuzz, {sent} bytes; tcp {tcp_link.stats}, udp {udp_link.stats}; "
              f"vehicle {ep.vehicle.counters}")
        assert rate >= 0.9 * nominal
        assert srv.stats.slipped_s - slipped0 < 0.1 * wall
        for link in (tcp_link, udp_link):
            assert link.stats.rx_msgs > 500  # the targeted frames reached the handlers
            assert link.stats.rx_bad + link.stats.rx_unknown > 100  # garbage counted
        assert ep.vehicle.counters.targets_rejected_nonfinite > 0
        s = ep.vehicle.state
        assert all(math.isfinite(x) for x in (*s.pos_ned_m, *s.vel_ned_m_s, s.thrust_n))
        # both links still answer a valid command (one whose answer does not depend on the
        # flight state the fuzz left behind: a reboot or a mode change may be among it)
        interval = [float(apm.MAVLINK_MSG_ID_SYSTEM_TIME), 1e6, 0, 0, 0, 0, 0]
        assert _ack(tcp, tcp.sendall, apm.MAV_CMD_SET_MESSAGE_INTERVAL, interval, 10.0) == 0
        assert _ack(udp, lambda b: udp.sendto(b, mock_addr) and None,
                    apm.MAV_CMD_SET_MESSAGE_INTERVAL, interval, 10.0) == 0
        assert inst.client is not None and inst.client.link is tcp_link  # never dropped


@pytest.mark.parametrize("name", ["SIM_WIND_SPD", "SIM_DRAG_LIN", "SIM_VEL_NOISE", "SIM_BIAS_Z"])
def test_absurd_physics_parameters_drop_unsendable_telemetry_instead_of_stopping(
    name: str,
) -> None:
    """Regression: PARAM_SET of one of these to 1e9 made a field overflow its wire type and
    the struct.error stopped the server loop (every vehicle of the process)."""
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 0.0)
    store.set("SIM_WIND_GUST", 0.2)  # an airspeed for the drag to act on (calm by default)
    v = Vehicle(store)
    ep = VehicleEndpoint(v, 0, 0)
    sent: list[bytes] = []
    link = ep.add_link("t", sent.append)
    for mid in (apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED, apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                apm.MAVLINK_MSG_ID_SYS_STATUS, apm.MAVLINK_MSG_ID_VFR_HUD,
                apm.MAVLINK_MSG_ID_ATTITUDE, apm.MAVLINK_MSG_ID_GPS_RAW_INT):
        link.set_interval(mid, 0.05, 0.0)
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(2.0)
    tx = apm.MAVLink(None, 255, 190)
    ep.receive(link, bytes(apm.MAVLink_param_set_message(1, 1, name.encode(), 1e9, 9).pack(tx)))
    assert store.get(name) == 1e9
    for _ in range(1000):
        v.step(0.005)
        ep.tick()
    assert link.stats.tx_unbuildable > 0
    parser = apm.MAVLink(None)
    got = {m.get_type() for m in parser.parse_buffer(b"".join(sent[-200:])) or []}
    assert "HEARTBEAT" in got or "SYS_STATUS" in got or "ATTITUDE" in got  # still talking
