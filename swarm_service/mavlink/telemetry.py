"""Typed telemetry decoded from pymavlink messages.

SI units and up-positive vertical axes, with the unit in each field name.  ``decode(msg)``
dispatches on the numeric message id (never on type-name strings) and returns one of the
frozen dataclasses below, ``None`` for message ids we do not decode, and raises
:class:`TelemetryRejected` (naming message and field) when a float is NaN or infinite, or
:class:`TelemetryImplausible` for a LOCAL_POSITION_NED no vehicle can report; the link counts
those as dropped.  Every value carries the sender's ``sysid``/``compid`` so a caller can
tell the autopilot from other systems on the same link.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from swarm_service.mavlink.errors import TelemetryImplausible, TelemetryRejected

# Message ids (MAVLink common.xml / ardupilotmega.xml).  Spelled out so dispatch does not
# depend on the dialect module; a test checks them against pymavlink.
MSG_ID_HEARTBEAT = 0
MSG_ID_SYS_STATUS = 1
MSG_ID_PARAM_VALUE = 22
MSG_ID_ATTITUDE = 30
MSG_ID_LOCAL_POSITION_NED = 32
MSG_ID_COMMAND_ACK = 77
MSG_ID_AUTOPILOT_VERSION = 148
MSG_ID_EKF_STATUS_REPORT = 193
MSG_ID_STATUSTEXT = 253

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

#: MAV_PROTOCOL_CAPABILITY bits (common.xml).
CAPABILITY_BITS: dict[int, str] = {
    1 << 0: "MISSION_FLOAT",
    1 << 1: "PARAM_FLOAT",
    1 << 2: "MISSION_INT",
    1 << 3: "COMMAND_INT",
    1 << 4: "PARAM_ENCODE_BYTEWISE",
    1 << 5: "FTP",
    1 << 6: "SET_ATTITUDE_TARGET",
    1 << 7: "SET_POSITION_TARGET_LOCAL_NED",
    1 << 8: "SET_POSITION_TARGET_GLOBAL_INT",
    1 << 9: "TERRAIN",
    1 << 11: "FLIGHT_TERMINATION",
    1 << 12: "COMPASS_CALIBRATION",
    1 << 13: "MAVLINK2",
    1 << 14: "MISSION_FENCE",
    1 << 15: "MISSION_RALLY",
    1 << 17: "PARAM_ENCODE_C_CAST",
    1 << 18: "COMPONENT_IMPLEMENTS_GIMBAL_MANAGER",
    1 << 19: "COMPONENT_ACCEPTS_GCS_CONTROL",
    1 << 20: "GRIPPER",
}

# EKF_STATUS_FLAGS (ardupilotmega.xml).
EKF_ATTITUDE = 1 << 0
EKF_VELOCITY_HORIZ = 1 << 1
EKF_VELOCITY_VERT = 1 << 2
EKF_POS_HORIZ_REL = 1 << 3
EKF_POS_HORIZ_ABS = 1 << 4
EKF_POS_VERT_ABS = 1 << 5
EKF_POS_VERT_AGL = 1 << 6
EKF_CONST_POS_MODE = 1 << 7
EKF_PRED_POS_HORIZ_REL = 1 << 8
EKF_PRED_POS_HORIZ_ABS = 1 << 9
EKF_UNINITIALIZED = 1 << 10
EKF_GPS_GLITCHING = 1 << 15


def capability_names(capabilities: int) -> frozenset[str]:
    """Names of the MAV_PROTOCOL_CAPABILITY bits set in ``capabilities``."""
    return frozenset(name for bit, name in CAPABILITY_BITS.items() if capabilities & bit)


@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT of one component."""

    sysid: int
    compid: int
    vehicle_type: int
    """MAV_TYPE."""
    autopilot: int
    """MAV_AUTOPILOT (3 = ArduPilot, 12 = PX4, 8 = INVALID for non-autopilots)."""
    base_mode: int
    custom_mode: int
    system_status: int
    """MAV_STATE."""

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode_name(self) -> str:
        """Flight mode named by the heartbeat's own flight stack (its autopilot profile),
        else ``"CUSTOM_<n>"``."""
        # imported here: the profiles are built on this module's types
        from swarm_service.mavlink.profiles import mode_name

        return mode_name(self)


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED converted to north/east/up.  Origin: the EKF origin (not home)."""

    sysid: int
    compid: int
    time_boot_s: float
    north_m: float
    east_m: float
    altitude_m: float
    """Height above the EKF origin [m; up-positive] (= -z)."""
    v_north_mps: float
    v_east_mps: float
    climb_rate_mps: float
    """Vertical speed [m/s; up-positive] (= -vz)."""


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE: Euler angles [rad] and body rates [rad/s] (FRD body, NED world)."""

    sysid: int
    compid: int
    time_boot_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_radps: float
    pitch_rate_radps: float
    yaw_rate_radps: float


