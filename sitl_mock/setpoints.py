"""GUIDED targets as ArduCopter reads them off the wire: frames, type_mask bits, GUID_TIMEOUT.

Pure: each ``decode_*`` takes a SET_POSITION_TARGET_* / SET_ATTITUDE_TARGET's fields and what
the vehicle knows now, and returns either the new :class:`GuidedTarget` or a :class:`Rejected`
saying why and whether ArduCopter stops and holds. The vehicle applies the result (sub-mode
restart, counters); keeping the decoding apart lets the ignore-bit rules be read, and tested,
in one place (ArduCopter's GCS_MAVLINK_Copter::handle_message_set_position_target_* and
ModeGuided).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum

Vec3 = tuple[float, float, float]

EARTH_RADIUS_M = 6378137.0
ABSURD_POSITION_M = 1.0e6


class Frame(IntEnum):
    """MAV_FRAME values the GUIDED handlers look at."""

    GLOBAL = 0
    LOCAL_NED = 1
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11


LOCAL_FRAMES = {Frame.LOCAL_NED, Frame.LOCAL_OFFSET_NED, Frame.BODY_NED, Frame.BODY_OFFSET_NED}
GLOBAL_FRAMES = {
    Frame.GLOBAL,
    Frame.GLOBAL_INT,
    Frame.GLOBAL_RELATIVE_ALT,
    Frame.GLOBAL_RELATIVE_ALT_INT,
    Frame.GLOBAL_TERRAIN_ALT,
    Frame.GLOBAL_TERRAIN_ALT_INT,
}
BODY_FRAMES = {Frame.BODY_NED, Frame.BODY_OFFSET_NED}
OFFSET_FRAMES = {Frame.LOCAL_OFFSET_NED, Frame.BODY_NED, Frame.BODY_OFFSET_NED}
"""Frames whose position is relative to the vehicle's current one."""

# POSITION_TARGET_TYPEMASK bits
MASK_POS = 0x007
MASK_VEL = 0x038
MASK_ACC = 0x1C0
MASK_FORCE = 0x200
MASK_YAW = 0x400
MASK_YAW_RATE = 0x800
# ATTITUDE_TARGET_TYPEMASK bits
ATT_MASK_YAW_RATE = 0x04
ATT_MASK_THROTTLE = 0x40
ATT_MASK_ATTITUDE = 0x80


class TargetOutcome(IntEnum):
    """What happened to a GUIDED target message (they have no ACK on the wire)."""

    ACCEPTED = 0
    IGNORED_NOT_GUIDED = 1
    REJECTED_NONFINITE = 2
    REJECTED_FRAME = 3
    REJECTED_MASK = 4
    REJECTED_ABSURD = 5


class TargetKind(IntEnum):
    HOLD = 0
    TAKEOFF = 1
    POS = 2
    POSVEL = 3
    VEL = 4
    ACCEL = 5
    ANGLE = 6


EXPIRING_KINDS = {TargetKind.VEL, TargetKind.ACCEL, TargetKind.ANGLE, TargetKind.POSVEL}
"""Sub-modes whose target lapses after GUID_TIMEOUT; a position target persists."""

# (pos ignored, vel ignored, accel ignored) → sub-mode; None: ArduCopter has no such
# combination and stops (ModeGuided::init(true))
_KIND_OF_MASK: dict[tuple[bool, bool, bool], TargetKind | None] = {
    (False, False, False): TargetKind.POSVEL,
    (False, False, True): TargetKind.POSVEL,
    (True, False, False): TargetKind.VEL,
    (True, False, True): TargetKind.VEL,
    (True, True, False): TargetKind.ACCEL,
    (False, True, True): TargetKind.POS,
    (False, True, False): None,
    (True, True, True): None,
}


@dataclass
class GuidedTarget:
    kind: TargetKind = TargetKind.HOLD
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rad_s: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    thrust: float = 0.5
    use_thrust: bool = False
    """SET_ATTITUDE_TARGET thrust is a throttle (GUID_OPTIONS bit 3), not a climb rate."""
    updated_s: float = 0.0
    timed_out: bool = False


@dataclass(frozen=True, slots=True)
class Rejected:
    """A target message that is not taken."""

    outcome: TargetOutcome
    hold: bool = False
    """ArduCopter stops and holds (ModeGuided::init(true)) instead of keeping the old target."""


