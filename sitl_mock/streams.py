"""Which messages a vehicle sends on each link, and when (ArduPilot's GCS_MAVLINK streams).

Data streams are off until asked: REQUEST_DATA_STREAM sets a stream group's rate on the link it
came on; MAV_CMD_SET_MESSAGE_INTERVAL sets one message (−1 off, 0 default = the group's
current rate, else off); HEARTBEAT is always 1 Hz unless its interval is set. The schedule
itself lives on each :class:`~sitl_mock.endpoint.Link` (``intervals_s``, ``stream_hz``,
``next_due_s``); :class:`Streams` is what changes and reads it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.vehicle import Result, Severity, Vehicle

if TYPE_CHECKING:
    from sitl_mock.endpoint import Link

MAX_STREAM_HZ = 50.0

# ArduCopter's stream groups (GCS_Mavlink.cpp STREAM_*_msgs), restricted to what we send
STREAMS: dict[int, tuple[int, ...]] = {
    apm.MAV_DATA_STREAM_RAW_SENSORS: (
        apm.MAVLINK_MSG_ID_RAW_IMU,
        apm.MAVLINK_MSG_ID_SCALED_PRESSURE,
    ),
    apm.MAV_DATA_STREAM_EXTENDED_STATUS: (
        apm.MAVLINK_MSG_ID_SYS_STATUS,
        apm.MAVLINK_MSG_ID_POWER_STATUS,
        apm.MAVLINK_MSG_ID_MEMINFO,
        apm.MAVLINK_MSG_ID_MISSION_CURRENT,
        apm.MAVLINK_MSG_ID_GPS_RAW_INT,
        apm.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
    ),
    apm.MAV_DATA_STREAM_POSITION: (
        apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    apm.MAV_DATA_STREAM_RC_CHANNELS: (
        apm.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        apm.MAVLINK_MSG_ID_RC_CHANNELS,
    ),
    apm.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    apm.MAV_DATA_STREAM_EXTRA1: (apm.MAVLINK_MSG_ID_ATTITUDE,),
    apm.MAV_DATA_STREAM_EXTRA2: (apm.MAVLINK_MSG_ID_VFR_HUD,),
    apm.MAV_DATA_STREAM_EXTRA3: (
        apm.MAVLINK_MSG_ID_SYSTEM_TIME,
        apm.MAVLINK_MSG_ID_WIND,
        apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        apm.MAVLINK_MSG_ID_VIBRATION,
        apm.MAVLINK_MSG_ID_BATTERY_STATUS,
        apm.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
}
STREAM_OF: dict[int, int] = {m: s for s, ms in STREAMS.items() for m in ms}
# messages that can be requested or scheduled but are in no stream group
EXTRA_MESSAGES = (
    apm.MAVLINK_MSG_ID_HEARTBEAT,
    apm.MAVLINK_MSG_ID_HOME_POSITION,
    apm.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    apm.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    apm.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
)
SENDABLE: frozenset[int] = frozenset(STREAM_OF) | frozenset(EXTRA_MESSAGES)

#: What building or packing a message raises for a value outside its wire range.
UNBUILDABLE = (struct.error, OverflowError, ValueError)


class Streams:
    """The per-link message schedule: set by REQUEST_DATA_STREAM and SET_MESSAGE_INTERVAL,
    read by GET_MESSAGE_INTERVAL, run by :meth:`tick`.

    Separate from the endpoint because it is the one part that decides *what* goes out *when*;
    the endpoint's ``send`` decides how (framing, signing, loss, latency). The SIM_HB_DROP_S
    fault lives here too: it drops due heartbeats, not bytes."""

    def __init__(
        self,
        vehicle: Vehicle,
        build: Callable[[int], Any],
        send: Callable[[Link, Any], None],
    ) -> None:
        self.vehicle = vehicle
        self._build = build
        self._send = send
        self.heartbeat_drop_until_s = -1.0

    def request_data_stream(self, link: Link, msg: Any) -> None:
        """REQUEST_DATA_STREAM: one group's (or, MAV_DATA_STREAM_ALL, every group's) rate on
        ``link``, capped at MAX_STREAM_HZ; start_stop 0 stops it."""
        hz = 0.0 if msg.start_stop == 0 else min(float(msg.req_message_rate), MAX_STREAM_HZ)
        ids = list(STREAMS) if msg.req_stream_id == apm.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
        for sid in ids:
            if sid not in STREAMS:
                continue
            link.stream_hz[sid] = hz
            for mid in STREAMS[sid]:
                link.set_interval(mid, 1.0 / hz if hz > 0 else None, self.vehicle.time_s)

    def cmd_set_message_interval(
        self, link: Link, p: tuple[float, ...], frame: int | None
    ) -> Result:
        """MAV_CMD_SET_MESSAGE_INTERVAL: message id in param 1, param 2 −1 off, 0 default,
        else the interval [µs], clamped to 1 ms .. 60 s."""
        msg_id_f, interval_us_f = p[0], p[1]
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us_f)):
            return Result.FAILED
        mid = int(msg_id_f)
        if mid not in SENDABLE:
            self.vehicle.send_text(Severity.INFO, f"No ap_message for mavlink id ({mid})")
            return Result.DENIED
        us = int(interval_us_f)
        interval_s: float | None
        if us == 0:
            if mid == apm.MAVLINK_MSG_ID_HEARTBEAT:
                interval_s = 1.0
            else:
                hz = link.stream_hz.get(STREAM_OF.get(mid, -1), 0.0)
                interval_s = 1.0 / hz if hz > 0 else None
        elif us < 0:
            interval_s = None
        else:
            interval_s = min(max(us, 1000), 60_000_000) / 1e6
        link.set_interval(mid, interval_s, self.vehicle.time_s)
        return Result.ACCEPTED

    def cmd_get_message_interval(
        self, link: Link, p: tuple[float, ...], frame: int | None
    ) -> Result:
        """MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL [µs] of message param 1, −1 for a
        message we could send but do not, 0 for one we never send (sent before the ACK)."""
        if not math.isfinite(p[0]):
            return Result.FAILED
        mid = int(p[0])
        iv = link.intervals_s.get(mid)
        us = int(iv * 1e6) if iv else (-1 if mid in SENDABLE else 0)
        self._send(link, apm.MAVLink_message_interval_message(mid & 0xFFFF, us))
        return Result.ACCEPTED

    def tick(self, links: list[Link]) -> None:
        """Send every scheduled message that is due on each of ``links``."""
        v = self.vehicle
        hb_drop = v.params.get("SIM_HB_DROP_S")
        now = v.time_s
        if hb_drop > 0.0:
            self.heartbeat_drop_until_s = now + hb_drop
            v.params.set("SIM_HB_DROP_S", 0.0)  # a one-shot trigger, like a button
        for link in list(links):
            for msg_id, due in list(link.next_due_s.items()):
                if now + 1e-9 < due:
                    continue
                interval = link.intervals_s[msg_id]
                nxt = due + interval
                link.next_due_s[msg_id] = nxt if nxt > now else now + interval
                if msg_id == apm.MAVLINK_MSG_ID_HEARTBEAT and now < self.heartbeat_drop_until_s:
                    link.lose()
                    continue
                try:
                    m = self._build(msg_id)
                    if m is not None:
                        self._send(link, m)
                except UNBUILDABLE:
                    # drop and count: one message must not stop the loop serving every vehicle
                    link.stats.tx_unbuildable += 1