@dataclass(frozen=True)
class SysStatus:
    """SYS_STATUS; values the autopilot marks unknown are ``None``."""

    sysid: int
    compid: int
    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    load_fraction: float
    """Main-loop load, 0..1 (wire: d%)."""
    battery_voltage_v: float | None
    battery_current_a: float | None
    battery_remaining_pct: int | None
    drop_rate_comm_fraction: float
    errors_comm: int


@dataclass(frozen=True)
class CommandAck:
    """COMMAND_ACK."""

    sysid: int
    compid: int
    command: int
    """MAV_CMD being acknowledged."""
    result: int
    """MAV_RESULT."""
    progress: int
    """0..100 with IN_PROGRESS, 255 when unknown; ArduPilot puts extra info here."""
    result_param2: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class AutopilotVersion:
    """AUTOPILOT_VERSION with the capability bits decoded."""

    sysid: int
    compid: int
    capabilities: int
    capability_names: frozenset[str]
    flight_sw_version: int
    board_version: int
    vendor_id: int
    product_id: int
    uid: int

    @property
    def supports_mavlink2(self) -> bool:
        return "MAVLINK2" in self.capability_names

    @property
    def supports_local_ned_targets(self) -> bool:
        return "SET_POSITION_TARGET_LOCAL_NED" in self.capability_names

    @property
    def supports_command_int(self) -> bool:
        return "COMMAND_INT" in self.capability_names

    @property
    def flight_sw_version_text(self) -> str:
        """``major.minor.patch`` (ArduPilot and PX4 pack it in the top three bytes)."""
        v = self.flight_sw_version
        return f"{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT: ``severity`` is MAV_SEVERITY (0 emergency .. 7 debug)."""

    sysid: int
    compid: int
    severity: int
    text: str


@dataclass(frozen=True)
class ParamValue:
    """PARAM_VALUE."""

    sysid: int
    compid: int
    name: str
    value: float
    param_type: int
    index: int
    count: int


@dataclass(frozen=True)
class EkfStatus:
    """EKF_STATUS_REPORT (ArduPilot): flag bits and normalised variances (< 1 is healthy)."""

    sysid: int
    compid: int
    flags: int
    velocity_variance: float
    pos_horiz_variance: float
    pos_vert_variance: float
    compass_variance: float
    terrain_alt_variance: float

    @property
    def attitude_ok(self) -> bool:
        return bool(self.flags & EKF_ATTITUDE)

    @property
    def horiz_pos_abs_ok(self) -> bool:
        return bool(self.flags & EKF_POS_HORIZ_ABS) and not self.flags & EKF_CONST_POS_MODE

    @property
    def vert_pos_ok(self) -> bool:
        return bool(self.flags & EKF_POS_VERT_ABS)

    @property
    def initialised(self) -> bool:
        return not self.flags & EKF_UNINITIALIZED


Telemetry = (
    Heartbeat
    | LocalPosition
    | Attitude
    | SysStatus
    | CommandAck
    | AutopilotVersion
    | StatusText
    | ParamValue
    | EkfStatus
)


