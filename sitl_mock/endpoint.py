"""MAVLink endpoint of one simulated vehicle: parsing, dispatch, streams, faults, replies.

Transport-agnostic: a ``Link`` gets bytes in through ``Link.receive`` and hands bytes out through
the ``write`` callable it was built with; the server owns the sockets. All times are the
vehicle's simulated seconds.

Wire behaviour follows ArduPilot's GCS_MAVLINK:

* each link starts sending MAVLink 1 and switches to MAVLink 2 once it receives a MAVLink 2
  frame (unsigned links; messages with ids > 255 cannot be sent in MAVLink 1 and are skipped);
* data streams are off until asked: REQUEST_DATA_STREAM sets a stream group's rate on the
  link it came on; MAV_CMD_SET_MESSAGE_INTERVAL sets one message (−1 off, 0 default = the
  group's current rate, else off); HEARTBEAT is always 1 Hz unless its interval is set;
* messages addressed to another system (target_system not 0 or ours) or to a component other
  than 0 or 1 are not acted on;
* every COMMAND_LONG/COMMAND_INT gets one COMMAND_ACK; SET_MODE is acked with command id 11;
* with signing (:mod:`sitl_mock.signing`) only correctly signed frames are acted on, every
  frame sent is MAVLink 2 and signed; SETUP_SIGNING is counted and never acted on.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v10 import ardupilotmega as apm1
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock import messages
from sitl_mock.param_protocol import ParamProtocol
from sitl_mock.signing import VehicleSigning
from sitl_mock.streams import SENDABLE, STREAMS, Streams
from sitl_mock.vehicle import Frame, Result, TargetOutcome, Vehicle

COMPONENT_ID = 1
MAX_OUT_QUEUE = 4096
MSG_ID_SET_MODE = 11

_V1_BASE_LEN: dict[int, int] = {i: c.unpacker.size for i, c in apm1.mavlink_map.items()}


@dataclass
class LinkStats:
    rx_bytes: int = 0
    rx_msgs: int = 0
    rx_bad: int = 0
    rx_unknown: int = 0
    rx_lost: int = 0
    rx_dropped: int = 0
    tx_msgs: int = 0
    tx_lost: int = 0
    tx_dropped: int = 0
    tx_skipped_v1: int = 0
    tx_unbuildable: int = 0
    """Telemetry not sent because a value was out of its wire range (NaN, or an int beyond
    the field's width), e.g. after absurd SIM_* parameters drove the physics there."""
    parser_resets: int = 0
    handler_errors: int = 0
    rx_rejected_signing: int = 0
    rx_setup_signing: int = 0


def pack_message(msg: Any, mav: Any, v2: bool) -> bytes | None:
    """Frame ``msg`` in MAVLink 2, or in MAVLink 1 with the extension fields cut (None if the
    id does not fit MAVLink 1)."""
    if v2:
        return bytes(msg.pack(mav))
    msg_id = msg.get_msgId()  # not ``msg.id``: RAW_IMU and BATTERY_STATUS have a field "id"
    base = _V1_BASE_LEN.get(msg_id)
    if base is None or msg_id > 255:
        return None
    full = msg.pack(mav, force_mavlink1=True)
    payload = bytes(full[6 : 6 + full[1]])[:base]
    header = struct.pack(
        "<BBBBBB", 0xFE, len(payload), mav.seq, mav.srcSystem, mav.srcComponent, msg_id
    )
    crc = apm.x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", msg.crc_extra))
    return header + payload + struct.pack("<H", crc.crc)


CommandHandler = Callable[["Link", tuple[float, ...], "int | None"], Result]
"""A MAV_CMD: the link it came on, params 1..7, the COMMAND_INT frame (None: COMMAND_LONG)."""

class Link:
    """One MAVLink peer of a vehicle (a TCP client or the UDP output)."""

    def __init__(
        self, name: str, write: Callable[[bytes], None], sysid: int, link_id: int = 0
    ) -> None:
        self.name = name
        self.link_id = link_id
        """Signing link id of what we send (ArduPilot uses the channel number)."""
        self._write = write
        self.mav = apm.MAVLink(None, srcSystem=sysid, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.v2 = False
        self.intervals_s: dict[int, float] = {apm.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
        self.stream_hz: dict[int, float] = {}
        self.next_due_s: dict[int, float] = {apm.MAVLINK_MSG_ID_HEARTBEAT: 0.0}
        self.outq: deque[tuple[float, bytes]] = deque()
        self.last_release_s = 0.0
        self.stats = LinkStats()
        self.closed = False

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        if interval_s is None or interval_s <= 0.0:
            self.intervals_s.pop(msg_id, None)
            self.next_due_s.pop(msg_id, None)
        else:
            self.intervals_s[msg_id] = interval_s
            self.next_due_s[msg_id] = now_s

    def lose(self) -> None:
        """Count one outgoing message as lost; the peer sees a sequence gap, as on a real
        link."""
        self.stats.tx_lost += 1
        self.mav.seq = (self.mav.seq + 1) % 256

    def reset_parser(self) -> None:
        sysid = self.mav.srcSystem
        seq = self.mav.seq
        self.mav = apm.MAVLink(None, srcSystem=sysid, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.mav.seq = seq
        self.stats.parser_resets += 1


class VehicleEndpoint:
    """Everything a MAVLink client can see of one vehicle."""

    def __init__(
        self,
        vehicle: Vehicle,
        instance: int,
        seed: int,
        udp_out: bool = False,
        signing: VehicleSigning | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.signing = signing
        self.setup_signing_ignored = 0
        """SETUP_SIGNING frames received (never acted on, never logged, never forwarded)."""
        self.instance = instance
        self.links: list[Link] = []
        self.boot_sysid = vehicle.sysid
        """MAV_SYSID as read at boot; like ArduPilot, a change takes effect on restart."""
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, instance, 7]))
        self.link_drop_until_s = -1.0
        self._deferred: list[Any] = []
        self.boot_unix_us = 0
        self.param_protocol = ParamProtocol(vehicle.params)
        self.streams = Streams(vehicle, self.build, self.send)
        self.dispatch: dict[str, Callable[[Link, Any], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PARAM_REQUEST_LIST": self._on_param,
            "PARAM_REQUEST_READ": self._on_param,
            "PARAM_SET": self._on_param,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global_int,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "TIMESYNC": self._on_timesync,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "RC_CHANNELS_OVERRIDE": self._on_rc_override,
            "AUTOPILOT_VERSION_REQUEST": self._on_autopilot_version_request,
            "SYSTEM_TIME": self._ignore,
        }
        self.commands: dict[int, CommandHandler] = {
            apm.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            apm.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            apm.MAV_CMD_NAV_LAND: self._cmd_land,
            apm.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            apm.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            apm.MAV_CMD_SET_MESSAGE_INTERVAL: self.streams.cmd_set_message_interval,
            apm.MAV_CMD_GET_MESSAGE_INTERVAL: self.streams.cmd_get_message_interval,
            apm.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            apm.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_autopilot_capabilities,
            apm.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
        }
        """MAV_CMD → handler (COMMAND_LONG and COMMAND_INT alike); any other is UNSUPPORTED
        (MAV_CMD_REQUEST_PROTOCOL_VERSION too: ArduPilot does not implement it)."""

    # ------------------------------------------------------------------ links
    @property
    def sysid(self) -> int:
        return self.boot_sysid

    @property
    def now_s(self) -> float:
        return self.vehicle.time_s

    def add_link(self, name: str, write: Callable[[bytes], None], link_id: int = 0) -> Link:
        link = Link(name, write, self.sysid, link_id)
        if self.signing is not None:
            link.v2 = True  # a signed link speaks MAVLink 2 from the first frame
        self.links.append(link)
        return link

    def remove_link(self, link: Link) -> None:
        link.closed = True
        if link in self.links:
            self.links.remove(link)

    @property
    def link_dropped(self) -> bool:
        return self.now_s < self.link_drop_until_s

    def _lost(self) -> bool:
        pct = self.vehicle.params.get("SIM_LOSS_PCT")
        return pct > 0.0 and self.rng.random() * 100.0 < pct

    # ------------------------------------------------------------------ receive
    def receive(self, link: Link, data: bytes) -> None:
        """Feed raw bytes from a peer. Never raises for any byte content."""
        link.stats.rx_bytes += len(data)
        if self.link_dropped:
            link.stats.rx_dropped += len(data)
            return
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on garbage; count and resync
            link.stats.rx_bad += 1
            link.reset_parser()
            return
        for msg in msgs:
            self._handle(link, msg)

    def _handle(self, link: Link, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            link.stats.rx_bad += 1
            return
        if mtype.startswith("UNKNOWN"):
            link.stats.rx_unknown += 1
            return
        if mtype == "SETUP_SIGNING":
            # Accepted only over a secure channel (MAVLink spec) and we have none: counted,
            # never acted on, never forwarded; its key bytes go nowhere.
            link.stats.rx_setup_signing += 1
            self.setup_signing_ignored += 1
            return
        if self._lost():
            link.stats.rx_lost += 1
            return
        if self.signing is not None and not self.signing.check(bytes(msg.get_msgbuf())):
            link.stats.rx_rejected_signing += 1
            return
        link.stats.rx_msgs += 1
        if not link.v2 and msg.get_msgbuf()[0] == apm.PROTOCOL_MARKER_V2:
            link.v2 = True
        handler = self.dispatch.get(mtype)
        if handler is None:
            return
        try:
            handler(link, msg)
        except Exception:
            # a decoded message our handler cannot use (e.g. int() of inf in a random payload):
            # drop it and count it, so that no peer can stop the loop that serves every vehicle
            link.stats.handler_errors += 1

    def _for_us(self, msg: Any, component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.sysid):
            return False
        if component:
            tc = getattr(msg, "target_component", 0)
            if tc not in (0, COMPONENT_ID):
                return False
        return True

    def _ignore(self, link: Link, msg: Any) -> None:
        return None

    # ------------------------------------------------------------------ send
    def send(self, link: Link, msg: Any) -> None:
        if link.closed:
            return
        if self.link_dropped:
            link.stats.tx_dropped += 1
            return
        if self._lost():
            link.lose()
            return
        buf = pack_message(msg, link.mav, link.v2)
        if buf is None:
            link.stats.tx_skipped_v1 += 1
            return
        if self.signing is not None:
            buf = self.signing.sign(buf, msg.crc_extra, link.link_id)
        link.mav.seq = (link.mav.seq + 1) % 256
        link.stats.tx_msgs += 1
        p = self.vehicle.params
        lat_s = max(p.get("SIM_LAT_MS"), 0.0) / 1000.0
        jit_s = max(p.get("SIM_JIT_MS"), 0.0) / 1000.0
        if lat_s <= 0.0 and jit_s <= 0.0 and not link.outq:
            link._write(buf)
            return
        release = self.now_s + lat_s + (self.rng.random() * jit_s if jit_s > 0 else 0.0)
        release = max(release, link.last_release_s)  # a stream keeps its order
        link.last_release_s = release
        if len(link.outq) >= MAX_OUT_QUEUE:
            link.stats.tx_dropped += 1
            return
        link.outq.append((release, buf))

    def broadcast(self, msg: Any) -> None:
        for link in list(self.links):
            self.send(link, msg)

    def flush_delayed(self) -> None:
        now = self.now_s
        for link in self.links:
            q = link.outq
            while q and q[0][0] <= now:
                link._write(q.popleft()[1])

    def ack(self, link: Link, msg: Any, command: int, result: int) -> None:
        self.send(
            link,
            apm.MAVLink_command_ack_message(
                command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    def text(self, severity: int, text: str) -> None:
        self.broadcast(apm.MAVLink_statustext_message(int(severity), text.encode()[:50]))

    # ------------------------------------------------------------------ periodic
    def tick(self) -> None:
        """Send what is due: STATUSTEXTs, scheduled messages, delayed bytes."""
        v = self.vehicle
        while v.outbox:
            sev, txt = v.outbox.popleft()
            self.text(sev, txt)
        p = v.params
        drop = p.get("SIM_LINK_DROP_S")
        if drop > 0.0:
            self.link_drop_until_s = self.now_s + drop
            p.set("SIM_LINK_DROP_S", 0.0)  # a one-shot trigger, like a button
        self.streams.tick(self.links)
        self.flush_delayed()

    # ------------------------------------------------------------------ builders
    def build(self, msg_id: int) -> Any:
        """The message ``msg_id`` as this vehicle would send it now (see :mod:`messages`)."""
        return messages.build(self.vehicle, msg_id, self.boot_unix_us, self.instance)

    def autopilot_version(self) -> Any:
        return messages.autopilot_version(self.instance)

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, link: Link, msg: Any) -> None:
        self.vehicle.gcs_heartbeat(msg.get_srcSystem())

    def _on_autopilot_version_request(self, link: Link, msg: Any) -> None:
        if self._for_us(msg):
            self.send(link, self.autopilot_version())

    def _on_set_mode(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg, component=False):
            return
        result = self._set_mode_common(msg.base_mode, msg.custom_mode)
        self.ack(link, msg, MSG_ID_SET_MODE, result)

    def _set_mode_common(self, base_mode: float, custom_mode: float) -> Result:
        if int(base_mode) & apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self.vehicle.set_mode(int(custom_mode))
        return Result.FAILED

    def _on_request_data_stream(self, link: Link, msg: Any) -> None:
        if self._for_us(msg):
            self.streams.request_data_stream(link, msg)

    def _on_timesync(self, link: Link, msg: Any) -> None:
        if msg.tc1 != 0:
            return
        now_ns = int(self.now_s * 1e9)
        self.send(link, apm.MAVLink_timesync_message(max(now_ns, 1), msg.ts1))

    def _on_mission_request_list(self, link: Link, msg: Any) -> None:
        if self._for_us(msg):
            self.send(
                link,
                apm.MAVLink_mission_count_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                ),
            )

    def _on_rc_override(self, link: Link, msg: Any) -> None:
        if self._for_us(msg) and msg.chan3_raw != 65535:
            self.vehicle.rc_override(int(msg.chan3_raw))

    def _on_param(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        reply = self.param_protocol.handle(msg)
        for m in reply.to_all:
            self.broadcast(m)
        for m in reply.to_link:
            self.send(link, m)

    # --- commands
    def _on_command_long(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        result = self.command(link, msg.command, params, None)
        self.ack(link, msg, msg.command, result)
        self._send_deferred(link)

    def _on_command_int(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        result = self.command(link, msg.command, params, msg.frame)
        self.ack(link, msg, msg.command, result)
        self._send_deferred(link)

    def _send_deferred(self, link: Link) -> None:
        while self._deferred:
            self.send(link, self._deferred.pop(0))

    def command(self, link: Link, cmd: int, p: tuple[float, ...], frame: int | None) -> Result:
        """Run a MAV_CMD (one row of :attr:`commands`); ``frame`` is None for COMMAND_LONG.

        Requested messages go out after the COMMAND_ACK (ArduPilot queues them with
        ``send_message`` and sends the ACK first); MESSAGE_INTERVAL goes out before it.
        """
        handler = self.commands.get(cmd)
        if handler is None:
            return Result.UNSUPPORTED
        return handler(link, p, frame)

    def _cmd_arm_disarm(self, link: Link, p: tuple[float, ...], frame: int | None) -> Result:
        return self.vehicle.command_arm_disarm(p[0], p[1])

    def _cmd_takeoff(self, link: Link, p: tuple[float, ...], frame: int | None) -> Result:
        """Altitude in param 7; COMMAND_INT frames other than relative-alt are DENIED."""
        if frame is not None and frame not in (
            Frame.GLOBAL_RELATIVE_ALT,
            Frame.GLOBAL_RELATIVE_ALT_INT,
        ):
            return Result.DENIED
        return self.vehicle.takeoff(p[6])

    def _cmd_land(self, link: Link, p: tuple[float, ...], frame: int | None) -> Result:
        return self.vehicle.land()

    def _cmd_rtl(self, link: Link, p: tuple[float, ...], frame: int | None) -> Result:
        return self.vehicle.rtl()

    def _cmd_set_mode(self, link: Link, p: tuple[float, ...], frame: int | None) -> Result:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return Result.FAILED
        return self._set_mode_common(p[0], p[1])

    def _cmd_request_message(self, link: Link, p: tuple[float, ...], frame: int | None) -> Result:
        if not math.isfinite(p[0]) or int(p[0]) not in SENDABLE:
            return Result.FAILED
        m = self.build(int(p[0]))
        if m is None:
            return Result.FAILED
        self._deferred.append(m)
        return Result.ACCEPTED

    def _cmd_request_autopilot_capabilities(
        self, link: Link, p: tuple[float, ...], frame: int | None
    ) -> Result:
        if p[0] == 1.0:
            self._deferred.append(self.autopilot_version())
        return Result.ACCEPTED

    def _cmd_get_home_position(
        self, link: Link, p: tuple[float, ...], frame: int | None
    ) -> Result:
        self._deferred.append(self.build(apm.MAVLINK_MSG_ID_HOME_POSITION))
        return Result.ACCEPTED

    # --- GUIDED targets
    def _on_set_position_target_local_ned(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        self.vehicle.set_position_target(
            msg.coordinate_frame,
            msg.type_mask,
            (msg.x, msg.y, msg.z),
            (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz),
            msg.yaw,
            msg.yaw_rate,
        )

    def _on_set_position_target_global_int(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        self.vehicle.set_position_target_global(
            msg.coordinate_frame,
            msg.type_mask,
            msg.lat_int,
            msg.lon_int,
            msg.alt,
            (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz),
            msg.yaw,
            msg.yaw_rate,
        )

    def _on_set_attitude_target(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        q = (msg.q[0], msg.q[1], msg.q[2], msg.q[3])
        self.vehicle.set_attitude_target(msg.type_mask, q, msg.body_yaw_rate, msg.thrust)

    def outcome_counts(self) -> dict[str, int]:
        c = self.vehicle.counters
        return {k: int(getattr(c, k)) for k in vars(c)}


__all__ = [
    "SENDABLE",
    "STREAMS",
    "Link",
    "LinkStats",
    "TargetOutcome",
    "VehicleEndpoint",
    "pack_message",
]
