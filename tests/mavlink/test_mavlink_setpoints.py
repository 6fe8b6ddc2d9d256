"""Setpoint builders: type_mask bits, NED signs, saturation, the hold law."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink import setpoints as sp
from swarm_service.mavlink.errors import SetpointError

LIMITS = sp.AccelLimits(horizontal_mps2=2.0, up_mps2=3.0, down_mps2=1.5)


def _enum(name: str) -> int:
    entries = dialect.enums["POSITION_TARGET_TYPEMASK"]
    return next(k for k, e in entries.items() if e.name == f"POSITION_TARGET_TYPEMASK_{name}")


def test_type_mask_bits_match_the_mavlink_position_target_typemask_enum() -> None:
    for name in ("X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW", "YAW_RATE"):
        assert getattr(sp, f"{name}_IGNORE") == _enum(f"{name}_IGNORE"), name
    assert _enum("FORCE_SET") == sp.FORCE_SET


def test_accel_only_mask_is_3135_ignoring_position_velocity_and_yaw_but_not_accel() -> None:
    derived = (
        _enum("X_IGNORE")
        | _enum("Y_IGNORE")
        | _enum("Z_IGNORE")
        | _enum("VX_IGNORE")
        | _enum("VY_IGNORE")
        | _enum("VZ_IGNORE")
        | _enum("YAW_IGNORE")
        | _enum("YAW_RATE_IGNORE")
    )
    assert derived == 3135 == sp.ACCEL_ONLY_TYPE_MASK
    assert sp.ACCEL_ONLY_TYPE_MASK == 0b1100_0011_1111
    for bit in ("AX_IGNORE", "AY_IGNORE", "AZ_IGNORE", "FORCE_SET"):
        assert not sp.ACCEL_ONLY_TYPE_MASK & _enum(bit), bit
    assert sp.VELOCITY_ONLY_TYPE_MASK == 3527
    assert sp.POSITION_ONLY_TYPE_MASK == 3576


def test_upward_acceleration_goes_out_as_negative_afz() -> None:
    t = sp.accel_target(0.0, 0.0, 1.0, limits=LIMITS, target_system=3)
    assert t.afz == -1.0
    assert t.type_mask == 3135
    assert t.coordinate_frame == 1  # MAV_FRAME_LOCAL_NED
    assert (t.target_system, t.target_component) == (3, 1)
    down = sp.accel_target(0.0, 0.0, -1.0, limits=LIMITS, target_system=3)
    assert down.afz == 1.0


def test_position_and_velocity_targets_flip_vertical_sign() -> None:
    p = sp.position_target(1.0, 2.0, 5.0, target_system=1)
    assert (p.x, p.y, p.z, p.type_mask) == (1.0, 2.0, -5.0, 3576)
    v = sp.velocity_target(0.5, -0.5, 2.0, target_system=1)
    assert (v.vx, v.vy, v.vz, v.type_mask) == (0.5, -0.5, -2.0, 3527)


def test_vertical_acceleration_saturates_at_the_named_limits() -> None:
    assert sp.accel_target(0, 0, 10.0, limits=LIMITS, target_system=1).afz == -3.0
    assert sp.accel_target(0, 0, -10.0, limits=LIMITS, target_system=1).afz == 1.5


@given(
    st.floats(-100, 100),
    st.floats(-100, 100),
    st.floats(-100, 100),
)
def test_saturation_bounds_norm_and_keeps_horizontal_direction(
    n: float, e: float, up: float
) -> None:
    sn, se, sup = sp.saturate_accel(n, e, up, LIMITS)
    assert math.hypot(sn, se) <= LIMITS.horizontal_mps2 * (1 + 1e-12)
    assert -LIMITS.down_mps2 <= sup <= LIMITS.up_mps2
    if math.hypot(n, e) <= LIMITS.horizontal_mps2:
        assert (sn, se) == (n, e)
    else:
        # same direction: the cross product vanishes and the dot product is positive
        assert abs(sn * e - se * n) <= 1e-9 * max(1.0, abs(n) + abs(e))
        assert sn * n + se * e > 0


def test_builder_output_encodes_with_pymavlink_and_decodes_back() -> None:
    mav = dialect.MAVLink(None, 1, 191)
    t = sp.accel_target(0.25, -0.5, 1.5, limits=LIMITS, target_system=2, time_boot_ms=1234)
    raw = mav.set_position_target_local_ned_encode(*t).pack(mav)
    msg = dialect.MAVLink(None, 0, 0).decode(bytearray(raw))
    assert msg.type_mask == 3135
    assert msg.afz == pytest.approx(-1.5)
    assert msg.afx == pytest.approx(0.25)
    assert msg.time_boot_ms == 1234
    assert sp.LocalNedTarget._fields == tuple(
        n for n in dialect.MAVLink_set_position_target_local_ned_message.fieldnames
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_setpoint_input_raises_naming_the_field(bad: float) -> None:
    with pytest.raises(SetpointError, match="a_up_mps2"):
        sp.accel_target(0.0, 0.0, bad, limits=LIMITS, target_system=1)
    with pytest.raises(SetpointError, match="altitude_m"):
        sp.position_target(0.0, 0.0, bad, target_system=1)


def test_limits_and_gains_reject_non_positive_values_by_name() -> None:
    with pytest.raises(SetpointError, match="up_mps2"):
        sp.AccelLimits(horizontal_mps2=1.0, up_mps2=0.0, down_mps2=1.0)
    with pytest.raises(SetpointError, match="kd_per_s"):
        sp.HorizontalHoldGains(kp_per_s2=1.0, kd_per_s=-1.0, max_accel_mps2=1.0)
    with pytest.raises(SetpointError, match="target_system"):
        sp.accel_target(0, 0, 0, limits=LIMITS, target_system=256)


def test_time_boot_ms_wraps_at_32_bits() -> None:
    t = sp.accel_target(0, 0, 0, limits=LIMITS, target_system=1, time_boot_ms=(1 << 32) + 5)
    assert t.time_boot_ms == 5


GAINS = sp.HorizontalHoldGains(kp_per_s2=1.0, kd_per_s=2.0, max_accel_mps2=1.0)


def test_hold_law_pushes_toward_the_hold_point_and_damps_velocity() -> None:
    a_n, a_e = sp.horizontal_hold_accel(
        0.0, 0.0, 0.0, 0.0, hold_north_m=0.5, hold_east_m=-0.25, gains=GAINS
    )
    assert a_n == pytest.approx(0.5) and a_e == pytest.approx(-0.25)
    a_n, a_e = sp.horizontal_hold_accel(0, 0, 0.2, 0, hold_north_m=0, hold_east_m=0, gains=GAINS)
    assert a_n == pytest.approx(-0.4) and a_e == 0.0


def test_hold_law_output_is_bounded_by_max_accel() -> None:
    a_n, a_e = sp.horizontal_hold_accel(
        100.0, -40.0, 5.0, 5.0, hold_north_m=0, hold_east_m=0, gains=GAINS
    )
    assert math.hypot(a_n, a_e) == pytest.approx(GAINS.max_accel_mps2)


def test_hold_law_converges_a_double_integrator_to_the_hold_point() -> None:
    # residual check on a simulated double integrator (dt 0.02 s, 20 s), critically damped
    n = e = 0.0
    vn = ve = 0.0
    dt = 0.02
    for _ in range(1000):
        a_n, a_e = sp.horizontal_hold_accel(
            n, e, vn, ve, hold_north_m=3.0, hold_east_m=-2.0, gains=GAINS
        )
        vn += a_n * dt
        ve += a_e * dt
        n += vn * dt
        e += ve * dt
    assert abs(n - 3.0) < 0.01 and abs(e + 2.0) < 0.01
    assert math.hypot(vn, ve) < 0.01
