"""``VehicleLink``: one MAVLink 2 connection to one autopilot, as its onboard computer.

The link speaks as ``(sysid = the vehicle's sysid, compid = 191 MAV_COMP_ID_ONBOARD_COMPUTER)``
to component 1 of the vehicle.  It is a thin facade over the units that do the work:

* :class:`~swarm_service.mavlink.connection.Connection`: transport, signing, frames in/out;
* :class:`~swarm_service.mavlink.cache.TelemetryCache`: newest telemetry and its ages;
* :class:`~swarm_service.mavlink.receiver.Receiver`: reading and every bounded wait;
* :class:`~swarm_service.mavlink.commander.Commander`: commands with COMMAND_ACK;
* :class:`~swarm_service.mavlink.streams.StreamsAndParams`: message rates, parameters;
* :class:`~swarm_service.mavlink.sender.SetpointSender`: setpoints and our HEARTBEAT;
* the :class:`~swarm_service.mavlink.profiles.AutopilotProfile` of the flight stack (chosen
  from its HEARTBEAT, or named by ``autopilot=``): modes, "in control", flight preparation,
  limits, landing.

The link owns its transport (context manager), takes a monotonic clock and a sleep function so
tests drive time.  Blocking calls (``connect``, ``wait_*``, commands, ``prepare_for_flight``)
all have a timeout and keep decoding telemetry while they wait.  ``drain()`` and
``send_*()`` never block and never raise on bad input or a dropped link: they count, and link
health (``heartbeat_age_s``, ``position_age_s``, ``connected``) tells the caller.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from types import TracebackType

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.cache import TelemetryCache
from swarm_service.mavlink.commander import Commander
from swarm_service.mavlink.connection import Clock, Connection, Sleep, TransportFactory
from swarm_service.mavlink.endpoints import Endpoint, parse_endpoint
from swarm_service.mavlink.errors import LinkTimeout
from swarm_service.mavlink.profiles import (
    AUTO,
    AutopilotProfile,
    FlightPrep,
    FlightPrepProgress,
    ProgressCallback,
    select_profile,
)
from swarm_service.mavlink.receiver import Receiver
from swarm_service.mavlink.sender import SetpointSender
from swarm_service.mavlink.setpoints import AccelLimits, LocalNedTarget
from swarm_service.mavlink.signing import SigningConfig, wall_clock_timestamp
from swarm_service.mavlink.streams import DEFAULT_STREAM_RATES_HZ, StreamSetup
from swarm_service.mavlink.streams import StreamsAndParams as _Streams
from swarm_service.mavlink.telemetry import (
    Attitude,
    AutopilotVersion,
    CommandAck,
    EkfStatus,
    Heartbeat,
    LocalPosition,
    StatusText,
    SysStatus,
    Telemetry,
)
from swarm_service.mavlink.transport import open_transport

__all__ = [
    "DEFAULT_ACCEL_LIMITS",
    "DEFAULT_STREAM_RATES_HZ",
    "FlightPrepProgress",
    "ProgressCallback",
    "StreamSetup",
    "VehicleLink",
]

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_AUTOPILOT1 = 1

#: Conservative default saturation; the agent passes its configured limits.
DEFAULT_ACCEL_LIMITS = AccelLimits(horizontal_mps2=3.0, up_mps2=4.0, down_mps2=4.0)


class VehicleLink:
    """MAVLink 2 link to the autopilot ``sysid`` (component 1) at ``endpoint``.

    ``clock`` is monotonic seconds; ``sleep`` is only used while no transport is open
    (retrying a TCP connect); otherwise waits are ``select`` on the transport.  ``signing``
    and ``wall_timestamp``: see :class:`~swarm_service.mavlink.connection.Connection`
    (dropped frames are counted in ``counters()["sig_*"]``).

    ``autopilot`` is ``"auto"`` (the profile the autopilot's HEARTBEAT names) or a key of
    :data:`~swarm_service.mavlink.profiles.PROFILES` (``"ardupilot"``, ``"px4"``): the hook
    for a per-agent override.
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
        autopilot: str = AUTO,
    ) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be 1..255, got {sysid}")
        select_profile(0, autopilot)  # a bad override fails here, not at the first heartbeat
        self.endpoint = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint)
        self.sysid = sysid
        self.own_component = own_component
        self.target_component = target_component
        self.autopilot = autopilot
        self._clock = clock
        self.reconnects = 0
        self.conn = Connection(self.endpoint, sysid=sysid, own_component=own_component,
                               clock=clock, sleep=sleep, transport_factory=transport_factory,
                               signing=signing, wall_timestamp=wall_timestamp)
        self.cache = TelemetryCache(target_component)
        self.rx = Receiver(self.conn, self.cache, sysid=sysid, clock=clock)
        self.commander = Commander(self.conn, self.rx, sysid=sysid, own_component=own_component,
                                   target_component=target_component, clock=clock,
                                   timeout_s=command_timeout_s, retries=command_retries)
        self.streams = _Streams(self.commander, clock=clock)
        self.sender = SetpointSender(self.conn, self.cache, sysid=sysid,
                                     target_component=target_component, clock=clock,
                                     accel_limits=accel_limits)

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
        self.conn.close()

    @property
    def connected(self) -> bool:
        return self.conn.connected

    def connect(self, timeout_s: float) -> None:
        """Open the transport, retrying (e.g. while SITL starts) until ``timeout_s``."""
        self.conn.open(timeout_s)

    def reconnect(self, timeout_s: float, *, reapply_streams: bool = True) -> Heartbeat:
        """Re-open a dropped link and wait for a fresh HEARTBEAT (mode, armed) from it.

        The caller decides from the returned heartbeat what to do next; nothing resumes
        blindly.  Stream rates requested earlier are requested again.
        """
        self.conn.check_open()
        deadline = self._clock() + timeout_s
        self.cache.forget_link()
        self.conn.reopen(deadline, timeout_s)
        self.reconnects += 1
        hb = self.wait_heartbeat(self.sysid, max(deadline - self._clock(), 0.1))
        if reapply_streams:
            self.streams.reapply(deadline)
        return hb

    # -- the profile ----------------------------------------------------------------------

    @property
    def profile(self) -> AutopilotProfile:
        """The flight stack's profile; LinkTimeout before its first HEARTBEAT (unless an
        override names it)."""
        hb = self.last_heartbeat
        if hb is None and self.autopilot == AUTO:
            raise LinkTimeout(f"{self.endpoint}: no autopilot HEARTBEAT seen yet")
        return select_profile(hb.autopilot if hb is not None else 0, self.autopilot)

    def in_guided_mode(self) -> bool:
        """True when the last heartbeat shows the profile's control mode (GUIDED on
        ArduPilot, OFFBOARD on PX4), armed or not."""
        hb = self.last_heartbeat
        return hb is not None and self.profile.in_control_mode(hb)

    def set_control_mode(self) -> CommandAck:
        """DO_SET_MODE into the profile's control mode (GUIDED / OFFBOARD).

        PX4 refuses OFFBOARD unless setpoints already stream at > 2 Hz: its
        :meth:`prepare_for_flight` streams them first.
        """
        return self.command_long(self.profile.control_mode_command())

    def land(self) -> CommandAck:
        """Land here, the profile's way (MAV_CMD_NAV_LAND, ArduPilot: else mode LAND)."""
        return self.profile.land(self)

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
        """Bring the vehicle to hover at ``start_alt_m`` in the control mode, the profile's
        way (ArduCopter: GUIDED → arm → takeoff → climb), retrying politely.

        Every refusal is reported through ``progress_cb`` and retried after
        ``retry_interval_s`` until ``ready_timeout_s``; a permanent refusal (DENIED,
        UNSUPPORTED) raises at once.  Raises :class:`VehicleNotReady` on timeout.  Sends our
        HEARTBEAT at 1 Hz meanwhile unless ``send_heartbeats`` is False.
        """
        prep = FlightPrep(self, start_alt_m, ready_timeout_s, progress_cb,
                          retry_interval_s=retry_interval_s,
                          altitude_tolerance_m=altitude_tolerance_m,
                          send_heartbeats=send_heartbeats)
        if self.last_heartbeat is None:  # the profile is the HEARTBEAT's
            self.wait_heartbeat(self.sysid, prep.remaining_s(0.1))
        return self.profile.prepare_for_flight(self, prep)

    # -- receiving ------------------------------------------------------------------------

    def now(self) -> float:
        """The link's clock [s, monotonic]."""
        return self._clock()

    def drain(self) -> list[Telemetry]:
        """Everything decoded from the autopilot since the last call; never blocks or raises.

        Telemetry consumed while a blocking call waited is returned here too (bounded).
        """
        return self.rx.drain()

    def poll(self, timeout_s: float = 0.0) -> list[Telemetry]:
        """Wait at most ``timeout_s`` for bytes, then :meth:`drain`."""
        if self.conn.transport is not None and timeout_s > 0:
            self.conn.transport.wait_readable(timeout_s)
        return self.drain()

    def pause(self, duration_s: float) -> None:
        """Keep reading telemetry for ``duration_s`` (a polite wait between retries)."""
        self.rx.pause(duration_s)

    def while_waiting(self, hook: Callable[[], None]) -> AbstractContextManager[None]:
        """Call ``hook()`` on every slice of every wait inside the ``with`` block."""
        return self.rx.while_waiting(hook)

    def wait_heartbeat(
        self, expected_sysid: int | None = None, timeout_s: float = 5.0
    ) -> Heartbeat:
        """Wait for an autopilot HEARTBEAT; :class:`SysidMismatch` if it is another sysid."""
        expected = self.sysid if expected_sysid is None else expected_sysid
        return self.rx.wait_heartbeat(expected, timeout_s)

    def wait_armed(self, armed: bool = True, timeout_s: float = 5.0) -> Heartbeat:
        """Wait until a HEARTBEAT shows the requested arming state."""
        return self.rx.wait_armed(armed, timeout_s)

    def wait_disarmed(self, timeout_s: float) -> Heartbeat:
        """Wait until a HEARTBEAT shows the vehicle disarmed (e.g. after landing)."""
        return self.rx.wait_armed(False, timeout_s)

    def wait_altitude(
        self, target_m: float, tolerance_m: float = 0.15, timeout_s: float = 30.0
    ) -> LocalPosition:
        """Wait until LOCAL_POSITION_NED altitude is within ``tolerance_m`` of ``target_m``."""
        return self.rx.wait_altitude(target_m, tolerance_m, timeout_s)

    # -- what is known --------------------------------------------------------------------

    @property
    def last_heartbeat(self) -> Heartbeat | None:
        return self.cache.last_heartbeat

    @property
    def last_position(self) -> LocalPosition | None:
        return self.cache.last_position

    @property
    def last_attitude(self) -> Attitude | None:
        return self.cache.last_attitude

    @property
    def last_sys_status(self) -> SysStatus | None:
        return self.cache.last_sys_status

    @property
    def last_ekf_status(self) -> EkfStatus | None:
        return self.cache.last_ekf_status

    @property
    def autopilot_version(self) -> AutopilotVersion | None:
        return self.cache.autopilot_version

    @property
    def status_texts(self) -> collections.deque[StatusText]:
        return self.cache.status_texts

    @property
    def position_to_setpoint_s(self) -> collections.deque[tuple[float, float]]:
        """See :attr:`TelemetryCache.position_to_setpoint_s` (a benchmark figure)."""
        return self.cache.position_to_setpoint_s

    @property
    def heartbeat_requests(self) -> int:
        return self.commander.heartbeat_requests

    def heartbeat_age_s(self) -> float:
        """Seconds since the autopilot's last HEARTBEAT (inf if none yet)."""
        return self.cache.heartbeat_age_s(self._clock())

    def position_age_s(self) -> float:
        """Seconds since the last LOCAL_POSITION_NED (inf if none yet)."""
        return self.cache.position_age_s(self._clock())

    def counters(self) -> dict[str, int]:
        """Parser, signing and link counters (all monotonically increasing)."""
        return self.conn.counters(
            foreign_frames=self.rx.foreign_frames,
            tx_frames=self.conn.tx_frames,
            tx_dropped=self.conn.tx_dropped,
            reconnects=self.reconnects,
            heartbeat_requests=self.commander.heartbeat_requests,
            foreign_positions=self.cache.foreign_positions,
        )

    def rx_dropped(self) -> int:
        """Received frames dropped as bad (see :meth:`Connection.rx_dropped`)."""
        return self.conn.rx_dropped()

    # -- sending --------------------------------------------------------------------------

    def time_boot_ms(self) -> int:
        """Our milliseconds since the link was created (for setpoint time stamps)."""
        return self.sender.time_boot_ms()

    def send_heartbeat(self) -> bool:
        """Our HEARTBEAT as onboard controller; call at 1 Hz only while the loop is healthy."""
        return self.sender.send_heartbeat()

    def send_target(self, target: LocalNedTarget) -> bool:
        """Send a built SET_POSITION_TARGET_LOCAL_NED; non-blocking, False if not sent."""
        return self.sender.send_target(target)

    def send_accel_setpoint(
        self, a_north_mps2: float, a_east_mps2: float, a_up_mps2: float
    ) -> bool:
        """Acceleration-only target (type_mask 3135); see :class:`SetpointSender`."""
        return self.sender.send_accel_setpoint(a_north_mps2, a_east_mps2, a_up_mps2)

    def request_heartbeat(self) -> bool:
        """Ask for one HEARTBEAT now (REQUEST_MESSAGE 0); never waits for the ACK."""
        return self.commander.request_heartbeat()

    # -- commands, streams, parameters ----------------------------------------------------

    def command_long(
        self,
        spec: cmds.CommandSpec,
        timeout_s: float | None = None,
        retries: int | None = None,
        in_progress_timeout_s: float = 10.0,
    ) -> CommandAck:
        """Send COMMAND_LONG and wait for its COMMAND_ACK (see :class:`Commander`)."""
        return self.commander.command_long(spec, timeout_s, retries, in_progress_timeout_s)

    def arm(self, force: bool = False) -> CommandAck:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); ``force`` bypasses pre-arm checks."""
        return self.command_long(cmds.arm(force))

    def disarm(self, force: bool = False) -> CommandAck:
        return self.command_long(cmds.disarm(force))

    def takeoff(self, alt_m: float) -> CommandAck:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home [m; up-positive]."""
        return self.command_long(cmds.takeoff(alt_m))

    def request_capabilities(self, timeout_s: float = 2.0) -> AutopilotVersion | None:
        """AUTOPILOT_VERSION, or ``None`` (see :meth:`Commander.request_capabilities`)."""
        return self.commander.request_capabilities(timeout_s)

    def configure_streams(self, rates_hz: dict[int, float] | None = None) -> StreamSetup:
        """Ask for telemetry (see :meth:`StreamsAndParams.configure_streams`)."""
        return self.streams.configure_streams(rates_hz)

    def request_data_stream(self, stream_id: int, rate_hz: int) -> bool:
        """Legacy REQUEST_DATA_STREAM (no ACK exists; check the stream's age instead)."""
        return self.streams.request_data_stream(stream_id, rate_hz)

    def read_param(self, name: str, timeout_s: float = 1.0, attempts: int = 2) -> float | None:
        """One parameter by name; ``None`` when not answered within the attempts."""
        return self.streams.read_param(name, timeout_s, attempts)
