"""What is known about the vehicle: the newest telemetry of each kind and how old it is.

:class:`TelemetryCache` is pure: it is fed decoded telemetry with the clock value it arrived
at, and answers ages for a clock value; it never reads a socket or a clock itself.
"""

from __future__ import annotations

import collections
import math

from swarm_service.mavlink.telemetry import (
    Attitude,
    AutopilotVersion,
    EkfStatus,
    Heartbeat,
    LocalPosition,
    StatusText,
    SysStatus,
    Telemetry,
)

MAV_AUTOPILOT_INVALID = 8
"""HEARTBEAT ``autopilot`` of components that are not autopilots (GCS, companions)."""


class TelemetryCache:
    """The newest HEARTBEAT, position, attitude, status … of component ``autopilot_component``."""

    def __init__(self, autopilot_component: int) -> None:
        self.autopilot_component = autopilot_component
        self.last_heartbeat: Heartbeat | None = None
        self.last_position: LocalPosition | None = None
        self.last_attitude: Attitude | None = None
        self.last_sys_status: SysStatus | None = None
        self.last_ekf_status: EkfStatus | None = None
        self.autopilot_version: AutopilotVersion | None = None
        self.status_texts: collections.deque[StatusText] = collections.deque(maxlen=50)
        self.foreign_positions = 0
        self.heartbeat_t: float = -math.inf
        self.position_t: float = -math.inf
        self._position_unused = False
        self.position_to_setpoint_s: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=4096)
        """(send instant, seconds from the newest LOCAL_POSITION_NED being read to the first
        setpoint sent after it), recent pairs; a benchmark figure, never used for control."""

    def is_autopilot(self, hb: Heartbeat) -> bool:
        """True for a HEARTBEAT of the autopilot itself (not a GCS or companion)."""
        return hb.compid == self.autopilot_component and hb.autopilot != MAV_AUTOPILOT_INVALID

    def absorb(self, t: Telemetry, now: float) -> None:
        """Keep ``t`` (arrived at clock value ``now``) if it is newer news of its kind."""
        if isinstance(t, Heartbeat):
            if self.is_autopilot(t):
                self.last_heartbeat = t
                self.heartbeat_t = now
        elif isinstance(t, LocalPosition):
            if t.compid != self.autopilot_component:
                # a gimbal, camera or companion on the vehicle's sysid: not the EKF's estimate
                self.foreign_positions += 1
                return
            self.last_position = t
            self.position_t = now
            self._position_unused = True
        elif isinstance(t, StatusText):
            self.status_texts.append(t)
        else:
            self._absorb_status(t)

    def _absorb_status(self, t: Telemetry) -> None:
        if isinstance(t, Attitude):
            self.last_attitude = t
        elif isinstance(t, SysStatus):
            self.last_sys_status = t
        elif isinstance(t, EkfStatus):
            self.last_ekf_status = t
        elif isinstance(t, AutopilotVersion):
            self.autopilot_version = t

    def forget_link(self) -> None:
        """After the link dropped: no HEARTBEAT is current, no age is fresh."""
        self.last_heartbeat = None
        self.heartbeat_t = -math.inf
        self.position_t = -math.inf

    def heartbeat_age_s(self, now: float) -> float:
        """Seconds since the autopilot's last HEARTBEAT (inf if none yet)."""
        return now - self.heartbeat_t

    def position_age_s(self, now: float) -> float:
        """Seconds since the last LOCAL_POSITION_NED (inf if none yet)."""
        return now - self.position_t

    def setpoint_sent(self, now: float) -> None:
        """A setpoint left at ``now``: the first after a new position is a latency sample."""
        if self._position_unused:
            self._position_unused = False
            self.position_to_setpoint_s.append((now, now - self.position_t))
