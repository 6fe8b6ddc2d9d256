"""Pure builders for SET_POSITION_TARGET_LOCAL_NED and the horizontal position-hold law.

Inputs are SI and up-positive (``altitude_m``, ``climb_rate_mps``, ``a_up_mps2``); the NED
sign flip happens here and nowhere else.  Builders return :class:`LocalNedTarget`, a plain
named tuple whose fields are exactly the keyword arguments of pymavlink's
``set_position_target_local_ned_encode`` so the I/O shell can send it with ``**t._asdict()``.

Accelerations are *kinematic* (what the vehicle should do, gravity excluded): ArduCopter's
GUIDED accel target and PX4's offboard acceleration setpoint both add hover thrust themselves.
No pymavlink import: the type_mask bits are spelled out from MAVLink's
``POSITION_TARGET_TYPEMASK`` (common.xml) and a test checks them against the dialect.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import NamedTuple

from swarm_service.mavlink.errors import SetpointError

# --- POSITION_TARGET_TYPEMASK (common.xml): a set bit means "ignore this field" ----------
X_IGNORE = 1 << 0
Y_IGNORE = 1 << 1
Z_IGNORE = 1 << 2
VX_IGNORE = 1 << 3
VY_IGNORE = 1 << 4
VZ_IGNORE = 1 << 5
AX_IGNORE = 1 << 6
AY_IGNORE = 1 << 7
AZ_IGNORE = 1 << 8
FORCE_SET = 1 << 9  # afx/afy/afz are forces, not accelerations (ArduCopter: unsupported)
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11

POS_IGNORE = X_IGNORE | Y_IGNORE | Z_IGNORE
VEL_IGNORE = VX_IGNORE | VY_IGNORE | VZ_IGNORE
ACC_IGNORE = AX_IGNORE | AY_IGNORE | AZ_IGNORE
YAW_ALL_IGNORE = YAW_IGNORE | YAW_RATE_IGNORE

#: Acceleration only: ignore position, velocity, yaw and yaw rate (= 3135 = 0b1100_0011_1111).
ACCEL_ONLY_TYPE_MASK = POS_IGNORE | VEL_IGNORE | YAW_ALL_IGNORE
#: Velocity only (= 3527).
VELOCITY_ONLY_TYPE_MASK = POS_IGNORE | ACC_IGNORE | YAW_ALL_IGNORE
#: Position only (= 3576).
POSITION_ONLY_TYPE_MASK = VEL_IGNORE | ACC_IGNORE | YAW_ALL_IGNORE

MAV_FRAME_LOCAL_NED = 1
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
_UINT32 = 1 << 32


class LocalNedTarget(NamedTuple):
    """Fields of SET_POSITION_TARGET_LOCAL_NED, already in wire units (m, m/s, m/s², NED)."""

    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int
    type_mask: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float
    yaw: float
    yaw_rate: float


@dataclass(frozen=True)
class AccelLimits:
    """Saturation of commanded accelerations [m/s²]; all strictly positive.

    ``horizontal_mps2`` bounds the norm of the (north, east) vector, keeping its direction;
    ``up_mps2`` / ``down_mps2`` bound the vertical component in each direction.
    """

    horizontal_mps2: float
    up_mps2: float
    down_mps2: float

    def __post_init__(self) -> None:
        for name in ("horizontal_mps2", "up_mps2", "down_mps2"):
            _check_positive(name, getattr(self, name))


@dataclass(frozen=True)
class HorizontalHoldGains:
    """Gains and limit of the horizontal position hold (a PD law on x/y position error).

    ``kp_per_s2`` [1/s²] multiplies position error [m], ``kd_per_s`` [1/s] multiplies velocity
    error [m/s]; ``max_accel_mps2`` bounds the norm of the result.  With ``kd² ≥ 4 kp`` the
    double-integrator closed loop is not oscillatory (critically damped at equality).
    """

    kp_per_s2: float
    kd_per_s: float
    max_accel_mps2: float

    def __post_init__(self) -> None:
        _check_nonnegative("kp_per_s2", self.kp_per_s2)
        _check_nonnegative("kd_per_s", self.kd_per_s)
        _check_positive("max_accel_mps2", self.max_accel_mps2)


def saturate_accel(
    a_north_mps2: float, a_east_mps2: float, a_up_mps2: float, limits: AccelLimits
) -> tuple[float, float, float]:
    """Clamp an (north, east, up) acceleration to ``limits``.

    The horizontal vector is scaled down to ``limits.horizontal_mps2`` keeping its direction;
    the vertical component is clamped to ``[-down_mps2, +up_mps2]``.
    """
    _check_finite("a_north_mps2", a_north_mps2)
    _check_finite("a_east_mps2", a_east_mps2)
    _check_finite("a_up_mps2", a_up_mps2)
    n, e = _limit_norm(a_north_mps2, a_east_mps2, limits.horizontal_mps2)
    up = min(max(a_up_mps2, -limits.down_mps2), limits.up_mps2)
    return n, e, up


def accel_target(
    a_north_mps2: float,
    a_east_mps2: float,
    a_up_mps2: float,
    *,
    limits: AccelLimits,
    target_system: int,
    target_component: int = AUTOPILOT_COMPONENT,
    time_boot_ms: int = 0,
) -> LocalNedTarget:
    """Acceleration-only target (type_mask 3135), saturated to ``limits``.

    ``a_up_mps2`` is up-positive; on the wire ``afz = -a_up`` (NED, down-positive).
    """
    n, e, up = saturate_accel(a_north_mps2, a_east_mps2, a_up_mps2, limits)
    return LocalNedTarget(
        time_boot_ms=_wrap_ms(time_boot_ms),
        target_system=_check_id("target_system", target_system),
        target_component=_check_id("target_component", target_component),
        coordinate_frame=MAV_FRAME_LOCAL_NED,
        type_mask=ACCEL_ONLY_TYPE_MASK,
        x=0.0,
        y=0.0,
        z=0.0,
        vx=0.0,
        vy=0.0,
        vz=0.0,
        afx=n,
        afy=e,
        afz=-up,
        yaw=0.0,
        yaw_rate=0.0,
    )


def position_target(
    north_m: float,
    east_m: float,
    altitude_m: float,
    *,
    target_system: int,
    target_component: int = AUTOPILOT_COMPONENT,
    time_boot_ms: int = 0,
) -> LocalNedTarget:
    """Position-hold target (type_mask 3576) in the local frame; ``z = -altitude_m``.

    ArduCopter treats MAV_FRAME_LOCAL_NED z as relative to home (it converts to EKF origin).
    """
    _check_finite("north_m", north_m)
    _check_finite("east_m", east_m)
    _check_finite("altitude_m", altitude_m)
    return LocalNedTarget(
        time_boot_ms=_wrap_ms(time_boot_ms),
        target_system=_check_id("target_system", target_system),
        target_component=_check_id("target_component", target_component),
        coordinate_frame=MAV_FRAME_LOCAL_NED,
        type_mask=POSITION_ONLY_TYPE_MASK,
        x=float(north_m),
        y=float(east_m),
        z=-float(altitude_m),
        vx=0.0,
        vy=0.0,
        vz=0.0,
        afx=0.0,
        afy=0.0,
        afz=0.0,
        yaw=0.0,
        yaw_rate=0.0,
    )


def velocity_target(
    v_north_mps: float,
    v_east_mps: float,
    climb_rate_mps: float,
    *,
    target_system: int,
    target_component: int = AUTOPILOT_COMPONENT,
    time_boot_ms: int = 0,
) -> LocalNedTarget:
    """Velocity target (type_mask 3527); ``vz = -climb_rate_mps``."""
    _check_finite("v_north_mps", v_north_mps)
    _check_finite("v_east_mps", v_east_mps)
    _check_finite("climb_rate_mps", climb_rate_mps)
    return LocalNedTarget(
        time_boot_ms=_wrap_ms(time_boot_ms),
        target_system=_check_id("target_system", target_system),
        target_component=_check_id("target_component", target_component),
        coordinate_frame=MAV_FRAME_LOCAL_NED,
        type_mask=VELOCITY_ONLY_TYPE_MASK,
        x=0.0,
        y=0.0,
        z=0.0,
        vx=float(v_north_mps),
        vy=float(v_east_mps),
        vz=-float(climb_rate_mps),
        afx=0.0,
        afy=0.0,
        afz=0.0,
        yaw=0.0,
        yaw_rate=0.0,
    )


def horizontal_hold_accel(
    north_m: float,
    east_m: float,
    v_north_mps: float,
    v_east_mps: float,
    *,
    hold_north_m: float,
    hold_east_m: float,
    gains: HorizontalHoldGains,
) -> tuple[float, float]:
    """Horizontal acceleration [m/s², (north, east)] that holds ``(hold_north_m, hold_east_m)``.

    PD on the position error with derivative on the measured velocity (reference velocity 0,
    so a moved hold point causes no derivative kick)::

        a = kp (p_hold - p) - kd v,    |a| <= max_accel   (direction kept)
    """
    for name, value in (
        ("north_m", north_m),
        ("east_m", east_m),
        ("v_north_mps", v_north_mps),
        ("v_east_mps", v_east_mps),
        ("hold_north_m", hold_north_m),
        ("hold_east_m", hold_east_m),
    ):
        _check_finite(name, value)
    a_n = gains.kp_per_s2 * (hold_north_m - north_m) - gains.kd_per_s * v_north_mps
    a_e = gains.kp_per_s2 * (hold_east_m - east_m) - gains.kd_per_s * v_east_mps
    return _limit_norm(a_n, a_e, gains.max_accel_mps2)


def _limit_norm(a: float, b: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(a, b)
    if norm <= limit:
        return float(a), float(b)
    scale = limit / norm
    return a * scale, b * scale


def _wrap_ms(time_boot_ms: int) -> int:
    if isinstance(time_boot_ms, bool) or not isinstance(time_boot_ms, int) or time_boot_ms < 0:
        raise SetpointError(f"time_boot_ms must be a non-negative int, got {time_boot_ms!r}")
    return time_boot_ms % _UINT32


def _check_id(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise SetpointError(f"{name} must be an int in 0..255, got {value!r}")
    return value


def _check_finite(name: str, value: float) -> None:
    if not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise SetpointError(f"{name} must be a finite number, got {value!r}")


def _check_positive(name: str, value: float) -> None:
    _check_finite(name, value)
    if value <= 0:
        raise SetpointError(f"{name} must be > 0, got {value!r}")


def _check_nonnegative(name: str, value: float) -> None:
    _check_finite(name, value)
    if value < 0:
        raise SetpointError(f"{name} must be >= 0, got {value!r}")