class MavMessage(Protocol):
    """The part of a pymavlink ``MAVLink_message`` that :func:`decode` uses."""

    def get_msgId(self) -> int: ...
    def get_srcSystem(self) -> int: ...
    def get_srcComponent(self) -> int: ...


def decode(msg: MavMessage) -> Telemetry | None:
    """Typed telemetry for ``msg``; ``None`` when its id is not one we decode.

    Raises :class:`TelemetryRejected` if any float field is NaN or infinite, or a field is
    missing or of the wrong type (a frame with a valid CRC but a payload we cannot trust).
    """
    decoder = _DECODERS.get(msg.get_msgId())
    if decoder is None:
        return None
    try:
        return decoder(msg, msg.get_srcSystem(), msg.get_srcComponent())
    except (AttributeError, TypeError, ValueError) as exc:
        if isinstance(exc, TelemetryRejected):
            raise
        raise TelemetryRejected(
            f"message id {msg.get_msgId()}: undecodable payload: {exc}"
        ) from exc


def _f(msg: object, name: str, field: str, scale: float = 1.0) -> float:
    value = float(getattr(msg, field))
    if not math.isfinite(value):
        raise TelemetryRejected(f"{name}.{field} is not finite ({value!r})")
    return value * scale


def _i(msg: object, field: str) -> int:
    value = getattr(msg, field)
    if not isinstance(value, int):
        raise TypeError(f"{field} is {type(value).__name__}, expected int")
    return value


def _s(msg: object, field: str) -> str:
    value = getattr(msg, field)
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    if not isinstance(value, str):
        raise TypeError(f"{field} is {type(value).__name__}, expected str")
    return value.split("\x00", 1)[0]


def _heartbeat(m: MavMessage, sysid: int, compid: int) -> Heartbeat:
    return Heartbeat(
        sysid=sysid,
        compid=compid,
        vehicle_type=_i(m, "type"),
        autopilot=_i(m, "autopilot"),
        base_mode=_i(m, "base_mode"),
        custom_mode=_i(m, "custom_mode"),
        system_status=_i(m, "system_status"),
    )


MAX_LOCAL_POSITION_M = 1.0e5
"""|x|, |y|, |z| of LOCAL_POSITION_NED beyond this (100 km from the EKF origin) is dropped."""
MAX_LOCAL_SPEED_MPS = 300.0
"""|vx|, |vy|, |vz| beyond this is dropped (finite float32 junk reaches 3e38)."""


_LOCAL_FIELDS = ("x", "y", "z", "vx", "vy", "vz")
_LOCAL_BOUNDS = (MAX_LOCAL_POSITION_M,) * 3 + (MAX_LOCAL_SPEED_MPS,) * 3


def _local_position(m: MavMessage, sysid: int, compid: int) -> LocalPosition:
    n = "LOCAL_POSITION_NED"
    x, y, z, vx, vy, vz = values = [_f(m, n, f) for f in _LOCAL_FIELDS]
    for f, v, bound in zip(_LOCAL_FIELDS, values, _LOCAL_BOUNDS, strict=True):
        if abs(v) > bound:  # after every field was checked finite: one reason per frame
            raise TelemetryImplausible(f"{n}.{f} = {v:.6g} is beyond ±{bound:g}")
    return LocalPosition(
        sysid=sysid,
        compid=compid,
        time_boot_s=_i(m, "time_boot_ms") / 1000.0,
        north_m=x,
        east_m=y,
        altitude_m=-z,
        v_north_mps=vx,
        v_east_mps=vy,
        climb_rate_mps=-vz,
    )


def _attitude(m: MavMessage, sysid: int, compid: int) -> Attitude:
    n = "ATTITUDE"
    return Attitude(
        sysid=sysid,
        compid=compid,
        time_boot_s=_i(m, "time_boot_ms") / 1000.0,
        roll_rad=_f(m, n, "roll"),
        pitch_rad=_f(m, n, "pitch"),
        yaw_rad=_f(m, n, "yaw"),
        roll_rate_radps=_f(m, n, "rollspeed"),
        pitch_rate_radps=_f(m, n, "pitchspeed"),
        yaw_rate_radps=_f(m, n, "yawspeed"),
    )


