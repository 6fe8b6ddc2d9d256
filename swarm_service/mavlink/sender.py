"""What the agent streams: setpoints and its own HEARTBEAT, never waiting, never raising on a
dropped link (the return value says whether the frame was queued)."""

from __future__ import annotations

from swarm_service.mavlink.cache import MAV_AUTOPILOT_INVALID, TelemetryCache
from swarm_service.mavlink.connection import Clock, Connection
from swarm_service.mavlink.setpoints import AccelLimits, LocalNedTarget, accel_target

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_STATE_ACTIVE = 4


class SetpointSender:
    """SET_POSITION_TARGET_LOCAL_NED and HEARTBEAT to ``(sysid, target_component)``.

    ``time_boot_ms`` of every setpoint counts from the sender's creation on ``clock``.
    """

    def __init__(self, conn: Connection, cache: TelemetryCache, *, sysid: int,
                 target_component: int, clock: Clock, accel_limits: AccelLimits) -> None:
        self.conn = conn
        self.cache = cache
        self.sysid = sysid
        self.target_component = target_component
        self.accel_limits = accel_limits
        self._clock = clock
        self._t0 = clock()

    def time_boot_ms(self) -> int:
        """Our milliseconds since the link was created (for setpoint time stamps)."""
        return max(0, int((self._clock() - self._t0) * 1000.0))

    def send_heartbeat(self) -> bool:
        """Our HEARTBEAT as onboard controller; call at 1 Hz only while the loop is healthy."""
        self.conn.check_open()
        return self.conn.send(
            self.conn.enc.heartbeat_encode(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
            )
        )

    def send_target(self, target: LocalNedTarget) -> bool:
        """Send a built SET_POSITION_TARGET_LOCAL_NED; non-blocking, False if not sent."""
        self.conn.check_open()
        ok = self.conn.send(self.conn.enc.set_position_target_local_ned_encode(*target))
        if ok:
            self.cache.setpoint_sent(self._clock())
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
