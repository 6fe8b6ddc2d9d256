"""VehicleLink against a scripted fake autopilot on a fake clock (no sockets, no sleeps).

The fake transport decodes what the link writes with pymavlink and answers with
pymavlink-encoded frames, delivered at scheduled fake-clock times.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink.endpoints import Endpoint, parse_endpoint
from swarm_service.mavlink.errors import (
    CommandDenied,
    CommandTimeout,
    CommandUnsupported,
    LinkTimeout,
    SetpointError,
    SysidMismatch,
    VehicleNotReady,
)
from swarm_service.mavlink.link import FlightPrepProgress, VehicleLink
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED, PX4_OFFBOARD
from swarm_service.mavlink.setpoints import AccelLimits
from swarm_service.mavlink.signing import SigningConfig, SigningKey
from swarm_service.mavlink.telemetry import Heartbeat, LocalPosition, StatusText


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += max(dt, 0.0)


Handler = Callable[["FakeAutopilot", dialect.MAVLink_message], None]


@dataclass
class FakeAutopilot:
    """A transport whose far end is a scripted ArduCopter-like autopilot."""

    clock: FakeClock
    sysid: int = 1
    autopilot: int = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA; 12 for PX4
    handler: Handler | None = None
    received: list[dialect.MAVLink_message] = field(default_factory=list)
    received_at: list[float] = field(default_factory=list)
    connected: bool = True
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _seq: itertools.count[int] = field(default_factory=itertools.count)

    def __post_init__(self) -> None:
        self.mav = dialect.MAVLink(None, self.sysid, 1)
        self._parser = dialect.MAVLink(None, 0, 0)

    # -- what the autopilot sends
    def emit(self, msg: dialect.MAVLink_message, delay_s: float = 0.0) -> None:
        self.emit_bytes(msg.pack(self.mav), delay_s)
        self.mav.seq = (self.mav.seq + 1) % 256

    def emit_bytes(self, data: bytes, delay_s: float = 0.0) -> None:
        heapq.heappush(self._queue, (self.clock.now + delay_s, next(self._seq), data))

    def heartbeat(self, custom_mode: int = 0, armed: bool = False, delay_s: float = 0.0) -> None:
        base = 1 | (128 if armed else 0)
        self.emit(dialect.MAVLink_heartbeat_message(2, self.autopilot, base, custom_mode, 3, 3),
                  delay_s)

    def ack(self, command: int, result: int, delay_s: float = 0.01) -> None:
        self.emit(dialect.MAVLink_command_ack_message(command, result, 0, 0, 1, 191), delay_s)

    # -- Transport protocol
    def read_available(self) -> bytes:
        out = []
        while self._queue and self._queue[0][0] <= self.clock.now:
            out.append(heapq.heappop(self._queue)[2])
        return b"".join(out)

    def wait_readable(self, timeout_s: float) -> bool:
        if self._queue and self._queue[0][0] <= self.clock.now:
            return True
        target = self.clock.now + max(timeout_s, 0.0)
        if self._queue and self._queue[0][0] <= target:
            self.clock.now = self._queue[0][0]
            return True
        self.clock.now = target
        return False

    def write(self, data: bytes) -> bool:
        msgs = self._parser.parse_buffer(data) or []
        for msg in msgs:
            self.received.append(msg)
            self.received_at.append(self.clock.now)
            if self.handler is not None:
                self.handler(self, msg)
        return True

    def reconnect(self, timeout_s: float) -> None:
        self.connected = True

    def close(self) -> None:
        self.connected = False


def _link(ap: FakeAutopilot, sysid: int = 1, **kwargs: object) -> VehicleLink:
    link = VehicleLink(
        "tcp:127.0.0.1:5760",
        sysid=sysid,
        clock=ap.clock,
        sleep=ap.clock.sleep,
        transport_factory=lambda endpoint, timeout: ap,
        **kwargs,  # type: ignore[arg-type]
    )
    link.connect(1.0)
    return link


def _commands(ap: FakeAutopilot, command: int) -> list[dialect.MAVLink_message]:
    return [m for m in ap.received if m.get_msgId() == 76 and m.command == command]


def test_wait_heartbeat_returns_the_autopilot_heartbeat() -> None:
    ap = FakeAutopilot(FakeClock())
    ap.heartbeat(custom_mode=4, delay_s=0.3)
    with _link(ap) as link:
        hb = link.wait_heartbeat(1, timeout_s=2.0)
        assert hb.mode_name == "GUIDED" and hb.sysid == 1
        assert link.heartbeat_age_s() == pytest.approx(0.0)
        ap.clock.now += 1.5
        assert link.heartbeat_age_s() == pytest.approx(1.5)
        assert link.position_age_s() == float("inf")


def test_heartbeat_from_another_sysid_raises_sysid_mismatch() -> None:
    ap = FakeAutopilot(FakeClock(), sysid=4)
    ap.heartbeat()
    with _link(ap, sysid=3) as link, pytest.raises(SysidMismatch) as info:
        link.wait_heartbeat(3, timeout_s=2.0)
    assert (info.value.expected, info.value.found) == (3, 4)


def test_no_heartbeat_times_out_on_the_injected_clock() -> None:
    ap = FakeAutopilot(FakeClock())
    with _link(ap) as link:
        start = ap.clock.now
        with pytest.raises(LinkTimeout):
            link.wait_heartbeat(1, timeout_s=3.0)
        assert ap.clock.now - start == pytest.approx(3.0, abs=0.06)


def test_link_speaks_as_onboard_computer_to_component_1() -> None:
    ap = FakeAutopilot(FakeClock(), sysid=5)
    with _link(ap, sysid=5) as link:
        link.send_heartbeat()
        (hb,) = ap.received
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (5, 191)
        assert (hb.type, hb.autopilot) == (18, 8)  # ONBOARD_CONTROLLER, AUTOPILOT_INVALID
        assert hb.get_header().mlen <= 9 and hb._msgbuf[0] == 0xFD  # MAVLink 2


def test_heartbeat_request_is_request_message_0_and_the_answer_refreshes_the_age() -> None:
    def answer(ap: FakeAutopilot, msg: dialect.MAVLink_message) -> None:
        if msg.get_msgId() == 76 and msg.command == 512 and msg.param1 == 0:
            ap.ack(512, 0)
            ap.heartbeat(custom_mode=4, armed=True, delay_s=0.02)

    ap = FakeAutopilot(FakeClock(), sysid=3, handler=answer)
    with _link(ap, sysid=3) as link:
        ap.clock.now += 3.0
        assert link.heartbeat_age_s() == float("inf")
        before = ap.clock.now
        assert link.request_heartbeat()
        assert ap.clock.now == before  # never waits for the ACK
        (req,) = _commands(ap, 512)
        assert (req.target_system, req.target_component, req.param1) == (3, 1, 0.0)
        link.pause(0.1)
        assert link.heartbeat_age_s() < 0.1
        assert link.last_heartbeat is not None and link.last_heartbeat.armed
        assert link.counters()["heartbeat_requests"] == 1


def test_a_position_from_another_component_of_the_vehicle_is_not_the_vehicle_position() -> None:
    ap = FakeAutopilot(FakeClock(), sysid=4)
    gimbal = dialect.MAVLink(None, 4, 154)
    with _link(ap, sysid=4) as link:
        ap.emit_bytes(dialect.MAVLink_local_position_ned_message(0, 9, 9, -9, 0, 0, 0)
                      .pack(gimbal))
        ap.emit(dialect.MAVLink_local_position_ned_message(0, 1, 2, -3, 0, 0, 0))
        link.pause(0.05)
        assert link.last_position is not None and link.last_position.altitude_m == 3.0
        assert link.counters()["foreign_positions"] == 1


def test_accel_setpoint_is_acceleration_only_with_ned_sign_and_never_waits() -> None:
    ap = FakeAutopilot(FakeClock(), sysid=2)
    limits = AccelLimits(horizontal_mps2=1.0, up_mps2=2.0, down_mps2=2.0)
    with _link(ap, sysid=2, accel_limits=limits) as link:
        before = ap.clock.now
        assert link.send_accel_setpoint(0.3, -0.4, 1.25)
        assert link.send_accel_setpoint(5.0, 0.0, 9.0)
        assert ap.clock.now == before
        first, second = ap.received
        assert first.type_mask == 3135 and first.coordinate_frame == 1
        assert (first.target_system, first.target_component) == (2, 1)
        assert first.afz == pytest.approx(-1.25)
        assert (first.afx, first.afy) == (pytest.approx(0.3), pytest.approx(-0.4))
        assert second.afx == pytest.approx(1.0) and second.afz == pytest.approx(-2.0)
        with pytest.raises(SetpointError):
            link.send_accel_setpoint(float("nan"), 0.0, 0.0)


def test_lost_acks_are_retried_with_increasing_confirmation() -> None:
    ap = FakeAutopilot(FakeClock())
    seen: list[int] = []

    def answer_third(ap: FakeAutopilot, msg: dialect.MAVLink_message) -> None:
        if msg.get_msgId() == 76:
            seen.append(msg.confirmation)
            if len(seen) == 3:
                ap.ack(msg.command, 0)

    ap.handler = answer_third
    with _link(ap) as link:
        ack = link.arm()
        assert ack.result == 0
        assert seen == [0, 1, 2]


def test_command_without_any_ack_raises_command_timeout_naming_it() -> None:
    ap = FakeAutopilot(FakeClock())
    with _link(ap, command_timeout_s=0.5, command_retries=2) as link:
        start = ap.clock.now
        with pytest.raises(CommandTimeout, match="takeoff 2 m") as info:
            link.takeoff(2.0)
        assert info.value.attempts == 3
        assert ap.clock.now - start == pytest.approx(1.5, abs=0.06)
        assert len(_commands(ap, 22)) == 3


def test_in_progress_then_accepted_waits_for_the_final_ack() -> None:
    ap = FakeAutopilot(FakeClock())

    def slow(ap: FakeAutopilot, msg: dialect.MAVLink_message) -> None:
        if msg.get_msgId() == 76:
            ap.ack(msg.command, 5, delay_s=0.1)
            ap.ack(msg.command, 0, delay_s=4.0)

    ap.handler = slow
    with _link(ap, command_timeout_s=0.5) as link:
        assert link.takeoff(2.0).result == 0
        assert len(_commands(ap, 22)) == 1  # no resend while IN_PROGRESS


def test_denied_command_raises_command_denied() -> None:
    ap = FakeAutopilot(FakeClock())
    ap.handler = lambda ap, m: ap.ack(m.command, 2) if m.get_msgId() == 76 else None
    with _link(ap) as link, pytest.raises(CommandDenied, match="arm"):
        link.arm()


def test_drain_survives_garbage_and_returns_the_genuine_telemetry() -> None:
    ap = FakeAutopilot(FakeClock())
    ap.emit_bytes(bytes(range(256)) * 3)
    ap.heartbeat()
    ap.emit_bytes(b"\xfd\xff\x00\x00")
    ap.emit(dialect.MAVLink_local_position_ned_message(5, 0, 0, -1.5, 0, 0, -0.2))
    with _link(ap) as link:
        out = link.drain()
        assert [type(t) for t in out] == [Heartbeat, LocalPosition]
        assert link.last_position is not None and link.last_position.altitude_m == 1.5
        c = link.counters()
        assert c["bytes_discarded"] > 0 and c["frames_ok"] == 2


def test_telemetry_from_other_systems_is_counted_not_returned() -> None:
    ap = FakeAutopilot(FakeClock(), sysid=9)
    ap.heartbeat()
    with _link(ap, sysid=1) as link:
        assert link.drain() == []
        assert link.counters()["foreign_frames"] == 1


def _copter(ready_at: float, clock: FakeClock) -> FakeAutopilot:
    """ArduCopter-like: refuses GUIDED and arming with PreArm texts until ``ready_at``."""
    ap = FakeAutopilot(clock)
    state = {"mode": 0, "armed": False, "alt": 0.0}

    def handle(ap: FakeAutopilot, msg: dialect.MAVLink_message) -> None:
        if msg.get_msgId() != 76:
            return
        ready = ap.clock.now >= ready_at
        if msg.command == 176:
            if ready:
                state["mode"] = int(msg.param2)
                ap.ack(176, 0)
            else:
                ap.emit(dialect.MAVLink_statustext_message(3, b"PreArm: EKF not started", 0, 0))
                ap.ack(176, 4)
        elif msg.command == 400:
            if ready:
                state["armed"] = True
                ap.ack(400, 0)
                ap.heartbeat(state["mode"], armed=True, delay_s=0.02)
            else:
                ap.ack(400, 1)
        elif msg.command == 22:
            ap.ack(22, 0)
            for i in range(1, 31):  # climb to the target over 3 s at 10 Hz
                alt = msg.param7 * i / 30
                lp = dialect.MAVLink_local_position_ned_message(i, 0, 0, -alt, 0, 0, -0.7)
                ap.emit(lp, delay_s=0.1 * i)

    ap.handler = handle
    return ap


def test_prepare_for_flight_retries_politely_until_the_ekf_is_ready() -> None:
    clock = FakeClock()
    ap = _copter(ready_at=clock.now + 40.0, clock=clock)
    ap.heartbeat()
    reports: list[FlightPrepProgress] = []
    with _link(ap, command_timeout_s=0.5) as link:
        pos = link.prepare_for_flight(2.0, ready_timeout_s=90.0, progress_cb=reports.append)
        assert pos.altitude_m == pytest.approx(2.0, abs=0.2)
        assert 40.0 <= clock.now - 100.0 < 50.0
        waiting = [r for r in reports if r.stage == "waiting"]
        assert waiting and any("PreArm: EKF not started" in r.detail for r in waiting)
        assert reports[-1].stage == "ready"
        # polite: one GUIDED attempt per retry interval, not a tight loop
        assert 15 <= len(_commands(ap, 176)) <= 25
        assert any(isinstance(t, StatusText) for t in link.drain())
        # we claimed health with our own heartbeat while preparing
        assert sum(1 for m in ap.received if m.get_msgId() == 0) >= 30


def test_prepare_for_flight_gives_up_with_vehicle_not_ready() -> None:
    clock = FakeClock()
    ap = _copter(ready_at=clock.now + 1000.0, clock=clock)
    ap.heartbeat()
    with _link(ap, command_timeout_s=0.5) as link, pytest.raises(VehicleNotReady, match="PreArm"):
        link.prepare_for_flight(2.0, ready_timeout_s=20.0)


def test_signed_link_drops_unsigned_and_forged_telemetry() -> None:
    key = SigningKey(bytes(range(32)))
    clock = FakeClock()
    ap = FakeAutopilot(clock)
    ap.heartbeat()  # unsigned: must be dropped
    forger = dialect.MAVLink(None, 1, 1)
    forger.signing.secret_key = bytes(32)
    forger.signing.sign_outgoing = True
    forger.signing.timestamp = 2**47  # far future
    ap.emit_bytes(dialect.MAVLink_heartbeat_message(2, 3, 1, 4, 3, 3).pack(forger))
    ap.mav.signing.secret_key = key.secret
    ap.mav.signing.sign_outgoing = True
    ap.mav.signing.timestamp = 1_000_000_000_000
    ap.heartbeat(custom_mode=4)
    with _link(ap, signing=SigningConfig(key), wall_timestamp=lambda: 1_000_000_000_000) as link:
        out = link.drain()
        assert [t.custom_mode for t in out if isinstance(t, Heartbeat)] == [4]
        c = link.counters()
        assert c["sig_unsigned"] == 1 and c["sig_bad"] == 1
        link.send_heartbeat()
        assert ap.received[-1]._msgbuf[2] & 0x01  # our frames go out signed


def test_endpoint_is_parsed_once_and_kept_typed() -> None:
    ap = FakeAutopilot(FakeClock())
    with _link(ap) as link:
        assert link.endpoint == parse_endpoint("tcp:127.0.0.1:5760")
        assert isinstance(link.endpoint, Endpoint)


def test_position_to_setpoint_latency_is_measured_once_per_new_position() -> None:
    ap = FakeAutopilot(FakeClock())
    ap.heartbeat()
    ap.emit(dialect.MAVLink_local_position_ned_message(5, 0, 0, -1.5, 0, 0, -0.2))
    with _link(ap) as link:
        link.drain()
        ap.clock.now += 0.0007  # the tick computes
        assert link.send_accel_setpoint(0.0, 0.0, 0.5)
        ap.clock.now += 0.01
        assert link.send_accel_setpoint(0.0, 0.0, 0.5)  # no new position: not a sample
        assert len(link.position_to_setpoint_s) == 1
        sent, latency = link.position_to_setpoint_s[0]
        assert latency == pytest.approx(0.0007) and sent == pytest.approx(ap.clock.now - 0.01)


def test_the_link_asks_the_profile_its_heartbeat_names_unless_overridden() -> None:
    ap = FakeAutopilot(FakeClock(), autopilot=12)
    ap.heartbeat(custom_mode=6 << 16)
    with _link(ap) as link:
        with pytest.raises(LinkTimeout, match="no autopilot HEARTBEAT"):
            _ = link.profile
        link.wait_heartbeat(1, timeout_s=1.0)
        assert link.profile is PX4_OFFBOARD and link.in_guided_mode()
    ap = FakeAutopilot(FakeClock(), autopilot=12)
    with _link(ap, autopilot="ardupilot") as link:
        assert link.profile is ARDUCOPTER_GUIDED  # no heartbeat needed for an override
    with pytest.raises(ValueError, match="autopilot must be one of"):
        _link(FakeAutopilot(FakeClock()), autopilot="apm")


def test_land_falls_back_to_mode_land_on_arducopter_only() -> None:
    def no_nav_land(ap: FakeAutopilot, msg: dialect.MAVLink_message) -> None:
        if msg.get_msgId() == 76:
            ap.ack(msg.command, 3 if msg.command == 21 else 0)

    ap = FakeAutopilot(FakeClock(), handler=no_nav_land)
    ap.heartbeat()
    with _link(ap) as link:
        link.wait_heartbeat(1, timeout_s=1.0)
        assert link.land().command == 176
        (mode,) = _commands(ap, 176)
        assert mode.param2 == 9.0  # LAND
    ap = FakeAutopilot(FakeClock(), autopilot=12, handler=no_nav_land)
    ap.heartbeat()
    with _link(ap) as link, pytest.raises(CommandUnsupported, match="land"):
        link.wait_heartbeat(1, timeout_s=1.0)
        link.land()
    assert _commands(ap, 176) == []


def _px4(clock: FakeClock, offboard_after_s: float = 0.0) -> FakeAutopilot:
    """PX4-like: OFFBOARD only while setpoints stream (> 2 Hz over the last second) and not
    before ``offboard_after_s``; armed in OFFBOARD it climbs 0.1 m per setpoint toward the
    streamed altitude; NAV_TAKEOFF is not how it is flown here (recorded, never needed)."""
    ap = FakeAutopilot(clock, autopilot=12)
    t0 = clock.now
    state = {"mode": 3 << 16, "armed": False, "alt": 0.0}
    setpoints: list[float] = []

    def position() -> None:
        lp = dialect.MAVLink_local_position_ned_message(0, 0, 0, -state["alt"], 0, 0, 0)
        ap.emit(lp, delay_s=0.005)

    def handle(ap: FakeAutopilot, msg: dialect.MAVLink_message) -> None:
        now = ap.clock.now
        if msg.get_msgId() == 84:
            setpoints.append(now)
            if state["armed"] and state["mode"] == 6 << 16:
                target = -msg.z
                state["alt"] += max(-0.1, min(0.1, target - state["alt"]))
            position()
        elif msg.get_msgId() == 76 and msg.command == 176:
            streaming = sum(1 for t in setpoints if now - t <= 1.0) > 2
            if streaming and now - t0 >= offboard_after_s and msg.param2 == 6:
                state["mode"] = 6 << 16
                ap.ack(176, 0)
                ap.heartbeat(state["mode"], armed=bool(state["armed"]), delay_s=0.02)
            else:
                ap.ack(176, 1)
        elif msg.get_msgId() == 76 and msg.command == 400:
            state["armed"] = True
            ap.ack(400, 0)
            ap.heartbeat(state["mode"], armed=True, delay_s=0.02)
        elif msg.get_msgId() == 76:
            ap.ack(msg.command, 0)

    ap.handler = handle
    ap.heartbeat(state["mode"])
    position()
    return ap


def _setpoint_times(ap: FakeAutopilot) -> list[float]:
    return [t for t, m in zip(ap.received_at, ap.received, strict=True) if m.get_msgId() == 84]


def _longest_gap(times: list[float]) -> float:
    return max(b - a for a, b in itertools.pairwise(times))


def test_px4_preparation_streams_setpoints_before_offboard_and_takes_off_by_them() -> None:
    clock = FakeClock()
    ap = _px4(clock)
    reports: list[FlightPrepProgress] = []
    with _link(ap, command_timeout_s=0.5) as link:
        link.configure_streams({})
        pos = link.prepare_for_flight(2.0, ready_timeout_s=30.0, progress_cb=reports.append)
        assert pos.altitude_m == pytest.approx(2.0, abs=0.2)
        assert link.last_heartbeat is not None and PX4_OFFBOARD.in_control(link.last_heartbeat)
    assert _commands(ap, 22) == []  # no NAV_TAKEOFF on PX4
    times = _setpoint_times(ap)
    (offboard,) = _commands(ap, 176)
    t_offboard = ap.received_at[ap.received.index(offboard)]
    assert t_offboard - times[0] >= 1.0  # streamed for a second first
    assert _longest_gap(times) <= 0.16  # kept streaming while commands waited for their ACKs
    targets = [m for m in ap.received if m.get_msgId() == 84]
    assert {m.type_mask for m in targets} == {3576} and {m.z for m in targets} == {-2.0}
    stages = [r.stage for r in reports]
    assert stages[:3] == ["mode", "arm", "climb"] and stages[-1] == "ready"


def test_px4_preparation_retries_offboard_politely_while_it_is_refused() -> None:
    clock = FakeClock()
    ap = _px4(clock, offboard_after_s=6.0)
    reports: list[FlightPrepProgress] = []
    with _link(ap, command_timeout_s=0.5) as link:
        link.prepare_for_flight(2.0, ready_timeout_s=30.0, progress_cb=reports.append)
    assert 3 <= len(_commands(ap, 176)) <= 5  # one attempt per retry interval
    assert any(r.stage == "waiting" and "TEMPORARILY_REJECTED" in r.detail for r in reports)
    assert _longest_gap(_setpoint_times(ap)) <= 0.16