@dataclass(frozen=True, slots=True)
class Home:
    """Where the vehicle boots; also its EKF origin, which global positions are measured from."""

    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_m: float = 584.0
    """Altitude AMSL of the EKF origin / ground [m]."""


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _rot_body_to_ned(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def propagate(x: Vec3, rate: Vec3, rate2: Vec3 | None, dt: float) -> Vec3:
    """``x + rate·dt (+ rate2·dt²/2)`` per axis (AP_Math update_pos_vel_accel / update_vel_accel
    with no limit)."""
    if rate2 is None:
        return (x[0] + rate[0] * dt, x[1] + rate[1] * dt, x[2] + rate[2] * dt)
    h = 0.5 * dt * dt
    return (
        x[0] + rate[0] * dt + rate2[0] * h,
        x[1] + rate[1] * dt + rate2[1] * h,
        x[2] + rate[2] * dt + rate2[2] * h,
    )


def quaternion_to_euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(w, x, y, z) → (roll, pitch, yaw) [rad], ZYX convention as in MAVLink."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def global_to_ned(
    origin: Home, home_down_m: float, lat_deg: float, lon_deg: float, alt_m: float, frame: int
) -> Vec3:
    """Local NED [m] of a global position; relative/terrain frames are above home (whose down
    coordinate is ``home_down_m``), the others AMSL."""
    o = origin
    n = math.radians(lat_deg - o.lat_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - o.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg))
    amsl = frame in (Frame.GLOBAL, Frame.GLOBAL_INT)
    return (n, e, -(alt_m - o.alt_m) if amsl else home_down_m - alt_m)


def ned_to_global(origin: Home, ned: Vec3) -> tuple[float, float, float]:
    """(lat [deg], lon [deg], alt AMSL [m]) of a local NED position."""
    o = origin
    lat = o.lat_deg + math.degrees(ned[0] / EARTH_RADIUS_M)
    lon = o.lon_deg + math.degrees(ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg))))
    return lat, lon, o.alt_m - ned[2]


def _used_values(
    type_mask: int, pos: Vec3, vel: Vec3, acc: Vec3, yaw: float, yaw_rate: float
) -> list[float]:
    """The fields the ignore bits leave in use: only those must be finite."""
    groups = (
        (MASK_POS, pos),
        (MASK_VEL, vel),
        (MASK_ACC, acc),
        (MASK_YAW, (yaw,)),
        (MASK_YAW_RATE, (yaw_rate,)),
    )
    used: list[float] = []
    for bits, values in groups:
        if not type_mask & bits:
            used += values
    return used


def _to_local_ned(
    frame: int, pos: Vec3, vel: Vec3, acc: Vec3, here_ned_m: Vec3, heading_rad: float
) -> tuple[Vec3, Vec3, Vec3]:
    """Body frames rotate by the heading; offset frames add the current position."""
    if frame in BODY_FRAMES:
        pn, pe = _rot_body_to_ned(pos[0], pos[1], heading_rad)
        pos = (pn, pe, pos[2])
        vn, ve = _rot_body_to_ned(vel[0], vel[1], heading_rad)
        vel = (vn, ve, vel[2])
        an, ae = _rot_body_to_ned(acc[0], acc[1], heading_rad)
        acc = (an, ae, acc[2])
    if frame in OFFSET_FRAMES:
        p0 = here_ned_m
        pos = (pos[0] + p0[0], pos[1] + p0[1], pos[2] + p0[2])
    return pos, vel, acc


def decode_position_target(
    frame: int,
    type_mask: int,
    pos: Vec3,
    vel: Vec3,
    acc: Vec3,
    yaw: float,
    yaw_rate: float,
    *,
    global_pos: bool,
    here_ned_m: Vec3,
    heading_rad: float,
    yaw_kept_rad: float | None,
    now_s: float,
) -> GuidedTarget | Rejected:
    """SET_POSITION_TARGET_LOCAL_NED (or, with ``global_pos``, the already-converted
    GLOBAL_INT variant whose ``pos`` is local NED) → the new target.

    A group (pos, vel, accel) is used only when all three of its bits are clear; the checks
    run in ArduCopter's order, so that the same message gets the same outcome:
    non-finite → frame → force bit → absurd position → the combination of groups.
    ``yaw_kept_rad`` is the current target's yaw, kept when this one ignores yaw.
    """
    pos_ignore = bool(type_mask & MASK_POS)
    vel_ignore = bool(type_mask & MASK_VEL)
    acc_ignore = bool(type_mask & MASK_ACC)
    if not _finite(*_used_values(type_mask, pos, vel, acc, yaw, yaw_rate)):
        return Rejected(TargetOutcome.REJECTED_NONFINITE)
    if not global_pos and frame not in LOCAL_FRAMES:
        return Rejected(TargetOutcome.REJECTED_FRAME, hold=True)
    if (type_mask & MASK_FORCE) and not acc_ignore:
        return Rejected(TargetOutcome.REJECTED_MASK)
    if not pos_ignore and max(abs(x) for x in pos) > ABSURD_POSITION_M:
        return Rejected(TargetOutcome.REJECTED_ABSURD)
    if not global_pos:
        pos, vel, acc = _to_local_ned(frame, pos, vel, acc, here_ned_m, heading_rad)
    kind = _KIND_OF_MASK[(pos_ignore, vel_ignore, acc_ignore)]
    if kind is None:
        return Rejected(TargetOutcome.REJECTED_MASK, hold=True)
    body = not global_pos and frame in BODY_FRAMES
    zero = (0.0, 0.0, 0.0)
    return GuidedTarget(
        kind=kind,
        pos_ned_m=zero if pos_ignore else pos,
        vel_ned_m_s=zero if vel_ignore else vel,
        accel_ned_m_s2=zero if acc_ignore else acc,
        yaw_rad=yaw_kept_rad if type_mask & MASK_YAW else yaw + (heading_rad if body else 0.0),
        yaw_rate_rad_s=0.0 if type_mask & MASK_YAW_RATE else yaw_rate,
        updated_s=now_s,
    )