def _sys_status(m: MavMessage, sysid: int, compid: int) -> SysStatus:
    voltage_mv = _i(m, "voltage_battery")
    current_ca = _i(m, "current_battery")
    remaining = _i(m, "battery_remaining")
    return SysStatus(
        sysid=sysid,
        compid=compid,
        sensors_present=_i(m, "onboard_control_sensors_present"),
        sensors_enabled=_i(m, "onboard_control_sensors_enabled"),
        sensors_health=_i(m, "onboard_control_sensors_health"),
        load_fraction=_i(m, "load") / 1000.0,
        battery_voltage_v=None if voltage_mv == 0xFFFF else voltage_mv / 1000.0,
        battery_current_a=None if current_ca == -1 else current_ca / 100.0,
        battery_remaining_pct=None if remaining == -1 else remaining,
        drop_rate_comm_fraction=_i(m, "drop_rate_comm") / 10000.0,
        errors_comm=_i(m, "errors_comm"),
    )


def _command_ack(m: MavMessage, sysid: int, compid: int) -> CommandAck:
    return CommandAck(
        sysid=sysid,
        compid=compid,
        command=_i(m, "command"),
        result=_i(m, "result"),
        progress=_i(m, "progress"),
        result_param2=_i(m, "result_param2"),
        target_system=_i(m, "target_system"),
        target_component=_i(m, "target_component"),
    )


def _autopilot_version(m: MavMessage, sysid: int, compid: int) -> AutopilotVersion:
    caps = _i(m, "capabilities")
    return AutopilotVersion(
        sysid=sysid,
        compid=compid,
        capabilities=caps,
        capability_names=capability_names(caps),
        flight_sw_version=_i(m, "flight_sw_version"),
        board_version=_i(m, "board_version"),
        vendor_id=_i(m, "vendor_id"),
        product_id=_i(m, "product_id"),
        uid=_i(m, "uid"),
    )


def _statustext(m: MavMessage, sysid: int, compid: int) -> StatusText:
    return StatusText(sysid=sysid, compid=compid, severity=_i(m, "severity"), text=_s(m, "text"))


def _param_value(m: MavMessage, sysid: int, compid: int) -> ParamValue:
    return ParamValue(
        sysid=sysid,
        compid=compid,
        name=_s(m, "param_id"),
        value=_f(m, "PARAM_VALUE", "param_value"),
        param_type=_i(m, "param_type"),
        index=_i(m, "param_index"),
        count=_i(m, "param_count"),
    )


def _ekf_status(m: MavMessage, sysid: int, compid: int) -> EkfStatus:
    n = "EKF_STATUS_REPORT"
    return EkfStatus(
        sysid=sysid,
        compid=compid,
        flags=_i(m, "flags"),
        velocity_variance=_f(m, n, "velocity_variance"),
        pos_horiz_variance=_f(m, n, "pos_horiz_variance"),
        pos_vert_variance=_f(m, n, "pos_vert_variance"),
        compass_variance=_f(m, n, "compass_variance"),
        terrain_alt_variance=_f(m, n, "terrain_alt_variance"),
    )


_DECODERS: dict[int, Callable[[MavMessage, int, int], Telemetry]] = {
    MSG_ID_HEARTBEAT: _heartbeat,
    MSG_ID_SYS_STATUS: _sys_status,
    MSG_ID_PARAM_VALUE: _param_value,
    MSG_ID_ATTITUDE: _attitude,
    MSG_ID_LOCAL_POSITION_NED: _local_position,
    MSG_ID_COMMAND_ACK: _command_ack,
    MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    MSG_ID_EKF_STATUS_REPORT: _ekf_status,
    MSG_ID_STATUSTEXT: _statustext,
}
