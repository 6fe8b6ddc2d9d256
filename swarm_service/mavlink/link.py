"""``VehicleLink``: one MAVLink 2 connection to one autopilot, as its onboard computer.

The link speaks as ``(sysid = the vehicle's sysid, compid = 191 MAV_COMP_ID_ONBOARD_COMPUTER)``
to component 1 of the vehicle.  It owns its transport (context manager), takes a monotonic
clock and a sleep function so tests drive time, and builds everything it sends with the pure
functions of ``setpoints.py`` and ``commands.py``.

Blocking calls (``connect``, ``wait_*``, commands, ``prepare_for_flight``) all have a timeout
and keep decoding telemetry while they wait.  ``drain()`` and ``send_*_setpoint()`` never
block and never raise on bad input or a dropped link: they count, and link health
(``heartbeat_age_s``, ``position_age_s``, ``connected``) tells the caller.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import TracebackType

from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.endpoints import Endpoint, parse_endpoint
from swarm_service.mavlink.errors import (
    CommandRejected,
    CommandTimeout,
    CommandUnsupported,
    LinkClosed,
    LinkError,
    LinkTimeout,
    SysidMismatch,
    VehicleNotReady,
)
from swarm_service.mavlink.framing import FrameDecoder, RawFrame
from swarm_service.mavlink.setpoints import (
    AccelLimits,
    LocalNedTarget,
    accel_target,
    position_target,
    velocity_target,
)
from swarm_service.mavlink.signing import (
    OutgoingTimestamps,
    SignatureVerifier,
    SigningConfig,
    radio_status_only,
    wall_clock_timestamp,
)
from swarm_service.mavlink.telemetry import (
    COPTER_MODE_GUIDED,
    MSG_ID_ATTITUDE,
    MSG_ID_LOCAL_POSITION_NED,
    MSG_ID_SYS_STATUS,
    PX4_MAIN_MODE_OFFBOARD,
    Attitude,
    AutopilotVersion,
    CommandAck,
    EkfStatus,
    Heartbeat,
    LocalPosition,
    ParamValue,
    StatusText,
    SysStatus,
    Telemetry,
    px4_custom_mode,
)
from swarm_service.mavlink.transport import Transport, open_transport

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4

#: Conservative default saturation; the agent passes its configured limits.
DEFAULT_ACCEL_LIMITS = AccelLimits(horizontal_mps2=3.0, up_mps2=4.0, down_mps2=4.0)
#: Default stream rates [Hz] requested by :meth:`VehicleLink.configure_streams`.
DEFAULT_STREAM_RATES_HZ: dict[int, float] = {
    MSG_ID_LOCAL_POSITION_NED: 25.0,
    MSG_ID_ATTITUDE: 10.0,
    MSG_ID_SYS_STATUS: 2.0,
}
_WAIT_SLICE_S = 0.05
_BACKLOG = 2048

Clock = Callable[[], float]
Sleep = Callable[[float], None]
TransportFactory = Callable[[Endpoint, float], Transport]


@dataclass(frozen=True)
class FlightPrepProgress:
    """One report from :meth:`VehicleLink.prepare_for_flight`.

    ``stage`` is ``"mode"``, ``"arm"``, ``"takeoff"``, ``"climb"`` or ``"ready"``;
    ``detail`` says why it is waiting (last rejection, last PreArm STATUSTEXT).
    """

    stage: str
    attempt: int
    elapsed_s: float
    detail: str


ProgressCallback = Callable[[FlightPrepProgress], None]


@dataclass(frozen=True)
class StreamSetup:
    """Outcome of :meth:`VehicleLink.configure_streams` per message id."""

    by_interval: tuple[int, ...]
    """Message ids the autopilot accepted SET_MESSAGE_INTERVAL for."""
    by_data_stream: tuple[int, ...]
    """Message ids requested through the REQUEST_DATA_STREAM fallback (no ACK exists)."""


class VehicleLink:
    """MAVLink 2 link to the autopilot ``sysid`` (component 1) at ``endpoint``.

    ``clock`` is monotonic seconds; ``sleep`` is only used while no transport is open
    (retrying a TCP connect); otherwise waits are ``select`` on the transport.

    With ``signing`` every outgoing frame is signed (MAVLink 2, ``signing.link_id``) with a
    timestamp from :class:`~swarm_service.mavlink.signing.OutgoingTimestamps` (persisted in
    ``signing.timestamp_store``), and every incoming frame goes through our
    :class:`~swarm_service.mavlink.signing.SignatureVerifier` (signature first, then the
    per-stream timestamp) before it is decoded; unsigned, badly signed, replayed and stale
    frames are dropped and counted (``counters()["sig_*"]``).  ``wall_timestamp`` is the
    signing clock (injectable: a companion computer without an RTC boots with a wrong one).
    """

    def __init__(
        self,
        endpoint: Endpoint | str,
        *,
        sysid: int,
        clock: Clock = time.monotonic,
        sleep: Sleep = time.sleep,
        transport_factory: TransportFactory = open_transport,
        accel_limits: AccelLimits = DEFAULT_ACCEL_LIMITS,
        signing: SigningConfig | None = None,
        own_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        target_component: int = MAV_COMP_ID_AUTOPILOT1,
        command_timeout_s: float = 1.5,
        command_retries: int = 3,
        wall_timestamp: Callable[[], int] = wall_clock_timestamp,
    ) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be 1..255, got {sysid}")
        self.endpoint = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint)
        self.sysid = sysid
        self.own_component = own_component
        self.target_component = target_component
        self.accel_limits = accel_limits
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self._clock = clock
        self._sleep = sleep
        self._factory = transport_factory
        self._transport: Transport | None = None
        self._closed = False
        self._t0 = clock()

        self._signing = signing
        accept: Callable[[RawFrame], bool] | None = None
        self.verifier: SignatureVerifier | None = None
        if signing is not None:
            self.verifier = SignatureVerifier(
                signing.key,
                now_timestamp=wall_timestamp,
                accept_unsigned=radio_status_only
                if signing.require_signed_telemetry
                else (lambda f: True),
            )
            accept = self.verifier
        self._decoder = FrameDecoder(accept)
        # Encoder only (never decodes): pymavlink signs outgoing frames correctly; we set the
        # timestamp of every frame ourselves (see _send).
        self._enc = dialect.MAVLink(None, srcSystem=sysid, srcComponent=own_component)
        self._out_ts: OutgoingTimestamps | None = None
        if signing is not None:
            self._out_ts = OutgoingTimestamps(signing.timestamp_store, wall_timestamp)
            self._enc.signing.secret_key = signing.key.secret
            self._enc.signing.link_id = signing.link_id
            self._enc.signing.sign_outgoing = True
            self._enc.signing.timestamp = self._out_ts.last + 1

        self.last_heartbeat: Heartbeat | None = None
        self.last_position: LocalPosition | None = None
        self.last_attitude: Attitude | None = None
        self.last_sys_status: SysStatus | None = None
        self.last_ekf_status: EkfStatus | None = None
        self.autopilot_version: AutopilotVersion | None = None
        self.status_texts: collections.deque[StatusText] = collections.deque(maxlen=50)
        self._heartbeat_t: float = -math.inf
        self._position_t: float = -math.inf
        self._position_unused = False
        self.position_to_setpoint_s: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=4096)
        """(send instant, seconds from the newest LOCAL_POSITION_NED being read to the first
        setpoint sent after it), recent pairs; a benchmark figure, never used for control."""
        self._backlog: collections.deque[Telemetry] = collections.deque(maxlen=_BACKLOG)
        self._requested_rates: dict[int, float] = {}
        self.foreign_frames = 0
        self.tx_frames = 0
        self.tx_dropped = 0
        self.reconnects = 0
        self.heartbeat_requests = 0
        self.foreign_positions = 0

    # -- lifetime -------------------------------------------------------------------------

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the transport and persist the signing timestamp.  Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._out_ts is not None:
            self._out_ts.close()
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def connected(self) -> bool:
        return self._transport is not None and self._transport.connected

    def connect(self, timeout_s: float) -> None:
        """Open the transport, retrying (e.g. while SITL starts) until ``timeout_s``."""
        self._check_open()
        deadline = self._clock() + timeout_s
        last_error: LinkError | None = None
        while True:
            remaining = deadline - self._clock()
            try:
                self._transport = self._factory(self.endpoint, max(remaining, 0.1))
                return
            except LinkError as exc:
                last_error = exc
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise LinkTimeout(
                    f"{self.endpoint}: not reachable within {timeout_s:.1f} s: {last_error}"
                )
            self._sleep(min(0.2, remaining))

    def reconnect(self, timeout_s: float, *, reapply_streams: bool = True) -> Heartbeat:
        """Re-open a dropped link and wait for a fresh HEARTBEAT (mode, armed) from it.

        The caller decides from the returned heartbeat what to do next; nothing resumes
        blindly.  Stream rates requested earlier are requested again.
        """
        self._check_open()
        deadline = self._clock() + timeout_s
        self._decoder.reset()
        self.last_heartbeat = None
        self._heartbeat_t = -math.inf
        self._position_t = -math.inf
        last_error: LinkError | None = None
        while self._clock() < deadline:
            try:
                if self._transport is None:
                    self._transport = self._factory(self.endpoint, deadline - self._clock())
                else:
                    self._transport.reconnect(max(deadline - self._clock(), 0.1))
                break
            except LinkError as exc:
                last_error = exc
                self._sleep(min(0.2, max(deadline - self._clock(), 0.0)))
        else:
            raise LinkTimeout(
                f"{self.endpoint}: reconnect failed within {timeout_s} s: {last_error}"
            )
        self.reconnects += 1
        hb = self.wait_heartbeat(self.sysid, max(deadline - self._clock(), 0.1))
        if reapply_streams and self._requested_rates:
            for msg_id, hz in list(self._requested_rates.items()):
                self._send_interval_or_stream(msg_id, hz, max(deadline - self._clock(), 0.5))
        return hb

    # -- receiving ------------------------------------------------------------------------

    def drain(self) -> list[Telemetry]:
        """Everything decoded from the autopilot since the last call; never blocks or raises.

        Telemetry consumed while a blocking call waited is returned here too (bounded).
        """
        if self._transport is not None:
            self._read_once()
        out = list(self._backlog)
        self._backlog.clear()
        return out

    def poll(self, timeout_s: float = 0.0) -> list[Telemetry]:
        """Wait at most ``timeout_s`` for bytes, then :meth:`drain`."""
        if self._transport is not None and timeout_s > 0:
            self._transport.wait_readable(timeout_s)
        return self.drain()

    def _read_once(self) -> list[Telemetry]:
        assert self._transport is not None
        data = self._transport.read_available()
        if not data:
            return []
        now = self._clock()
        fresh: list[Telemetry] = []
        for frame, telemetry in self._decoder.feed(data):
            if frame.sysid != self.sysid:
                self.foreign_frames += 1
                continue
            if telemetry is None:
                continue
            self._absorb(telemetry, now)
            fresh.append(telemetry)
        self._backlog.extend(fresh)
        return fresh

    def _absorb(self, t: Telemetry, now: float) -> None:
        if isinstance(t, Heartbeat):
            if t.compid == self.target_component and t.autopilot != MAV_AUTOPILOT_INVALID:
                self.last_heartbeat = t
                self._heartbeat_t = now
        elif isinstance(t, LocalPosition):
            if t.compid != self.target_component:
                # a gimbal, camera or companion on the vehicle's sysid: not the EKF's estimate
                self.foreign_positions += 1
                return
            self.last_position = t
            self._position_t = now
            self._position_unused = True
        elif isinstance(t, Attitude):
            self.last_attitude = t
        elif isinstance(t, SysStatus):
            self.last_sys_status = t
        elif isinstance(t, EkfStatus):
            self.last_ekf_status = t
        elif isinstance(t, AutopilotVersion):
            self.autopilot_version = t
        elif isinstance(t, StatusText):
            self.status_texts.append(t)

    def _wait_for(
        self, predicate: Callable[[Telemetry], bool], deadline: float
    ) -> Telemetry | None:
        """Read until a telemetry item satisfies ``predicate`` or ``deadline`` passes."""
        self._check_open()
        while True:
            if self._transport is not None:
                for t in self._read_once():
                    if predicate(t):
                        return t
            remaining = deadline - self._clock()
            if remaining <= 0:
                return None
            if self._transport is None or not self._transport.connected:
                self._sleep(min(remaining, _WAIT_SLICE_S))
            else:
                self._transport.wait_readable(min(remaining, _WAIT_SLICE_S))

    def pause(self, duration_s: float) -> None:
        """Keep reading telemetry for ``duration_s`` (a polite wait between retries)."""
        self._wait_for(lambda t: False, self._clock() + duration_s)

    # -- health ---------------------------------------------------------------------------

    def heartbeat_age_s(self) -> float:
        """Seconds since the autopilot's last HEARTBEAT (inf if none yet)."""
        return self._clock() - self._heartbeat_t

    def position_age_s(self) -> float:
        """Seconds since the last LOCAL_POSITION_NED (inf if none yet)."""
        return self._clock() - self._position_t

    def counters(self) -> dict[str, int]:
        """Parser, signing and link counters (all monotonically increasing)."""
        out = self._decoder.counters.as_dict()
        out.update(
            foreign_frames=self.foreign_frames,
            tx_frames=self.tx_frames,
            tx_dropped=self.tx_dropped,
            reconnects=self.reconnects,
            heartbeat_requests=self.heartbeat_requests,
            foreign_positions=self.foreign_positions,
        )
        if self.verifier is not None:
            v = self.verifier.counters
            out.update(
                sig_accepted=v.accepted,
                sig_unsigned=v.unsigned,
                sig_bad=v.bad_signature,
                sig_replayed=v.replayed,
                sig_stale_new_stream=v.stale_new_stream,
            )
        if self._out_ts is not None:
            out.update(sig_ts_saves=self._out_ts.saves, sig_ts_save_errors=self._out_ts.save_errors)
        return out

    def rx_dropped(self) -> int:
        """Received frames dropped as bad: CRC errors, unknown ids, impossible headers,
        undecodable, non-finite or implausible payloads, refused signatures (line noise bytes
        between frames are in ``bytes_discarded``, not here)."""
        c = self._decoder.counters
        return (c.crc_errors + c.unknown_msgid + c.bad_header + c.decode_errors
                + c.rejected_nonfinite + c.rejected_implausible + c.signature_rejected)

    # -- identity -------------------------------------------------------------------------

    def wait_heartbeat(
        self, expected_sysid: int | None = None, timeout_s: float = 5.0
    ) -> Heartbeat:
        """Wait for an autopilot HEARTBEAT; :class:`SysidMismatch` if it is another sysid.

        Frames from other systems are counted as foreign and otherwise ignored by the link,
        so the mismatch check looks at raw frames here.
        """
        self._check_open()
        expected = self.sysid if expected_sysid is None else expected_sysid
        deadline = self._clock() + timeout_s
        while True:
            if self._transport is not None:
                data = self._transport.read_available()
                if data:
                    now = self._clock()
                    for frame, t in self._decoder.feed(data):
                        if not isinstance(t, Heartbeat):
                            if frame.sysid == self.sysid and t is not None:
                                self._absorb(t, now)
                                self._backlog.append(t)
                            elif frame.sysid != self.sysid:
                                self.foreign_frames += 1
                            continue
                        is_autopilot = (
                            t.autopilot != MAV_AUTOPILOT_INVALID
                            and t.compid == self.target_component
                        )
                        if is_autopilot and t.sysid != expected:
                            raise SysidMismatch(expected, t.sysid)
                        if t.sysid == self.sysid:
                            self._absorb(t, now)
                            self._backlog.append(t)
                            if is_autopilot:
                                return t
                        else:
                            self.foreign_frames += 1
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise LinkTimeout(
                    f"{self.endpoint}: no autopilot HEARTBEAT within {timeout_s:.1f} s"
                    + self._signing_hint()
                )
            if self._transport is None:
                raise LinkClosed(f"{self.endpoint}: not connected")
            self._transport.wait_readable(min(remaining, _WAIT_SLICE_S))

    def _signing_hint(self) -> str:
        """Why nothing got through, when signing dropped frames (for timeout messages)."""
        if self.verifier is None:
            return ""
        v = self.verifier.counters
        dropped = v.unsigned + v.bad_signature + v.replayed + v.stale_new_stream
        if dropped == 0:
            return ""
        return (
            f"; signing dropped {dropped} frames (unsigned {v.unsigned}, bad signature "
            f"{v.bad_signature}, replayed {v.replayed}, stale {v.stale_new_stream}): is "
            "signing set up on the autopilot with the same key?"
        )

    # -- sending --------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise LinkClosed(f"{self.endpoint}: link is closed")

    def _send(self, msg: dialect.MAVLink_message) -> bool:
        if self._transport is None:
            self.tx_dropped += 1
            return False
        if self._out_ts is not None:
            # strictly above the last frame, the wall clock (an idle link must not fall more
            # than a minute behind, or a restarted peer rejects it as a stale new stream) and
            # the newest correctly signed timestamp received (MAVLink signing spec)
            floor = self.verifier.timestamp if self.verifier is not None else 0
            self._enc.signing.timestamp = self._out_ts.next(floor)
        data = msg.pack(self._enc)
        self._enc.seq = (self._enc.seq + 1) % 256
        ok = self._transport.write(data)
        if ok:
            self.tx_frames += 1
        else:
            self.tx_dropped += 1
        return ok

    def time_boot_ms(self) -> int:
        """Our milliseconds since the link was created (for setpoint time stamps)."""
        return max(0, int((self._clock() - self._t0) * 1000.0))

    def send_heartbeat(self) -> bool:
        """Our HEARTBEAT as onboard controller; call at 1 Hz only while the loop is healthy."""
        self._check_open()
        return self._send(
            self._enc.heartbeat_encode(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
            )
        )

    def request_heartbeat(self) -> bool:
        """Ask for one HEARTBEAT now (REQUEST_MESSAGE 0, no wait for the ACK); non-blocking.

        For a lossy link whose position stream is fresh but whose 1 Hz HEARTBEATs went
        missing: every request is one more chance to hear the mode and arming state before
        the HEARTBEAT timeout.  ArduPilot (GCS_Common's message map) and PX4 answer it.
        """
        self._check_open()
        spec = cmds.request_message(dialect.MAVLINK_MSG_ID_HEARTBEAT)
        self.heartbeat_requests += 1
        return self._send(self._enc.command_long_encode(
            self.sysid, self.target_component, spec.command, 0, *spec.params))

    def send_target(self, target: LocalNedTarget) -> bool:
        """Send a built SET_POSITION_TARGET_LOCAL_NED; non-blocking, False if not sent."""
        self._check_open()
        ok = self._send(self._enc.set_position_target_local_ned_encode(*target))
        if ok and self._position_unused:
            self._position_unused = False
            sent = self._clock()
            self.position_to_setpoint_s.append((sent, sent - self._position_t))
        return ok

    def send_accel_setpoint(
        self, a_north_mps2: float, a_east_mps2: float, a_up_mps2: float
    ) -> bool:
        """Acceleration-only target (type_mask 3135), saturated to ``accel_limits``.

        Up-positive ``a_up_mps2`` (kinematic, gravity excluded); NED sign applied on the
        wire.  Never waits; returns False when the frame could not be queued.  Raises
        :class:`~swarm_service.mavlink.errors.SetpointError` for non-finite input.
        """
        return self.send_target(
            accel_target(
                a_north_mps2,
                a_east_mps2,
                a_up_mps2,
                limits=self.accel_limits,
                target_system=self.sysid,
                target_component=self.target_component,
                time_boot_ms=self.time_boot_ms(),
            )
        )

    def send_position_setpoint(self, north_m: float, east_m: float, altitude_m: float) -> bool:
        """Position target (type_mask 3576), ``altitude_m`` up-positive."""
        return self.send_target(
            position_target(
                north_m,
                east_m,
                altitude_m,
                target_system=self.sysid,
                target_component=self.target_component,
                time_boot_ms=self.time_boot_ms(),
            )
        )

    def send_velocity_setpoint(
        self, v_north_mps: float, v_east_mps: float, climb_rate_mps: float
    ) -> bool:
        """Velocity target (type_mask 3527), ``climb_rate_mps`` up-positive."""
        return self.send_target(
            velocity_target(
                v_north_mps,
                v_east_mps,
                climb_rate_mps,
                target_system=self.sysid,
                target_component=self.target_component,
                time_boot_ms=self.time_boot_ms(),
            )
        )

    # -- commands -------------------------------------------------------------------------

    def command_long(
        self,
        spec: cmds.CommandSpec,
        timeout_s: float | None = None,
        retries: int | None = None,
        in_progress_timeout_s: float = 10.0,
    ) -> CommandAck:
        """Send COMMAND_LONG and wait for its COMMAND_ACK (see :class:`AckWaiter`).

        Retries bump ``confirmation``.  Returns the ACCEPTED ack; raises
        :class:`CommandTimeout` or a :class:`CommandRejected` subclass naming the command.
        """
        self._check_open()
        waiter = cmds.AckWaiter(
            spec,
            target_system=self.sysid,
            own_system=self.sysid,
            own_component=self.own_component,
            timeout_s=self.command_timeout_s if timeout_s is None else timeout_s,
            retries=self.command_retries if retries is None else retries,
            in_progress_timeout_s=in_progress_timeout_s,
        )
        while True:
            step = waiter.step(self._clock())
            if isinstance(step, cmds.SendCommand):
                self._send(
                    self._enc.command_long_encode(
                        self.sysid,
                        self.target_component,
                        spec.command,
                        step.confirmation,
                        *spec.params,
                    )
                )
                continue
            ack = self._wait_for(
                lambda t: isinstance(t, CommandAck) and waiter.matches(t), step.deadline
            )
            if isinstance(ack, CommandAck) and waiter.feed(ack, self._clock()):
                return ack

    def request_capabilities(self, timeout_s: float = 2.0) -> AutopilotVersion | None:
        """Read AUTOPILOT_VERSION (REQUEST_MESSAGE 148, else the deprecated
        REQUEST_AUTOPILOT_CAPABILITIES).  ``None`` when the autopilot offers neither."""
        for spec in (cmds.request_autopilot_version(), cmds.request_autopilot_capabilities()):
            deadline = self._clock() + timeout_s
            try:
                self.command_long(spec, timeout_s=min(timeout_s, 1.0), retries=1)
            except (CommandRejected, CommandTimeout):
                continue
            if self.autopilot_version is not None:
                return self.autopilot_version
            got = self._wait_for(lambda t: isinstance(t, AutopilotVersion), deadline)
            if isinstance(got, AutopilotVersion):
                return got
        return self.autopilot_version

    def read_param(self, name: str, timeout_s: float = 1.0, attempts: int = 2) -> float | None:
        """One parameter by name (PARAM_REQUEST_READ → PARAM_VALUE); ``None`` if the
        autopilot does not answer (or has no such parameter) within the attempts."""
        self._check_open()
        if not name or len(name) > 16 or not name.isascii():
            raise ValueError(f"parameter name must be 1-16 ASCII characters, got {name!r}")
        for _ in range(max(1, attempts)):
            self._send(self._enc.param_request_read_encode(
                self.sysid, self.target_component, name.encode(), -1))
            got = self._wait_for(lambda t: isinstance(t, ParamValue) and t.name == name,
                                 self._clock() + timeout_s)
            if isinstance(got, ParamValue) and math.isfinite(got.value):
                return float(got.value)
        return None

    def set_message_interval(self, msg_id: int, rate_hz: float) -> CommandAck:
        """SET_MESSAGE_INTERVAL for ``msg_id``; raises like :meth:`command_long`."""
        ack = self.command_long(cmds.message_interval(msg_id, rate_hz))
        self._requested_rates[msg_id] = rate_hz
        return ack

    def request_data_stream(self, stream_id: int, rate_hz: int) -> bool:
        """Legacy REQUEST_DATA_STREAM (no ACK exists; check the stream's age instead)."""
        self._check_open()
        return self._send(
            self._enc.request_data_stream_encode(
                self.sysid, self.target_component, stream_id, max(1, int(rate_hz)), 1
            )
        )

    def _send_interval_or_stream(self, msg_id: int, hz: float, timeout_s: float) -> bool:
        try:
            self.command_long(
                cmds.message_interval(msg_id, hz),
                timeout_s=min(self.command_timeout_s, timeout_s),
            )
            return True
        except (CommandRejected, CommandTimeout):
            stream = cmds.DATA_STREAM_OF_MESSAGE.get(msg_id)
            if stream is not None:
                self.request_data_stream(stream, math.ceil(hz))
            return False

    def configure_streams(self, rates_hz: dict[int, float] | None = None) -> StreamSetup:
        """Ask for telemetry (default: LOCAL_POSITION_NED 25 Hz, ATTITUDE 10, SYS_STATUS 2).

        Real ArduCopter streams nothing until asked.  Each message is requested with
        SET_MESSAGE_INTERVAL; where that is rejected or unanswered, the matching
        REQUEST_DATA_STREAM is sent instead.
        """
        rates = DEFAULT_STREAM_RATES_HZ if rates_hz is None else rates_hz
        by_interval: list[int] = []
        by_stream: list[int] = []
        for msg_id, hz in rates.items():
            self._requested_rates[msg_id] = hz
            if self._send_interval_or_stream(msg_id, hz, self.command_timeout_s):
                by_interval.append(msg_id)
            else:
                by_stream.append(msg_id)
        return StreamSetup(tuple(by_interval), tuple(by_stream))

    def _require_heartbeat(self) -> Heartbeat:
        if self.last_heartbeat is None:
            raise LinkTimeout(f"{self.endpoint}: no autopilot HEARTBEAT seen yet")
        return self.last_heartbeat

    def set_mode_guided(self) -> CommandAck:
        """GUIDED (ArduPilot custom mode 4) or, when the heartbeat says PX4, OFFBOARD.

        PX4 refuses OFFBOARD unless setpoints already stream at > 2 Hz: start streaming
        before calling this on PX4.
        """
        hb = self._require_heartbeat()
        spec = cmds.set_mode_px4(PX4_MAIN_MODE_OFFBOARD) if hb.is_px4 else cmds.set_mode_ardupilot()
        return self.command_long(spec)

    def in_guided_mode(self) -> bool:
        """True when the last heartbeat shows GUIDED (ArduPilot) / OFFBOARD (PX4)."""
        hb = self.last_heartbeat
        if hb is None:
            return False
        if hb.is_px4:
            return (hb.custom_mode & 0x00FF0000) == px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
        return hb.custom_mode == COPTER_MODE_GUIDED

    def arm(self, force: bool = False) -> CommandAck:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); ``force`` bypasses pre-arm checks."""
        return self.command_long(cmds.arm(force))

    def disarm(self, force: bool = False) -> CommandAck:
        return self.command_long(cmds.disarm(force))

    def takeoff(self, alt_m: float) -> CommandAck:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home [m; up-positive]."""
        return self.command_long(cmds.takeoff(alt_m))

    def land(self) -> CommandAck:
        """MAV_CMD_NAV_LAND here; falls back to DO_SET_MODE LAND where NAV_LAND is unsupported."""
        try:
            return self.command_long(cmds.land())
        except CommandUnsupported:
            hb = self._require_heartbeat()
            if hb.is_px4:
                raise
            return self.command_long(cmds.set_mode_ardupilot(9, "LAND"))

    def wait_armed(self, armed: bool = True, timeout_s: float = 5.0) -> Heartbeat:
        """Wait until a HEARTBEAT shows the requested arming state."""
        if self.last_heartbeat is not None and self.last_heartbeat.armed == armed:
            return self.last_heartbeat
        got = self._wait_for(
            lambda t: (
                isinstance(t, Heartbeat) and t.compid == self.target_component and t.armed == armed
            ),
            self._clock() + timeout_s,
        )
        if not isinstance(got, Heartbeat):
            state = "armed" if armed else "disarmed"
            raise LinkTimeout(f"{self.endpoint}: vehicle not {state} within {timeout_s:.1f} s")
        return got

    def wait_disarmed(self, timeout_s: float) -> Heartbeat:
        """Wait until a HEARTBEAT shows the vehicle disarmed (e.g. after landing)."""
        return self.wait_armed(False, timeout_s)

    def wait_altitude(
        self, target_m: float, tolerance_m: float = 0.15, timeout_s: float = 30.0
    ) -> LocalPosition:
        """Wait until LOCAL_POSITION_NED altitude is within ``tolerance_m`` of ``target_m``."""

        def close_enough(t: Telemetry) -> bool:
            return isinstance(t, LocalPosition) and abs(t.altitude_m - target_m) <= tolerance_m

        if self.last_position is not None and close_enough(self.last_position):
            return self.last_position
        got = self._wait_for(close_enough, self._clock() + timeout_s)
        if not isinstance(got, LocalPosition):
            alt = (
                "unknown" if self.last_position is None else f"{self.last_position.altitude_m:.2f}"
            )
            raise LinkTimeout(
                f"{self.endpoint}: altitude {target_m:g}±{tolerance_m:g} m not reached within "
                f"{timeout_s:.1f} s (last {alt} m)"
            )
        return got

    def prepare_for_flight(
        self,
        start_alt_m: float,
        ready_timeout_s: float,
        progress_cb: ProgressCallback | None = None,
        *,
        retry_interval_s: float = 2.0,
        altitude_tolerance_m: float = 0.2,
        send_heartbeats: bool = True,
    ) -> LocalPosition:
        """GUIDED → arm → takeoff → climb to ``start_alt_m``, retrying politely.

        Real ArduCopter needs ~40 s of EKF start-up: until then GUIDED and arming are refused
        (FAILED / TEMPORARILY_REJECTED, with "PreArm: …" STATUSTEXTs), and an armed copter
        that does not take off disarms itself.  Every refusal is reported through
        ``progress_cb`` and retried after ``retry_interval_s`` until ``ready_timeout_s``; a
        permanent refusal (DENIED, UNSUPPORTED) raises at once.  Raises
        :class:`VehicleNotReady` on timeout.  Sends our HEARTBEAT at 1 Hz meanwhile unless
        ``send_heartbeats`` is False.
        """
        t_start = self._clock()
        deadline = t_start + ready_timeout_s
        attempt = 0
        last_hb_sent = -math.inf
        detail = ""

        def report(stage: str, text: str) -> None:
            if progress_cb is not None:
                progress_cb(FlightPrepProgress(stage, attempt, self._clock() - t_start, text))

        def beat() -> None:
            nonlocal last_hb_sent
            if send_heartbeats and self._clock() - last_hb_sent >= 1.0:
                self.send_heartbeat()
                last_hb_sent = self._clock()

        def wait_retry() -> None:
            end = min(self._clock() + retry_interval_s, deadline)
            while self._clock() < end:
                beat()
                self.pause(min(0.5, end - self._clock()))

        def why(exc: Exception) -> str:
            text = str(exc)
            prearm = [s.text for s in self.status_texts if "arm" in s.text.lower()]
            return f"{text}; {prearm[-1]}" if prearm else text

        if self.last_heartbeat is None:
            self.wait_heartbeat(self.sysid, max(deadline - self._clock(), 0.1))
        while self._clock() < deadline:
            attempt += 1
            beat()
            try:
                if not self.in_guided_mode():
                    report("mode", detail or "setting GUIDED")
                    self.set_mode_guided()
                    self.pause(0.1)
                if not (self.last_heartbeat is not None and self.last_heartbeat.armed):
                    report("arm", "arming")
                    self.arm()
                    self.wait_armed(True, min(3.0, max(deadline - self._clock(), 0.1)))
                pos = self.last_position
                if pos is None or pos.altitude_m < start_alt_m - altitude_tolerance_m:
                    report("takeoff", f"takeoff to {start_alt_m:g} m")
                    self.takeoff(start_alt_m)
                report("climb", f"climbing to {start_alt_m:g} m")
                while True:
                    beat()
                    try:
                        pos = self.wait_altitude(
                            start_alt_m,
                            altitude_tolerance_m,
                            min(1.0, max(deadline - self._clock(), 0.05)),
                        )
                        report("ready", f"at {pos.altitude_m:.2f} m")
                        return pos
                    except LinkTimeout:
                        if not self._require_heartbeat().armed or self._clock() >= deadline:
                            raise  # disarmed itself (no climb) or out of time: retry / give up
            except (CommandRejected, CommandTimeout, LinkTimeout) as exc:
                if isinstance(exc, CommandRejected) and not exc.retry_may_succeed:
                    raise
                detail = why(exc)
                report("waiting", detail)
                wait_retry()
        raise VehicleNotReady(
            f"{self.endpoint}: not ready for flight within {ready_timeout_s:.0f} s"
            + (f": {detail}" if detail else "")
        )


def open_links(
    specs: Iterable[tuple[str, int]], connect_timeout_s: float, heartbeat_timeout_s: float
) -> list[VehicleLink]:
    """Open several links all-or-none: on any failure every opened link is closed."""
    links: list[VehicleLink] = []
    try:
        for endpoint, sysid in specs:
            link = VehicleLink(endpoint, sysid=sysid)
            links.append(link)
            link.connect(connect_timeout_s)
            link.wait_heartbeat(sysid, heartbeat_timeout_s)
    except BaseException:
        for link in links:
            link.close()
        raise
    return links
