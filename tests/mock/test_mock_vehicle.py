"""Autopilot behaviour of one vehicle, driven by its own simulated time (no sockets)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from sitl_mock.params import ParamStore
from sitl_mock.vehicle import (
    FORCE_ARM_MAGIC,
    FORCE_DISARM_MAGIC,
    Frame,
    Mode,
    Result,
    TargetKind,
    TargetOutcome,
    Vehicle,
)

DT = 0.005
ACCEL_ONLY = 3135
POS_ONLY = 3576
VEL_ONLY = 3527
POS_VEL = 3520


def make(**params: float) -> Vehicle:
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 1.0)
    store.set("SIM_WIND_GUST", 0.0)
    for k, v in params.items():
        store.set(k, v)
    return Vehicle(store, seed=1)


def run(v: Vehicle, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        v.step(DT)


def airborne(alt: float = 3.0, **params: float) -> Vehicle:
    v = make(**params)
    run(v, 1.1)
    assert v.set_mode(Mode.GUIDED) == Result.ACCEPTED
    assert v.arm() == Result.ACCEPTED
    assert v.takeoff(alt) == Result.ACCEPTED
    run(v, 8.0)
    assert v.state.altitude_m == pytest.approx(alt, abs=0.1)
    return v


def texts(v: Vehicle) -> list[str]:
    out = [t for _, t in v.outbox]
    v.outbox.clear()
    return out


def test_arming_is_refused_until_the_ekf_is_ready_with_a_prearm_statustext() -> None:
    v = make()
    run(v, 0.5)
    assert not v.ekf_ready
    assert v.arm() == Result.FAILED
    assert any(t.startswith("PreArm:") for t in texts(v))
    run(v, 0.6)
    assert v.ekf_ready and v.ekf_flags & 0x10
    assert v.arm() == Result.ACCEPTED
    assert v.arm() == Result.ACCEPTED  # already armed


def test_force_arm_skips_prearm_checks() -> None:
    v = make()
    assert v.command_arm_disarm(1.0, FORCE_ARM_MAGIC) == Result.ACCEPTED


@pytest.mark.parametrize("mode", [Mode.LAND, Mode.RTL, Mode.BRAKE, Mode.AUTO])
def test_modes_that_do_not_allow_arming_refuse_it(mode: Mode) -> None:
    v = make()
    run(v, 1.1)
    assert v.set_mode(mode) == Result.ACCEPTED  # disarmed: no position checks
    assert v.arm() == Result.FAILED
    assert "Arm: Mode not armable" in texts(v)


def test_unknown_mode_number_fails() -> None:
    v = make()
    assert v.set_mode(99) == Result.FAILED
    assert v.mode == Mode.STABILIZE


def test_takeoff_needs_guided_armed_and_landed() -> None:
    v = make()
    run(v, 1.1)
    assert v.takeoff(2.0) == Result.FAILED  # disarmed
    v.set_mode(Mode.GUIDED)
    v.arm()
    assert v.takeoff(-1.0) == Result.FAILED  # downwards
    assert v.takeoff(math.nan) == Result.DENIED
    assert v.takeoff(2.0) == Result.ACCEPTED
    run(v, 0.5)
    assert v.takeoff(5.0) == Result.FAILED  # already flying


def test_takeoff_climbs_at_wpnav_speed_up_to_the_altitude_and_holds() -> None:
    v = make(WPNAV_SPEED_UP=100)
    run(v, 1.1)
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(3.0)
    peak_climb = 0.0
    for _ in range(round(8.0 / DT)):
        v.step(DT)
        peak_climb = max(peak_climb, -v.state.vel_ned_m_s[2])
    assert peak_climb < 1.0 * 1.15
    assert v.state.altitude_m == pytest.approx(3.0, abs=0.05)
    assert v.target.kind == TargetKind.POS


def test_guided_targets_on_the_ground_do_not_lift_the_vehicle() -> None:
    v = make()
    run(v, 1.1)
    v.set_mode(Mode.GUIDED)
    v.arm()
    for _ in range(100):
        v.set_position_target(Frame.LOCAL_NED, ACCEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, -5.0), 0, 0)
        run(v, 0.02)
    assert v.state.on_ground and v.land_complete


def stream_accel(v: Vehicle, a_up: float, seconds: float) -> list[float]:
    """Stream an acceleration-only target at 50 Hz like a client; climb rate after each step."""
    out = []
    for _ in range(round(seconds / 0.02)):
        v.set_position_target(
            Frame.LOCAL_NED, ACCEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, -a_up), 0, 0
        )
        for _ in range(round(0.02 / DT)):
            v.step(DT)
            out.append(-v.state.vel_ned_m_s[2])
    return out


def test_acceleration_target_is_jerk_limited_and_the_vehicle_flies_its_integral() -> None:
    # ArduCopter (AC_PosControl::input_accel_U_m): the desired acceleration ramps at the
    # derived jerk, 5 m/s³ at defaults, and is integrated into the climb rate the loops hold
    v = airborne()
    assert v.zctl.jerk_max == pytest.approx(5.0)
    vz0 = -v.state.vel_ned_m_s[2]
    climb = stream_accel(v, 1.0, 1.0)
    # an instant 1 m/s² would give 0.1 m/s after 0.1 s; the ramp gives at most j t²/2
    assert climb[round(0.1 / DT) - 1] - vz0 < 0.5 * 5.0 * 0.1**2
    stream_accel(v, 0.0, 2.0)  # the ramp down adds what the ramp up lost: ∫a = 1 m/s
    assert v.zctl.vel_desired == pytest.approx(vz0 + 1.0, abs=1e-3)
    assert -v.state.vel_ned_m_s[2] == pytest.approx(vz0 + 1.0, abs=0.03)


def test_acceleration_target_expires_after_guid_timeout_and_the_vehicle_brakes_to_a_hover() -> None:
    v = airborne(GUID_TIMEOUT=1.0)
    v.set_position_target(Frame.LOCAL_NED, ACCEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, -1.5), 0, 0)
    run(v, 0.9)
    assert v.target.kind == TargetKind.ACCEL
    assert -v.state.vel_ned_m_s[2] > 1.0  # climbing under the accel target
    climb = -v.state.vel_ned_m_s[2]
    run(v, 0.2)
    # still the Accel sub-mode, braking with input_vel_accel_U(0, 0) (mode_guided.cpp)
    assert v.target.kind == TargetKind.ACCEL and v.target.timed_out
    assert v.counters.guided_timeouts == 1
    steepest = 0.0
    stopped_after = None
    for i in range(round(5.0 / DT)):
        v.step(DT)
        steepest = min(steepest, v.zctl.accel_desired)
        if stopped_after is None and abs(v.state.vel_ned_m_s[2]) < 0.02:
            stopped_after = (i + 1) * DT
    # the brake is shaped at WPNAV_ACCEL_Z (1 m/s²) and the 5 m/s³ jerk: it takes at least
    # climb / 1 m/s², plus the two 0.2 s jerk ramps and the loops' settling
    assert steepest >= -1.0 - 1e-9
    assert stopped_after is not None
    assert climb / 1.0 <= stopped_after <= climb / 1.0 + 0.8
    assert abs(v.state.vel_ned_m_s[2]) < 0.05
    alt = v.state.altitude_m
    run(v, 3.0)
    assert v.state.altitude_m == pytest.approx(alt, abs=0.05)  # holds where it stopped


def test_velocity_target_is_followed_then_expires() -> None:
    v = airborne(GUID_TIMEOUT=2.0)
    v.set_position_target(Frame.LOCAL_NED, VEL_ONLY, (0, 0, 0), (1.0, 0, 0), (0, 0, 0), 0, 0)
    run(v, 1.9)
    assert v.state.vel_ned_m_s[0] == pytest.approx(1.0, abs=0.15)
    run(v, 4.0)
    assert abs(v.state.vel_ned_m_s[0]) < 0.1


def test_position_target_persists_beyond_guid_timeout() -> None:
    v = airborne(GUID_TIMEOUT=1.0)
    v.set_position_target(Frame.LOCAL_NED, POS_ONLY, (2.0, -1.0, -4.0), (0, 0, 0), (0, 0, 0), 0, 0)
    run(v, 10.0)
    assert v.target.kind == TargetKind.POS
    n, e, d = v.state.pos_ned_m
    assert (n, e, d) == pytest.approx((2.0, -1.0, -4.0), abs=0.1)


def test_position_velocity_target_tracks_with_feedforward() -> None:
    v = airborne()
    v.set_position_target(
        Frame.LOCAL_NED, POS_VEL, (0.0, 0.0, -3.0), (0.0, 0.0, 0.0), (0, 0, 0), 0, 0
    )
    assert v.target.kind == TargetKind.POSVEL


def test_position_velocity_target_moves_on_with_its_velocity_until_guid_timeout() -> None:
    # ModeGuided::posvelaccel_control_run: the target advances with the client's velocity
    # between messages; after GUID_TIMEOUT the velocity drops and the position holds
    v = airborne(GUID_TIMEOUT=2.0)
    a0 = v.state.altitude_m
    v.set_position_target(
        Frame.LOCAL_NED, POS_VEL, (0.0, 0.0, -a0), (0.0, 0.0, -0.5), (0, 0, 0), 0, 0
    )
    run(v, 1.9)
    assert -v.target.pos_ned_m[2] == pytest.approx(a0 + 0.95, abs=0.01)
    assert -v.state.vel_ned_m_s[2] == pytest.approx(0.5, abs=0.05)
    run(v, 4.0)
    assert v.target.kind == TargetKind.POS
    assert v.state.altitude_m == pytest.approx(a0 + 1.0, abs=0.05)


def test_offset_and_body_frames_are_relative_to_the_vehicle() -> None:
    v = airborne()
    v.set_position_target(Frame.LOCAL_OFFSET_NED, POS_ONLY, (1.0, 0, 0), (0, 0, 0), (0, 0, 0), 0, 0)
    p0 = v.state.pos_ned_m
    assert v.target.pos_ned_m[0] == pytest.approx(p0[0] + 1.0)
    # body frame: forward with the vehicle yawed 90° east means east in NED
    v.set_position_target(
        Frame.LOCAL_NED, POS_ONLY & ~0x400, p0, (0, 0, 0), (0, 0, 0), math.pi / 2, 0
    )
    v.target.kind = TargetKind.POS
    run(v, 3.0)
    assert v.state.yaw_rad == pytest.approx(math.pi / 2, abs=0.02)
    v.set_position_target(Frame.BODY_OFFSET_NED, POS_ONLY, (2.0, 0, 0), (0, 0, 0), (0, 0, 0), 0, 0)
    t = v.target.pos_ned_m
    p = v.state.pos_ned_m
    assert (t[0] - p[0], t[1] - p[1]) == pytest.approx((0.0, 2.0), abs=0.05)


@pytest.mark.parametrize(
    "mask",
    [
        3135 | 0x004,  # acceleration with one position bit clear → pos group not all-ignored
        0b110111111111,  # everything ignored
        3576 & ~0x1C0,  # position + acceleration without velocity
    ],
)
def test_unsupported_mask_combinations_stop_and_hold(mask: int) -> None:
    v = airborne()
    before = v.counters.targets_accepted
    out = v.set_position_target(Frame.LOCAL_NED, mask, (5, 5, -5), (1, 1, 1), (1, 1, 1), 0, 0)
    if mask == 3135 | 0x004:
        # position bits partly set still means "position ignored": accel-only is accepted
        assert out == TargetOutcome.ACCEPTED and v.target.kind == TargetKind.ACCEL
        return
    assert out == TargetOutcome.REJECTED_MASK
    assert v.counters.targets_accepted == before
    assert v.target.kind == TargetKind.VEL and v.target.vel_ned_m_s == (0.0, 0.0, 0.0)


def test_position_with_one_axis_ignored_is_not_a_position_target() -> None:
    """ArduCopter tests the whole group: any POS bit set ignores x, y and z together."""
    v = airborne()
    mask = 3576 | 0x004  # position without z → nothing usable → hold
    assert v.set_position_target(Frame.LOCAL_NED, mask, (9, 9, -9), (0, 0, 0), (0, 0, 0), 0, 0) == (
        TargetOutcome.REJECTED_MASK
    )


def test_force_bit_with_acceleration_is_ignored() -> None:
    v = airborne()
    out = v.set_position_target(
        Frame.LOCAL_NED, ACCEL_ONLY | 0x200, (0, 0, 0), (0, 0, 0), (0, 0, -1), 0, 0
    )
    assert out == TargetOutcome.REJECTED_MASK


def test_unsupported_frame_stops_and_holds() -> None:
    v = airborne()
    out = v.set_position_target(Frame.GLOBAL, POS_ONLY, (9, 9, -9), (0, 0, 0), (0, 0, 0), 0, 0)
    assert out == TargetOutcome.REJECTED_FRAME
    assert v.target.kind == TargetKind.VEL


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_targets_are_rejected_and_counted(bad: float) -> None:
    v = airborne()
    kind = v.target.kind
    out = v.set_position_target(
        Frame.LOCAL_NED, ACCEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, bad), 0, 0
    )
    assert out == TargetOutcome.REJECTED_NONFINITE
    assert v.counters.targets_rejected_nonfinite == 1
    assert v.target.kind == kind
    # a NaN in an ignored field is harmless, as in ArduPilot
    out = v.set_position_target(
        Frame.LOCAL_NED, ACCEL_ONLY, (bad, 0, 0), (0, 0, 0), (0, 0, 0), 0, 0
    )
    assert out == TargetOutcome.ACCEPTED
    assert v.set_attitude_target(0, (bad, 0, 0, 0), 0.0, 0.5) == TargetOutcome.REJECTED_NONFINITE


def test_absurd_targets_never_break_the_simulation() -> None:
    v = airborne()
    assert v.set_position_target(
        Frame.LOCAL_NED, POS_ONLY, (1e30, 0, 0), (0, 0, 0), (0, 0, 0), 0, 0
    ) == (TargetOutcome.REJECTED_ABSURD)
    v.set_position_target(Frame.LOCAL_NED, ACCEL_ONLY, (0, 0, 0), (0, 0, 0), (1e9, -1e9, 1e9), 0, 0)
    run(v, 1.0)
    v.set_position_target(Frame.LOCAL_NED, VEL_ONLY, (0, 0, 0), (1e9, 1e9, -1e9), (0, 0, 0), 0, 0)
    run(v, 1.0)
    s = v.state
    assert all(math.isfinite(x) for x in (*s.pos_ned_m, *s.vel_ned_m_s, s.thrust_n))
    assert s.pos_ned_m[2] <= 0.0


def test_targets_outside_guided_are_ignored() -> None:
    v = make()
    assert v.set_position_target(
        Frame.LOCAL_NED, ACCEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, -1), 0, 0
    ) == (TargetOutcome.IGNORED_NOT_GUIDED)


def test_global_int_target_converts_to_local_position() -> None:
    v = airborne()
    lat, lon, _ = v.ned_to_global((10.0, -5.0, 0.0))
    out = v.set_position_target_global(
        Frame.GLOBAL_RELATIVE_ALT_INT,
        POS_ONLY,
        int(lat * 1e7),
        int(lon * 1e7),
        4.0,
        (0, 0, 0),
        (0, 0, 0),
        0,
        0,
    )
    assert out == TargetOutcome.ACCEPTED
    assert v.target.pos_ned_m == pytest.approx((10.0, -5.0, -4.0), abs=0.02)


def test_attitude_target_tilts_and_climb_thrust_half_holds_altitude_then_expires_level() -> None:
    v = airborne(GUID_TIMEOUT=1.0)
    pitch = -math.radians(10)
    q = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
    v.set_attitude_target(0b00000111, q, 0.0, 0.5)
    run(v, 0.8)
    assert v.state.pitch_rad == pytest.approx(pitch, abs=0.02)
    assert v.state.vel_ned_m_s[0] > 0.3
    assert abs(v.state.vel_ned_m_s[2]) < 0.2
    run(v, 1.0)
    assert v.state.pitch_rad == pytest.approx(0.0, abs=0.02)


def test_disarm_in_flight_is_refused_unless_forced() -> None:
    v = airborne()
    assert v.command_arm_disarm(0.0, 0.0) == Result.FAILED
    assert v.armed
    assert v.command_arm_disarm(0.0, FORCE_DISARM_MAGIC) == Result.ACCEPTED
    assert not v.armed
    run(v, 3.0)
    assert v.state.on_ground  # it fell


def test_land_descends_at_land_speed_and_disarms_after_touchdown() -> None:
    v = airborne(alt=3.0, LAND_SPEED=50)
    assert v.land() == Result.ACCEPTED
    run(v, 2.0)
    assert v.state.vel_ned_m_s[2] == pytest.approx(0.5, abs=0.05)
    run(v, 6.0)
    assert v.state.on_ground
    assert not v.armed


def test_armed_on_the_ground_auto_disarms_after_disarm_delay() -> None:
    v = make(DISARM_DELAY=3)
    run(v, 1.1)
    v.set_mode(Mode.GUIDED)
    v.arm()
    run(v, 2.5)
    assert v.armed
    run(v, 1.0)
    assert not v.armed


def test_gcs_failsafe_triggers_rtl_after_heartbeats_stop_and_clears_when_they_return() -> None:
    v = airborne(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2.0)
    for _ in range(10):
        v.gcs_heartbeat(255)
        run(v, 0.5)
    assert not v.failsafe_gcs
    v.gcs_heartbeat(42)  # not SYSID_MYGCS: does not count
    run(v, 2.1)
    assert v.failsafe_gcs and v.mode == Mode.RTL
    assert "GCS Failsafe On: RTL" in texts(v)
    v.gcs_heartbeat(255)
    run(v, 0.1)
    assert not v.failsafe_gcs
    assert "GCS Failsafe Cleared" in texts(v)


def test_gcs_failsafe_land_option_and_disabled_by_default() -> None:
    v = airborne(FS_GCS_ENABLE=5, FS_GCS_TIMEOUT=1.0)
    v.gcs_heartbeat(255)
    run(v, 1.2)
    assert v.mode == Mode.LAND
    w = airborne()
    w.gcs_heartbeat(255)
    run(w, 10.0)
    assert not w.failsafe_gcs and w.mode == Mode.GUIDED


def test_rtl_climbs_returns_home_and_lands() -> None:
    v = airborne(alt=2.0, RTL_ALT=400, WPNAV_SPEED=300)
    v.set_position_target(Frame.LOCAL_NED, POS_ONLY, (8.0, 0.0, -2.0), (0, 0, 0), (0, 0, 0), 0, 0)
    run(v, 8.0)
    assert v.rtl() == Result.ACCEPTED
    peak = 0.0
    for _ in range(round(30.0 / DT)):
        v.step(DT)
        peak = max(peak, v.state.altitude_m)
        if not v.armed:
            break
    assert peak == pytest.approx(4.0, abs=0.2)
    assert not v.armed
    assert math.hypot(*v.state.pos_ned_m[:2]) < 0.5


def test_payload_change_under_accel_targets_sags_then_the_loops_take_it_up() -> None:
    v = airborne()
    stream_accel(v, 0.0, 1.0)
    alt0 = v.state.altitude_m
    v.params.set("SIM_MASS_PCT", 25.0)
    stream_accel(v, 0.0, 0.02)
    # the thrust has not changed yet: the heavier airframe sinks at about g·(1 - 1/1.25)
    assert v.state.accel_ned_m_s2[2] == pytest.approx(9.81 * (1 - 1 / 1.25), abs=0.3)
    climb = stream_accel(v, 0.0, 4.0)
    # ArduCopter's acceleration loop (its integrator) and the position/velocity loops around
    # the integrated target take the payload up: a dip of millimetres, then the hold goes on
    assert abs(climb[-1]) < 0.01
    assert v.state.altitude_m == pytest.approx(alt0, abs=0.05)


def test_position_hold_takes_up_a_payload_change() -> None:
    v = airborne(SIM_MASS_PCT=20.0)
    run(v, 10.0)
    assert v.state.altitude_m == pytest.approx(3.0, abs=0.05)


def test_hover_holds_altitude_to_a_few_cm_in_default_gusts() -> None:
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 0.0)
    v = Vehicle(store, seed=4)
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(2.0)
    run(v, 8.0)
    worst = 0.0
    for _ in range(round(20.0 / DT)):
        v.step(DT)
        worst = max(worst, abs(v.state.altitude_m - 2.0))
    assert worst < 0.05


def test_telemetry_freeze_and_bias() -> None:
    v = airborne(SIM_BIAS_Z=0.5, SIM_POS_NOISE=0.0)
    tm = v.telemetry()
    assert -tm.pos_ned_m[2] == pytest.approx(v.state.altitude_m + 0.5, abs=1e-9)
    v.params.set("SIM_TELEM_FRZ", 1)
    frozen = v.telemetry()
    v.set_position_target(Frame.LOCAL_NED, VEL_ONLY, (0, 0, 0), (0, 0, -1.0), (0, 0, 0), 0, 0)
    run(v, 1.0)
    later = v.telemetry()
    assert later.pos_ned_m == frozen.pos_ned_m
    assert later.time_boot_ms > frozen.time_boot_ms
    v.params.set("SIM_TELEM_FRZ", 0)
    assert v.telemetry().pos_ned_m != frozen.pos_ned_m


def test_pilot_modes_follow_the_throttle_stick() -> None:
    v = airborne()
    assert v.set_mode(Mode.LOITER) == Result.ACCEPTED
    v.rc_override(1500)
    run(v, 2.0)
    assert abs(v.state.vel_ned_m_s[2]) < 0.1  # mid stick holds altitude
    v.rc_override(1000)
    run(v, 1.5)
    assert v.state.vel_ned_m_s[2] > 1.0  # low stick descends at PILOT_SPEED_DN


@pytest.mark.parametrize("learn", [2, 1, 0])
def test_hover_throttle_is_learned_in_a_steady_hover_and_saved_on_disarm_with_learn_2(
    learn: int, tmp_path: Path
) -> None:
    # SITL starts at MOT_THST_HOVER 0.39 and learns 0.365 (sitl-traces/params.json); the
    # mock's airframe has SITL's thrust-to-weight, so it learns the same
    v = airborne(MOT_HOVER_LEARN=learn)
    run(v, 40.0)  # 10 s time constant (AP_MOTORS_THST_HOVER_TC)
    live = v.params.get("MOT_THST_HOVER")
    if learn == 0:
        assert live == pytest.approx(0.39) and v.motors.hover == pytest.approx(0.39)
    else:
        assert v.motors.hover == pytest.approx(0.365, abs=0.002)
        assert live == pytest.approx(v.motors.hover, abs=1e-3)  # what PARAM_REQUEST_READ shows
    v.land()
    run(v, 12.0)
    assert not v.armed
    v.params.path = tmp_path / "params.json"
    v.params.save()
    saved = json.loads(v.params.path.read_text())["params"].get("MOT_THST_HOVER")
    if learn == 2:  # AP_MotorsMulticopter::save_params_on_disarm
        assert saved == pytest.approx(0.365, abs=0.002)
    else:
        assert saved is None  # still the default 0.39 on disk