def decode_global_position(
    frame: int,
    type_mask: int,
    lat_int: int,
    lon_int: int,
    alt_m: float,
    origin: Home,
    home_down_m: float,
) -> Vec3 | Rejected:
    """SET_POSITION_TARGET_GLOBAL_INT's position (lat/lon in degE7) in local NED [m]; the
    rest of the message is then decoded as a local one."""
    if frame not in GLOBAL_FRAMES:
        return Rejected(TargetOutcome.REJECTED_FRAME, hold=True)
    if type_mask & MASK_POS:
        return (0.0, 0.0, 0.0)
    if not math.isfinite(alt_m):
        return Rejected(TargetOutcome.REJECTED_NONFINITE)
    if abs(lat_int) > 900_000_000 or abs(lon_int) > 1_800_000_000:
        return Rejected(TargetOutcome.REJECTED_ABSURD, hold=True)
    return global_to_ned(origin, home_down_m, lat_int * 1e-7, lon_int * 1e-7, alt_m, frame)


def decode_attitude_target(
    type_mask: int,
    q: tuple[float, float, float, float],
    body_yaw_rate: float,
    thrust: float,
    *,
    heading_rad: float,
    use_thrust: bool,
    now_s: float,
) -> GuidedTarget | Rejected:
    """SET_ATTITUDE_TARGET: quaternion attitude with thrust (a throttle with ``use_thrust``,
    GUID_OPTIONS bit 3; else a climb rate); an ignored attitude holds level at the current
    heading."""
    if type_mask & ATT_MASK_THROTTLE:
        return Rejected(TargetOutcome.REJECTED_MASK)
    att_ignore = bool(type_mask & ATT_MASK_ATTITUDE)
    rate_ignore = bool(type_mask & ATT_MASK_YAW_RATE)
    used = [thrust] + ([] if att_ignore else list(q)) + ([] if rate_ignore else [body_yaw_rate])
    if not _finite(*used):
        return Rejected(TargetOutcome.REJECTED_NONFINITE)
    if att_ignore and rate_ignore:
        return Rejected(TargetOutcome.REJECTED_MASK)
    roll, pitch, yaw = 0.0, 0.0, heading_rad
    if not att_ignore:
        norm = math.sqrt(sum(x * x for x in q))
        if norm < 1e-6:
            return Rejected(TargetOutcome.REJECTED_ABSURD)
        roll, pitch, yaw = quaternion_to_euler((q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm))
    return GuidedTarget(
        kind=TargetKind.ANGLE,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        yaw_rate_rad_s=0.0 if rate_ignore else body_yaw_rate,
        thrust=min(max(thrust, -1.0), 1.0),
        use_thrust=use_thrust,
        updated_s=now_s,
    )


class Lapse(Enum):
    """What the vehicle must restart when a target times out."""

    NOTHING = 0
    HORIZONTAL = 1
    """The horizontal loops start again from the vehicle's state."""
    VERTICAL = 2
    """The vertical controller starts again (a thrust target became a climb-rate one)."""


def expires(t: GuidedTarget, now_s: float, guid_timeout_s: float) -> bool:
    """Whether ``t`` lapses now: GUID_TIMEOUT (at least 0.1 s) without a new message."""
    return (
        t.kind in EXPIRING_KINDS
        and not t.timed_out
        and now_s - t.updated_s > max(guid_timeout_s, 0.1)
    )


def time_out(t: GuidedTarget) -> Lapse:
    """Turn ``t`` into what ArduCopter flies once its target lapses, in place."""
    t.timed_out = True
    if t.kind == TargetKind.POSVEL:
        t.kind = TargetKind.POS  # position persists; velocity/accel feed-forward drop
        return Lapse.NOTHING
    if t.kind == TargetKind.ANGLE:
        # ModeGuided::angle_control_run: level, zero climb rate; a thrust target
        # becomes a climb-rate one on a freshly started vertical controller
        t.roll_rad = t.pitch_rad = 0.0
        t.yaw_rate_rad_s = 0.0
        t.thrust = 0.5
        if t.use_thrust:
            t.use_thrust = False
            return Lapse.VERTICAL
        return Lapse.NOTHING
    if t.kind == TargetKind.ACCEL:
        # ModeGuided::accel_control_run: velocity and acceleration go to zero through
        # input_vel_accel_U (braking at WPNAV_ACCEL_Z), still in the Accel sub-mode
        t.accel_ned_m_s2 = (0.0, 0.0, 0.0)
        t.yaw_rate_rad_s = 0.0
        return Lapse.HORIZONTAL
    t.kind = TargetKind.VEL  # brake to a hover, then hold
    t.vel_ned_m_s = (0.0, 0.0, 0.0)
    t.accel_ned_m_s2 = (0.0, 0.0, 0.0)
    t.yaw_rate_rad_s = 0.0
    return Lapse.NOTHING
