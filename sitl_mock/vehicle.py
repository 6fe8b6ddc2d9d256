"""Autopilot behaviour of one simulated ArduCopter: modes, arming, GUIDED targets, failsafe.

No sockets and no wall clock here: time advances only through ``Vehicle.step(dt)``, so the
same vehicle runs in real time under the server, faster under ``--speedup`` and instantly in
unit tests. MAVLink semantics (mode numbers, MAV_RESULT, type_mask bits, frames) are the
wire's integer values, written out as enums so this module does not import pymavlink.

ArduCopter facts this follows (ArduCopter 4.x sources: mode.cpp, mode_guided.cpp,
GCS_Mavlink.cpp, GCS_Common.cpp, AP_Arming_Copter.cpp, events.cpp, land_detector.cpp):

* mode changes while disarmed skip the "requires position" check; armed, GUIDED/LOITER/RTL/
  BRAKE/AUTO need a position estimate; AUTO needs a mission when armed (the mock has none);
* arming: already armed → ACCEPTED; checks fail → FAILED with a "PreArm:" STATUSTEXT; the
  mode must allow arming (LAND, RTL, BRAKE, AUTO do not); param2 = 2989 skips the checks;
* disarm while flying is refused (FAILED) unless param2 = 21196;
* NAV_TAKEOFF needs an armed, landed vehicle in a takeoff mode and an altitude above the
  current one, otherwise FAILED; COMMAND_INT frames other than relative-alt are DENIED;
* SET_POSITION_TARGET_*: ignored outside GUIDED; unsupported frame or an unsupported
  combination of ignore bits → stop and hold (``init(true)``); each group (pos, vel, accel)
  is used only when all three of its bits are clear; the force bit with accel is ignored;
* velocity, acceleration and attitude targets expire after GUID_TIMEOUT: velocity and accel
  go to zero (the vehicle brakes to a hover and holds, in the same sub-mode: accel_control_run
  then calls input_vel_accel_U with zero), attitude levels with zero climb; position targets
  persist;
* the vertical channel of every mode is ArduCopter's (``sitl_mock/vertical.py``): the mode
  feeds AC_PosControl's U axis (input_accel_U, input_vel_accel_U, input_pos_vel_accel_U or a
  position), whose cascade gives the throttle; a new GUIDED sub-mode or flight mode starts it
  with init_U_controller; the hover throttle is learned (MOT_HOVER_LEARN);
* on the ground, GUIDED targets do not lift the vehicle: only NAV_TAKEOFF does;
* the land detector needs ~1 s on the ground with low thrust; LAND disarms on touchdown, other
  modes after DISARM_DELAY s landed;
* GCS failsafe: FS_GCS_ENABLE != 0, heartbeats from MAV_GCS_SYSID seen once and then missing for
  FS_GCS_TIMEOUT s → disarm if landed, else RTL or LAND by FS_GCS_ENABLE (FS_OPTIONS bits 3, 4
  continue landing / pilot modes).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np

from sitl_mock import physics
from sitl_mock.control import Limits, PosVelController, lean_angles
from sitl_mock.params import ParamStore
from sitl_mock.shaping import LowPass2p, is_zero
from sitl_mock.vertical import (
    THROTTLE_CUTOFF_HZ,
    Motors,
    PosControlU,
    VerticalGains,
    pilot_desired_throttle,
    throttle_boosted,
    thrust_to_actuator,
)

Vec3 = tuple[float, float, float]

EARTH_RADIUS_M = 6378137.0
FORCE_ARM_MAGIC = 2989.0
FORCE_DISARM_MAGIC = 21196.0
LAND_DETECT_S = 1.0
RC_OVERRIDE_TIMEOUT_S = 3.0
ABSURD_POSITION_M = 1.0e6


class Mode(IntEnum):
    """ArduCopter custom_mode numbers (mode.h)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


MODES_REQUIRING_POSITION = {Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE, Mode.AUTO}
MODES_ALLOWING_ARMING = {Mode.STABILIZE, Mode.ALT_HOLD, Mode.GUIDED, Mode.LOITER}
MODES_WITH_TAKEOFF = {Mode.GUIDED, Mode.LOITER, Mode.ALT_HOLD}
PILOT_MODES = {Mode.STABILIZE, Mode.ALT_HOLD, Mode.LOITER}


class Result(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Severity(IntEnum):
    """MAV_SEVERITY."""

    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


class SystemStatus(IntEnum):
    """MAV_STATE."""

    BOOT = 1
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5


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
class Home:
    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_m: float = 584.0
    """Altitude AMSL of the EKF origin / ground [m]."""


@dataclass(frozen=True, slots=True)
class Telemetry:
    """What the vehicle reports: the EKF's view (with noise, bias and freeze), not the truth."""

    time_boot_ms: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_frac: float
    rpm: float


@dataclass
class Counters:
    targets_accepted: int = 0
    targets_ignored_not_guided: int = 0
    targets_rejected_nonfinite: int = 0
    targets_rejected_frame: int = 0
    targets_rejected_mask: int = 0
    targets_rejected_absurd: int = 0
    guided_timeouts: int = 0
    gcs_failsafes: int = 0


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _rot_body_to_ned(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def _propagate(x: Vec3, rate: Vec3, rate2: Vec3 | None, dt: float) -> Vec3:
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


@dataclass
class _Derived:
    phys: physics.PhysicsParams
    sensor: physics.SensorParams
    limits: Limits
    nominal_mass_kg: float
    z_auto: tuple[float, float, float]
    """Vertical shaping limits of the auto modes: WPNAV_SPEED_DN, _UP [m/s], WPNAV_ACCEL_Z."""
    z_pilot: tuple[float, float, float]
    """... and of the pilot modes: PILOT_SPEED_DN (or _UP), PILOT_SPEED_UP, PILOT_ACCEL_Z."""
    spin: tuple[float, float, float, float]
    """MOT_SPIN_MIN, MOT_SPIN_MAX, MOT_THST_EXPO, MOT_SPIN_ARM."""
    version: int = -1


class Vehicle:
    """One simulated ArduCopter. Time is simulated seconds since boot, advanced by ``step``."""

    def __init__(
        self,
        params: ParamStore,
        home: Home | None = None,
        seed: int = 0,
        instance: int = 0,
    ) -> None:
        self.params = params
        self.home = home or Home()
        self.ekf_origin = self.home
        ss = np.random.SeedSequence([seed, instance])
        phys_seed, sensor_seed = ss.spawn(2)
        self.rng_physics = np.random.default_rng(phys_seed)
        self.rng_sensor = np.random.default_rng(sensor_seed)
        self.time_s = 0.0
        self.state = physics.State()
        self.armed = False
        self.mode = Mode.STABILIZE
        self.land_complete = True
        self._landed_timer_s = 0.0
        self._disarm_timer_s = 0.0
        self.target = GuidedTarget()
        self.ctrl = PosVelController()
        """Horizontal position/velocity loops (the vertical axis is ``zctl``)."""
        self.zctl = PosControlU()
        """ArduCopter's vertical position controller (AC_PosControl U axis)."""
        self.motors = Motors(params.get("MOT_THST_HOVER"))
        self._hover_written = params.get("MOT_THST_HOVER")
        self._hover_push_s = 0.0
        self._zlim: tuple[float, float, float] | None = None
        self._accel_filter: LowPass2p | None = None
        self.accel_up_meas_m_s2 = 0.0
        """Vertical acceleration as the IMU measures it after INS_ACCEL_FILTER [m/s², up]."""
        self.last_cmd = physics.Command()
        self.outbox: deque[tuple[Severity, str]] = deque(maxlen=64)
        self.counters = Counters()
        self.gcs_last_seen_s: float | None = None
        self.failsafe_gcs = False
        self.rc_throttle_pwm = 1000
        self._rc_override_s: float | None = None
        self._rtl_phase = 0
        self._rtl_alt_m = 0.0
        self.home_ned_m: Vec3 = (0.0, 0.0, 0.0)
        self._frozen: Telemetry | None = None
        self._tm_cache: tuple[float, Telemetry] | None = None
        self._d = self._derive()

    # ------------------------------------------------------------------ parameters
    def _derive(self) -> _Derived:
        p = self.params
        m0 = p.get("SIM_MASS_KG")
        mass = max(m0 * (1.0 + p.get("SIM_MASS_PCT") / 100.0), 1e-3)
        wdir = math.radians(p.get("SIM_WIND_DIR"))
        wspd = p.get("SIM_WIND_SPD")
        # the wind blows *from* SIM_WIND_DIR, so the air moves towards the opposite bearing
        wind = (-wspd * math.cos(wdir), -wspd * math.sin(wdir), 0.0)
        phys = physics.PhysicsParams(
            mass_kg=mass,
            k_f=max(p.get("SIM_KF"), 1e-12),
            rpm_max=max(p.get("SIM_RPM_MAX"), 1.0),
            thrust_tau_s=max(p.get("SIM_ACT_TAU"), 0.0),
            attitude_tau_s=max(p.get("SIM_ATT_TAU"), 0.0),
            drag_lin_n_per_m_s=max(p.get("SIM_DRAG_LIN"), 0.0),
            drag_quad_n_per_m2_s2=max(p.get("SIM_DRAG_QUAD"), 0.0),
            wind_steady_ned_m_s=wind,
            gust_max_m_s=max(p.get("SIM_WIND_GUST"), 0.0),
            gust_tc_s=max(p.get("SIM_WIND_TC"), 0.01),
        )
        sensor = physics.SensorParams(
            pos_noise_m=max(p.get("SIM_POS_NOISE"), 0.0),
            vel_noise_m_s=max(p.get("SIM_VEL_NOISE"), 0.0),
            bias_up_m=p.get("SIM_BIAS_Z"),
        )
        up = p.get("PILOT_SPEED_UP") / 100.0
        dn = p.get("PILOT_SPEED_DN") / 100.0 or up
        limits = Limits(
            speed_xy_m_s=max(p.get("WPNAV_SPEED") / 100.0, 0.1),
            speed_up_m_s=max(p.get("WPNAV_SPEED_UP") / 100.0, 0.1),
            speed_dn_m_s=max(p.get("WPNAV_SPEED_DN") / 100.0, 0.1),
            accel_xy_m_s2=max(p.get("WPNAV_ACCEL") / 100.0, 0.1),
            accel_z_m_s2=max(p.get("WPNAV_ACCEL_Z") / 100.0, 0.5),
            angle_max_rad=math.radians(min(max(p.get("ANGLE_MAX") / 100.0, 10.0), 80.0)),
        )
        self._pilot_up_m_s = max(up, 0.1)
        self._pilot_dn_m_s = max(dn, 0.1)
        self.ctrl.gains = replace(
            self.ctrl.gains,
            kp_pos_xy=p.get("PSC_POSXY_P"),
            kp_vel_xy=p.get("PSC_VELXY_P"),
        )
        self.zctl.configure(
            VerticalGains(
                pos_p=max(p.get("PSC_POSZ_P"), 0.0),
                vel_p=p.get("PSC_VELZ_P"),
                vel_i=p.get("PSC_VELZ_I"),
                vel_d=p.get("PSC_VELZ_D"),
                vel_ff=p.get("PSC_VELZ_FF"),
                vel_imax_cm_s2=p.get("PSC_VELZ_IMAX"),
                vel_flte_hz=p.get("PSC_VELZ_FLTE"),
                vel_fltd_hz=p.get("PSC_VELZ_FLTD"),
                acc_p=p.get("PSC_ACCZ_P"),
                acc_i=p.get("PSC_ACCZ_I"),
                acc_d=p.get("PSC_ACCZ_D"),
                acc_ff=p.get("PSC_ACCZ_FF"),
                acc_imax=p.get("PSC_ACCZ_IMAX"),
                acc_fltt_hz=p.get("PSC_ACCZ_FLTT"),
                acc_flte_hz=p.get("PSC_ACCZ_FLTE"),
                acc_fltd_hz=p.get("PSC_ACCZ_FLTD"),
                acc_pdmx=p.get("PSC_ACCZ_PDMX"),
                jerk_max_m_s3=max(p.get("PSC_JERK_Z"), 0.1),
            )
        )
        self._zlim = None  # re-apply the shaping limits (the jerk cap depends on the gains)
        hover = p.get("MOT_THST_HOVER")
        if hover != self._hover_written:  # a client set it: the autopilot takes the new value
            self.motors.hover = min(max(hover, 0.125), 0.6875)
            self._hover_written = hover
        z_auto = (limits.speed_dn_m_s, limits.speed_up_m_s, limits.accel_z_m_s2)
        z_pilot = (self._pilot_dn_m_s, self._pilot_up_m_s, max(p.get("PILOT_ACCEL_Z") / 100.0, 0.5))
        spin_min = min(max(p.get("MOT_SPIN_MIN"), 0.0), 0.9)
        spin_max = min(max(p.get("MOT_SPIN_MAX"), spin_min + 0.05), 1.0)
        spin = (spin_min, spin_max, p.get("MOT_THST_EXPO"), max(p.get("MOT_SPIN_ARM"), 0.0))
        return _Derived(phys, sensor, limits, max(m0, 1e-3), z_auto, z_pilot, spin, p.version)

    @property
    def derived(self) -> _Derived:
        if self._d.version != self.params.version:
            self._d = self._derive()
        return self._d

    @property
    def sysid(self) -> int:
        return int(self.params.get("MAV_SYSID"))

    # ------------------------------------------------------------------ status
    def send_text(self, severity: Severity, text: str) -> None:
        self.outbox.append((severity, text[:50]))

    @property
    def ekf_ready(self) -> bool:
        return self.time_s >= self.params.get("SIM_ARM_DELAY")

    @property
    def ekf_flags(self) -> int:
        """EKF_STATUS_REPORT flags: attitude only while initialising, full solution when ready."""
        if not self.ekf_ready:
            return 0x001 | 0x080 | (0x400 if self.time_s < 1.0 else 0)
        return 0x001 | 0x002 | 0x004 | 0x008 | 0x010 | 0x020 | 0x100 | 0x200

    @property
    def system_status(self) -> SystemStatus:
        if self.time_s < 1.0:
            return SystemStatus.BOOT
        if self.failsafe_gcs:
            return SystemStatus.CRITICAL
        return SystemStatus.ACTIVE if self.armed else SystemStatus.STANDBY

    @property
    def flying(self) -> bool:
        return self.armed and not self.land_complete

    # ------------------------------------------------------------------ commands
    def set_mode(self, mode_number: int) -> Result:
        try:
            mode = Mode(mode_number)
        except ValueError:
            self.send_text(Severity.WARNING, f"Mode change failed: unknown mode {mode_number}")
            return Result.FAILED
        if mode == self.mode:
            return Result.ACCEPTED
        ignore_checks = not self.armed
        if not ignore_checks and mode in MODES_REQUIRING_POSITION and not self.ekf_ready:
            self.send_text(Severity.WARNING, f"Mode change failed: {mode.name} requires position")
            return Result.FAILED
        if mode == Mode.AUTO and not ignore_checks:
            self.send_text(Severity.WARNING, "Mode change failed: AUTO requires a mission")
            return Result.FAILED
        self._enter_mode(mode)
        return Result.ACCEPTED

    def _init_z(self, throttle: float | None = None) -> None:
        """AC_PosControl::init_U_controller at the vehicle's state: a flight mode or a GUIDED
        sub-mode starts (ModeGuided::pva_control_start), or a takeoff begins. ``throttle``
        is the throttle to continue from (default: the last one asked for)."""
        s = self.state
        thr = self.zctl.throttle_in if throttle is None else throttle
        self.zctl.init(
            s.altitude_m, -s.vel_ned_m_s[2], self.accel_up_meas_m_s2, thr, self.motors.hover
        )

    def _enter_mode(self, mode: Mode) -> None:
        self.mode = mode
        s = self.state
        self.ctrl.reset(s.pos_ned_m, s.vel_ned_m_s)
        self._init_z()
        self.target = GuidedTarget(updated_s=self.time_s)
        if mode == Mode.GUIDED:
            self._guided_hold()
        elif mode == Mode.RTL:
            self._rtl_phase = 0
            self._rtl_alt_m = max(self.params.get("RTL_ALT") / 100.0, s.altitude_m)

    def _guided_hold(self) -> None:
        """ArduCopter's ModeGuided::init(true): stop where we are and hold."""
        s = self.state
        self.target = GuidedTarget(
            kind=TargetKind.VEL, vel_ned_m_s=(0.0, 0.0, 0.0), updated_s=self.time_s, timed_out=True
        )
        self.ctrl.reset(s.pos_ned_m, s.vel_ned_m_s)
        self._init_z()

    def _prearm_failure(self) -> str | None:
        if self.params.get("ARMING_CHECK") == 0:
            return None
        if not self.ekf_ready:
            if self.mode in MODES_REQUIRING_POSITION:
                return "PreArm: Need Position Estimate"
            return "PreArm: EKF attitude is bad"
        return None

    def arm(self, force: bool = False) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if self.mode not in MODES_ALLOWING_ARMING:
            self.send_text(Severity.CRITICAL, "Arm: Mode not armable")
            return Result.FAILED
        if not force:
            failure = self._prearm_failure()
            if failure is not None:
                self.send_text(Severity.CRITICAL, failure)
                return Result.FAILED
        self.armed = True
        self.land_complete = True
        self._disarm_timer_s = 0.0
        self.home_ned_m = self.state.pos_ned_m
        self.ctrl.reset(self.state.pos_ned_m, self.state.vel_ned_m_s, keep_integrator=False)
        self.motors.reset(0.0)
        self._init_z(throttle=0.0)
        if self.mode == Mode.GUIDED:
            self._guided_hold()
        return Result.ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not force and not self.land_complete:
            self.send_text(Severity.CRITICAL, "Disarm: vehicle is flying")
            return Result.FAILED
        self.armed = False
        self.land_complete = self.state.on_ground
        self.motors.reset(0.0)
        # AP_MotorsMulticopter::save_params_on_disarm: a learned hover throttle is kept
        if int(self.params.get("MOT_HOVER_LEARN")) == 2:
            self.params.set("MOT_THST_HOVER", self.motors.hover)
            self._hover_written = self.params.get("MOT_THST_HOVER")
        if reason:
            self.send_text(Severity.INFO, f"Disarming motors: {reason}")
        return Result.ACCEPTED

    def command_arm_disarm(self, param1: float, param2: float) -> Result:
        if param1 == 1.0:
            return self.arm(force=param2 == FORCE_ARM_MAGIC)
        if param1 == 0.0:
            return self.disarm(force=param2 == FORCE_DISARM_MAGIC)
        return Result.UNSUPPORTED

    def takeoff(self, alt_m: float) -> Result:
        """NAV_TAKEOFF to ``alt_m`` above home."""
        if not math.isfinite(alt_m):
            return Result.DENIED
        if not self.armed or not self.land_complete or self.mode not in MODES_WITH_TAKEOFF:
            return Result.FAILED
        if alt_m <= self.state.altitude_m:
            return Result.FAILED
        self.land_complete = False
        self._landed_timer_s = 0.0
        s = self.state
        self.ctrl.reset(s.pos_ned_m, (0.0, 0.0, 0.0))
        # the motors are spooled up to the hover throttle as the climb starts (the mock skips
        # ArduCopter's spool-up sequence)
        self._init_z(throttle=self.motors.hover)
        home_d = self.home_ned_m[2]
        self.target = GuidedTarget(
            kind=TargetKind.TAKEOFF,
            pos_ned_m=(s.pos_ned_m[0], s.pos_ned_m[1], home_d - alt_m),
            updated_s=self.time_s,
        )
        return Result.ACCEPTED

    def land(self) -> Result:
        return self.set_mode(Mode.LAND)

    def rtl(self) -> Result:
        return self.set_mode(Mode.RTL)

    def gcs_heartbeat(self, sysid: int) -> None:
        """A HEARTBEAT from ``sysid``: only MAV_GCS_SYSID's keep the GCS failsafe quiet
        (GCS_MAVLINK::handle_heartbeat → sysid_gcs_last_seen, GCS_Common.cpp)."""
        if sysid == int(self.params.get("MAV_GCS_SYSID")):
            self.gcs_last_seen_s = self.time_s

    def rc_override(self, throttle_pwm: int) -> None:
        """RC_CHANNELS_OVERRIDE for channel 3 (0 releases, 65535 ignores)."""
        if throttle_pwm == 0:
            self._rc_override_s = None
            self.rc_throttle_pwm = 1000
        elif 800 <= throttle_pwm <= 2200:
            self.rc_throttle_pwm = throttle_pwm
            self._rc_override_s = self.time_s

    # ------------------------------------------------------------------ GUIDED targets
    def _count(self, outcome: TargetOutcome) -> TargetOutcome:
        c = self.counters
        if outcome == TargetOutcome.ACCEPTED:
            c.targets_accepted += 1
        elif outcome == TargetOutcome.IGNORED_NOT_GUIDED:
            c.targets_ignored_not_guided += 1
        elif outcome == TargetOutcome.REJECTED_NONFINITE:
            c.targets_rejected_nonfinite += 1
        elif outcome == TargetOutcome.REJECTED_FRAME:
            c.targets_rejected_frame += 1
        elif outcome == TargetOutcome.REJECTED_MASK:
            c.targets_rejected_mask += 1
        else:
            c.targets_rejected_absurd += 1
        return outcome

    def set_position_target(
        self,
        frame: int,
        type_mask: int,
        pos: Vec3,
        vel: Vec3,
        acc: Vec3,
        yaw: float,
        yaw_rate: float,
        global_pos: bool = False,
    ) -> TargetOutcome:
        """SET_POSITION_TARGET_LOCAL_NED (or, with ``global_pos``, the already-converted
        GLOBAL_INT variant whose ``pos`` is local NED)."""
        if self.mode != Mode.GUIDED:
            return self._count(TargetOutcome.IGNORED_NOT_GUIDED)
        pos_ignore = bool(type_mask & MASK_POS)
        vel_ignore = bool(type_mask & MASK_VEL)
        acc_ignore = bool(type_mask & MASK_ACC)
        yaw_ignore = bool(type_mask & MASK_YAW)
        rate_ignore = bool(type_mask & MASK_YAW_RATE)
        used: list[float] = []
        if not pos_ignore:
            used += pos
        if not vel_ignore:
            used += vel
        if not acc_ignore:
            used += acc
        if not yaw_ignore:
            used.append(yaw)
        if not rate_ignore:
            used.append(yaw_rate)
        if not _finite(*used):
            return self._count(TargetOutcome.REJECTED_NONFINITE)
        if not global_pos and frame not in LOCAL_FRAMES:
            self._guided_hold()
            return self._count(TargetOutcome.REJECTED_FRAME)
        if (type_mask & MASK_FORCE) and not acc_ignore:
            return self._count(TargetOutcome.REJECTED_MASK)
        if not pos_ignore and max(abs(x) for x in pos) > ABSURD_POSITION_M:
            return self._count(TargetOutcome.REJECTED_ABSURD)
        s = self.state
        body = not global_pos and frame in (Frame.BODY_NED, Frame.BODY_OFFSET_NED)
        if body:
            pn, pe = _rot_body_to_ned(pos[0], pos[1], s.yaw_rad)
            pos = (pn, pe, pos[2])
            vn, ve = _rot_body_to_ned(vel[0], vel[1], s.yaw_rad)
            vel = (vn, ve, vel[2])
            an, ae = _rot_body_to_ned(acc[0], acc[1], s.yaw_rad)
            acc = (an, ae, acc[2])
        if not global_pos and frame in (
            Frame.LOCAL_OFFSET_NED,
            Frame.BODY_NED,
            Frame.BODY_OFFSET_NED,
        ):
            p0 = s.pos_ned_m
            pos = (pos[0] + p0[0], pos[1] + p0[1], pos[2] + p0[2])
        if not pos_ignore and not vel_ignore:
            kind = TargetKind.POSVEL
        elif pos_ignore and not vel_ignore:
            kind = TargetKind.VEL
        elif pos_ignore and vel_ignore and not acc_ignore:
            kind = TargetKind.ACCEL
        elif not pos_ignore and vel_ignore and acc_ignore:
            kind = TargetKind.POS
        else:
            self._guided_hold()
            return self._count(TargetOutcome.REJECTED_MASK)
        yaw_t: float | None = self.target.yaw_rad
        if not yaw_ignore:
            yaw_t = yaw + (s.yaw_rad if body else 0.0)
        prev_kind = self.target.kind
        self.target = GuidedTarget(
            kind=kind,
            pos_ned_m=pos if not pos_ignore else (0.0, 0.0, 0.0),
            vel_ned_m_s=vel if not vel_ignore else (0.0, 0.0, 0.0),
            accel_ned_m_s2=acc if not acc_ignore else (0.0, 0.0, 0.0),
            yaw_rad=yaw_t,
            yaw_rate_rad_s=0.0 if rate_ignore else yaw_rate,
            updated_s=self.time_s,
        )
        if prev_kind != kind:
            # a new sub-mode: ModeGuided::*_control_start → pva_control_start → init_U_controller
            # (a timed-out acceleration target is still the Accel sub-mode: no restart)
            self.ctrl.reset(s.pos_ned_m, s.vel_ned_m_s)
            self._init_z()
        return self._count(TargetOutcome.ACCEPTED)

    def global_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> Vec3:
        """Local NED [m] of a global position; relative/terrain frames are above home."""
        o = self.ekf_origin
        n = math.radians(lat_deg - o.lat_deg) * EARTH_RADIUS_M
        e = math.radians(lon_deg - o.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg))
        if frame in (Frame.GLOBAL, Frame.GLOBAL_INT):
            d = -(alt_m - o.alt_m)
        else:
            d = self.home_ned_m[2] - alt_m
        return (n, e, d)

    def ned_to_global(self, ned: Vec3) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of a local NED position."""
        o = self.ekf_origin
        lat = o.lat_deg + math.degrees(ned[0] / EARTH_RADIUS_M)
        lon = o.lon_deg + math.degrees(
            ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg)))
        )
        return lat, lon, o.alt_m - ned[2]

    def set_position_target_global(
        self,
        frame: int,
        type_mask: int,
        lat_int: int,
        lon_int: int,
        alt_m: float,
        vel: Vec3,
        acc: Vec3,
        yaw: float,
        yaw_rate: float,
    ) -> TargetOutcome:
        """SET_POSITION_TARGET_GLOBAL_INT (lat/lon in degE7)."""
        if self.mode != Mode.GUIDED:
            return self._count(TargetOutcome.IGNORED_NOT_GUIDED)
        if frame not in GLOBAL_FRAMES:
            self._guided_hold()
            return self._count(TargetOutcome.REJECTED_FRAME)
        pos: Vec3 = (0.0, 0.0, 0.0)
        if not type_mask & MASK_POS:
            if not math.isfinite(alt_m):
                return self._count(TargetOutcome.REJECTED_NONFINITE)
            if abs(lat_int) > 900_000_000 or abs(lon_int) > 1_800_000_000:
                self._guided_hold()
                return self._count(TargetOutcome.REJECTED_ABSURD)
            pos = self.global_to_ned(lat_int * 1e-7, lon_int * 1e-7, alt_m, frame)
        return self.set_position_target(
            Frame.LOCAL_NED, type_mask, pos, vel, acc, yaw, yaw_rate, global_pos=True
        )

    def set_attitude_target(
        self,
        type_mask: int,
        q: tuple[float, float, float, float],
        body_yaw_rate: float,
        thrust: float,
    ) -> TargetOutcome:
        """SET_ATTITUDE_TARGET: quaternion attitude with thrust (or climb rate, GUID_OPTIONS)."""
        if self.mode != Mode.GUIDED:
            return self._count(TargetOutcome.IGNORED_NOT_GUIDED)
        if type_mask & ATT_MASK_THROTTLE:
            return self._count(TargetOutcome.REJECTED_MASK)
        att_ignore = bool(type_mask & ATT_MASK_ATTITUDE)
        rate_ignore = bool(type_mask & ATT_MASK_YAW_RATE)
        used = [thrust] + ([] if att_ignore else list(q)) + ([] if rate_ignore else [body_yaw_rate])
        if not _finite(*used):
            return self._count(TargetOutcome.REJECTED_NONFINITE)
        if att_ignore and rate_ignore:
            return self._count(TargetOutcome.REJECTED_MASK)
        s = self.state
        roll, pitch, yaw = 0.0, 0.0, s.yaw_rad
        if not att_ignore:
            norm = math.sqrt(sum(x * x for x in q))
            if norm < 1e-6:
                return self._count(TargetOutcome.REJECTED_ABSURD)
            roll, pitch, yaw = quaternion_to_euler(
                (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
            )
        prev_kind = self.target.kind
        use_thrust = bool(int(self.params.get("GUID_OPTIONS")) & 8)
        self.target = GuidedTarget(
            kind=TargetKind.ANGLE,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            yaw_rate_rad_s=0.0 if rate_ignore else body_yaw_rate,
            thrust=min(max(thrust, -1.0), 1.0),
            use_thrust=use_thrust,
            updated_s=self.time_s,
        )
        if prev_kind != TargetKind.ANGLE:
            self.ctrl.reset(s.pos_ned_m, s.vel_ned_m_s)
            self._init_z()
        return self._count(TargetOutcome.ACCEPTED)

    # ------------------------------------------------------------------ simulation
    def _pilot_climb_m_s(self) -> float:
        """Climb rate [m/s, up-positive] from the throttle stick (1000..2000 us, 10% deadzone)."""
        x = (self.rc_throttle_pwm - 1000) / 1000.0
        if x > 0.6:
            return min((x - 0.6) / 0.4, 1.0) * self._pilot_up_m_s
        if x < 0.4:
            return -min((0.4 - x) / 0.4, 1.0) * self._pilot_dn_m_s
        return 0.0

    def _update_timers(self, dt: float) -> None:
        if (
            self._rc_override_s is not None
            and self.time_s - self._rc_override_s > RC_OVERRIDE_TIMEOUT_S
        ):
            self._rc_override_s = None
            self.rc_throttle_pwm = 1000
        t = self.target
        if (
            self.mode == Mode.GUIDED
            and t.kind in (TargetKind.VEL, TargetKind.ACCEL, TargetKind.ANGLE, TargetKind.POSVEL)
            and not t.timed_out
            and self.time_s - t.updated_s > max(self.params.get("GUID_TIMEOUT"), 0.1)
        ):
            self.counters.guided_timeouts += 1
            t.timed_out = True
            s = self.state
            if t.kind == TargetKind.POSVEL:
                t.kind = TargetKind.POS  # position persists; velocity/accel feed-forward drop
            elif t.kind == TargetKind.ANGLE:
                # ModeGuided::angle_control_run: level, zero climb rate; a thrust target
                # becomes a climb-rate one on a freshly started vertical controller
                t.roll_rad = t.pitch_rad = 0.0
                t.yaw_rate_rad_s = 0.0
                t.thrust = 0.5
                if t.use_thrust:
                    t.use_thrust = False
                    self._init_z()
            elif t.kind == TargetKind.ACCEL:
                # ModeGuided::accel_control_run: velocity and acceleration go to zero through
                # input_vel_accel_U (braking at WPNAV_ACCEL_Z), still in the Accel sub-mode
                t.accel_ned_m_s2 = (0.0, 0.0, 0.0)
                t.yaw_rate_rad_s = 0.0
                self.ctrl.reset(s.pos_ned_m, s.vel_ned_m_s)
            else:
                t.kind = TargetKind.VEL  # brake to a hover, then hold
                t.vel_ned_m_s = (0.0, 0.0, 0.0)
                t.accel_ned_m_s2 = (0.0, 0.0, 0.0)
                t.yaw_rate_rad_s = 0.0
        self._check_gcs_failsafe()

    def _check_gcs_failsafe(self) -> None:
        p = self.params
        if p.get("FS_GCS_ENABLE") == 0 or self.gcs_last_seen_s is None:
            if self.failsafe_gcs:
                self.failsafe_gcs = False
            return
        silent = self.time_s - self.gcs_last_seen_s
        timeout = max(p.get("FS_GCS_TIMEOUT"), 0.0)
        if silent < timeout and self.failsafe_gcs:
            self.failsafe_gcs = False
            self.send_text(Severity.WARNING, "GCS Failsafe Cleared")
        elif silent > timeout and not self.failsafe_gcs:
            self.failsafe_gcs = True
            self.counters.gcs_failsafes += 1
            self._gcs_failsafe_action(int(p.get("FS_GCS_ENABLE")), int(p.get("FS_OPTIONS")))

    def _gcs_failsafe_action(self, fs: int, options: int) -> None:
        if not self.armed:
            return
        if self.land_complete:
            self.disarm(force=True, reason="GCS failsafe")
            return
        if self.mode == Mode.LAND and options & 8:
            self.send_text(Severity.WARNING, "GCS Failsafe - Continuing Landing")
            return
        if self.mode in PILOT_MODES and options & 16:
            self.send_text(Severity.WARNING, "GCS Failsafe - Continuing Pilot Control")
            return
        if fs in (4, 5):
            self.send_text(Severity.WARNING, "GCS Failsafe On: LAND")
            self._enter_mode(Mode.LAND)
        else:
            self.send_text(Severity.WARNING, "GCS Failsafe On: RTL")
            self._enter_mode(Mode.RTL if self.ekf_ready else Mode.LAND)

    def _flight_command(self, dt: float) -> tuple[physics.Command, bool]:
        """Inner-loop command for this step and whether the vehicle is trying to descend.

        Each mode gives the horizontal loops (``ctrl``, north/east only) their target and the
        vertical controller (``zctl``, ArduCopter's U axis) its input; the throttle comes
        from ``zctl`` (or straight from the stick / a thrust target) and goes through the
        motors' throttle path to the rotors."""
        d = self.derived
        s = self.state
        pos, vel = s.pos_ned_m, s.vel_ned_m_s
        lim = d.limits
        zc = self.zctl
        xy = (True, True, False)
        yaw_cmd = s.yaw_rad
        mode = self.mode
        t = self.target
        zlim = d.z_pilot if mode in (Mode.LOITER, Mode.ALT_HOLD) else d.z_auto
        if zlim != self._zlim:
            zc.set_limits(*zlim)
            self._zlim = zlim
        accel_ne = (0.0, 0.0)
        attitude: tuple[float, float] | None = None
        throttle: float | None = None  # a throttle not from zctl (stick, thrust target)

        def hold_xy() -> tuple[float, float]:
            a = self.ctrl.update(dt, pos, vel, lim, vel_target=(0.0, 0.0, 0.0), axes=xy)
            return a[0], a[1]

        def to_xy(target: Vec3) -> tuple[float, float]:
            a = self.ctrl.update(dt, pos, vel, lim, pos_target=target, axes=xy)
            return a[0], a[1]

        if mode in (Mode.LOITER, Mode.ALT_HOLD) and t.kind == TargetKind.TAKEOFF:
            # pilot-mode takeoff: climb to the altitude, then the stick has the vehicle again
            accel_ne = to_xy(t.pos_ned_m)
            zc.input_pos(-t.pos_ned_m[2], dt)
            if abs(pos[2] - t.pos_ned_m[2]) < 0.1:
                t.kind = TargetKind.HOLD
        elif mode == Mode.GUIDED:
            if t.yaw_rad is not None:
                yaw_cmd = t.yaw_rad
            if t.yaw_rate_rad_s != 0.0:
                t.yaw_rad = (
                    t.yaw_rad if t.yaw_rad is not None else s.yaw_rad
                ) + t.yaw_rate_rad_s * dt
                yaw_cmd = t.yaw_rad
            if t.kind in (TargetKind.TAKEOFF, TargetKind.POS):
                accel_ne = to_xy(t.pos_ned_m)
                zc.input_pos(-t.pos_ned_m[2], dt)
                if t.kind == TargetKind.TAKEOFF and abs(pos[2] - t.pos_ned_m[2]) < 0.1:
                    t.kind = TargetKind.POS
            elif t.kind == TargetKind.POSVEL:
                a = self.ctrl.update(
                    dt, pos, vel, lim, t.pos_ned_m, t.vel_ned_m_s, t.accel_ned_m_s2, axes=xy
                )
                accel_ne = (a[0], a[1])
                zc.input_pos_vel_accel(-t.pos_ned_m[2], -t.vel_ned_m_s[2], -t.accel_ned_m_s2[2], dt)
                # input_pos_vel_accel_* move the client's target on with its own velocity and
                # acceleration until the next message (ModeGuided::posvelaccel_control_run)
                t.pos_ned_m = _propagate(t.pos_ned_m, t.vel_ned_m_s, t.accel_ned_m_s2, dt)
                t.vel_ned_m_s = _propagate(t.vel_ned_m_s, t.accel_ned_m_s2, None, dt)
            elif t.kind == TargetKind.VEL:
                a = self.ctrl.update(
                    dt, pos, vel, lim, vel_target=t.vel_ned_m_s, accel_ff=t.accel_ned_m_s2, axes=xy
                )
                accel_ne = (a[0], a[1])
                zc.input_vel_accel(-t.vel_ned_m_s[2], -t.accel_ned_m_s2[2], dt)
                # input_vel_accel_*: the target velocity integrates the target acceleration
                t.vel_ned_m_s = _propagate(t.vel_ned_m_s, t.accel_ned_m_s2, None, dt)
            elif t.kind == TargetKind.ACCEL:
                if t.timed_out:
                    accel_ne = hold_xy()
                    zc.input_vel_accel(0.0, 0.0, dt)
                else:
                    self.ctrl.reset(pos, vel)
                    accel_ne = (t.accel_ned_m_s2[0], t.accel_ned_m_s2[1])
                    zc.input_accel(-t.accel_ned_m_s2[2], dt)
            elif t.kind == TargetKind.ANGLE:
                self.ctrl.reset(pos, vel)
                attitude = (
                    max(min(t.roll_rad, lim.angle_max_rad), -lim.angle_max_rad),
                    max(min(t.pitch_rad, lim.angle_max_rad), -lim.angle_max_rad),
                )
                if t.use_thrust:
                    throttle = max(t.thrust, 0.0)
                else:
                    climb = (t.thrust - 0.5) * 2.0
                    climb *= self._pilot_up_m_s if climb > 0 else self._pilot_dn_m_s
                    zc.input_vel_accel(climb, 0.0, dt)
            else:
                accel_ne = hold_xy()
                zc.input_vel_accel(0.0, 0.0, dt)
        elif mode == Mode.LAND or (mode == Mode.RTL and self._rtl_phase >= 2):
            alt = s.altitude_m
            speed = self.params.get("LAND_SPEED") / 100.0
            if alt > self.params.get("LAND_ALT_LOW") / 100.0:
                speed = self.params.get("LAND_SPEED_HIGH") / 100.0 or lim.speed_dn_m_s
            accel_ne = hold_xy()
            zc.input_vel_accel(-max(speed, 0.1), 0.0, dt)  # land_at_climb_rate_m
        elif mode == Mode.RTL:
            accel_ne = self._rtl_step(dt)
        elif mode in (Mode.BRAKE, Mode.AUTO):
            accel_ne = hold_xy()
            zc.input_vel_accel(0.0, 0.0, dt)
        elif mode in (Mode.LOITER, Mode.ALT_HOLD):
            climb = self._pilot_climb_m_s()
            if mode == Mode.LOITER:
                accel_ne = hold_xy()
            else:
                self.ctrl.reset(pos, vel)
            zc.input_vel_accel(climb, 0.0, dt)  # set_pos_target_U_from_climb_rate_m
        else:  # STABILIZE: throttle from the stick (mid-stick = hover), level attitude
            self.ctrl.reset(pos, vel)
            stick = min(max((self.rc_throttle_pwm - 1000) / 1000.0, 0.0), 1.0)
            throttle = pilot_desired_throttle(stick, self.motors.hover)
        g = d.phys.gravity_m_s2
        if attitude is None:
            roll, pitch = lean_angles(accel_ne, yaw_cmd, g, lim.angle_max_rad)
        else:
            roll, pitch = attitude
        if throttle is None:
            m = self.motors
            thr = zc.update(
                s.altitude_m,
                -vel[2],
                self.accel_up_meas_m_s2,
                m.hover,
                m.limit_lower,
                m.limit_upper,
                dt,
            )
            cutoff = THROTTLE_CUTOFF_HZ
            descending = not zc.climbing_demand
        else:
            # manual throttle (PILOT_THR_FILT 0: not filtered); later auto modes start from it
            thr = throttle
            zc.throttle_in = thr
            cutoff = 0.0
            descending = thr * d.phys.thrust_max_n < d.nominal_mass_kg * g
        self.motors.set_throttle(throttle_boosted(thr, roll, pitch), cutoff)
        out = self.motors.output(dt)
        spin_min, spin_max, expo, _ = d.spin
        thrust = physics.rotor_thrust(thrust_to_actuator(out, spin_min, spin_max, expo), d.phys)
        cmd = physics.Command(thrust_n=thrust, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw_cmd)
        return cmd, descending

    def _rtl_step(self, dt: float) -> tuple[float, float]:
        """RTL's climb and return legs: the vertical target is the return altitude; returns
        the horizontal acceleration demand [m/s², north, east]."""
        s = self.state
        lim = self.derived.limits
        home = self.home_ned_m
        self.zctl.input_pos(-(home[2] - self._rtl_alt_m), dt)
        if self._rtl_phase == 0:
            tgt = (s.pos_ned_m[0], s.pos_ned_m[1], home[2] - self._rtl_alt_m)
            if abs(s.pos_ned_m[2] - tgt[2]) < 0.2:
                self._rtl_phase = 1
        else:
            rtl_speed = self.params.get("RTL_SPEED") / 100.0
            if rtl_speed > 0:
                lim = replace(lim, speed_xy_m_s=rtl_speed)
            tgt = (home[0], home[1], home[2] - self._rtl_alt_m)
            if math.hypot(s.pos_ned_m[0] - home[0], s.pos_ned_m[1] - home[1]) < 0.3:
                self._rtl_phase = 2
        a = self.ctrl.update(
            dt, s.pos_ned_m, s.vel_ned_m_s, lim, pos_target=tgt, axes=(True, True, False)
        )
        return a[0], a[1]

    def _measure_accel(self, dt: float) -> None:
        """The IMU's vertical acceleration (gravity removed) after INS_ACCEL_FILTER's
        second-order low-pass, as AC_PosControl::get_measured_accel_U_mss reads it."""
        f = self._accel_filter
        cutoff = self.params.get("INS_ACCEL_FILTER")
        if f is None or abs(f.sample_hz - 1.0 / dt) > 1e-6 or f.cutoff_hz != cutoff:
            f = self._accel_filter = LowPass2p(1.0 / dt, cutoff)
            f.reset(-self.state.accel_ned_m_s2[2])
        self.accel_up_meas_m_s2 = f.apply(-self.state.accel_ned_m_s2[2])

    def _learn_hover(self, dt: float, manual_throttle: bool) -> None:
        """Copter::update_throttle_hover: learn in a level, steady hover of an auto-throttle
        mode (desired climb rate exactly zero, |vz| < 0.6 m/s, roll and pitch < 5°); the live
        value is what MOT_THST_HOVER reads (saved on disarm when MOT_HOVER_LEARN = 2)."""
        learn = int(self.params.get("MOT_HOVER_LEARN"))
        s = self.state
        if (
            learn == 0
            or manual_throttle
            or not is_zero(self.zctl.vel_desired * 100.0)
            or abs(s.vel_ned_m_s[2]) >= 0.6
            or abs(s.roll_rad) >= math.radians(5)
            or abs(s.pitch_rad) >= math.radians(5)
            or self.motors.throttle <= 0.0
        ):
            return
        self.motors.learn_hover(dt)
        if self.time_s - self._hover_push_s >= 1.0:
            self._hover_push_s = self.time_s
            if abs(self.motors.hover - self._hover_written) > 1e-6:
                self.params.set_volatile("MOT_THST_HOVER", self.motors.hover)
                self._hover_written = self.params.get("MOT_THST_HOVER")

    def step(self, dt: float) -> None:
        """Advance autopilot and airframe by ``dt`` simulated seconds."""
        self.time_s += dt
        self._update_timers(dt)
        d = self.derived
        manual = True
        if not self.armed:
            cmd = physics.Command(yaw_rad=self.state.yaw_rad)
            descending = True
        elif self.land_complete:
            # ground handling: motors at MOT_SPIN_ARM (no lift); pilot modes lift off with the
            # stick above mid
            self.motors.reset(0.0)
            self.zctl.throttle_in = 0.0
            thrust = physics.rotor_thrust(d.spin[3], d.phys)
            cmd = physics.Command(thrust_n=thrust, yaw_rad=self.state.yaw_rad)
            descending = True
            if self.mode in PILOT_MODES and self.rc_throttle_pwm > 1600:
                self.land_complete = False
                self._init_z(throttle=self.motors.hover)
            self._disarm_timer_s += dt
            delay = self.params.get("DISARM_DELAY")
            if self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase >= 2):
                self.disarm(force=True, reason="landed")
            elif delay > 0 and self._disarm_timer_s >= delay:
                self.disarm(force=True, reason="auto-disarm")
        else:
            self._disarm_timer_s = 0.0
            cmd, descending = self._flight_command(dt)
            t = self.target
            manual = self.mode == Mode.STABILIZE or (
                self.mode == Mode.GUIDED and t.kind == TargetKind.ANGLE and t.use_thrust
            )
        self.last_cmd = cmd
        self.state = physics.step(self.state, cmd, d.phys, dt, self.rng_physics)
        self._measure_accel(dt)
        if self.armed and not self.land_complete:
            self._learn_hover(dt, manual)
        # land detector: on the ground and not pushing up for LAND_DETECT_S
        if self.armed and not self.land_complete:
            if self.state.on_ground and descending and self.target.kind != TargetKind.TAKEOFF:
                self._landed_timer_s += dt
                if self._landed_timer_s >= LAND_DETECT_S:
                    self.land_complete = True
                    self._disarm_timer_s = 0.0
            else:
                self._landed_timer_s = 0.0
        elif not self.armed:
            self.land_complete = True

    # ------------------------------------------------------------------ telemetry
    def telemetry(self) -> Telemetry:
        """The vehicle's reported state; constant values (but live time) while SIM_TELEM_FRZ."""
        ms = int(self.time_s * 1000.0)
        freeze = bool(self.params.get("SIM_TELEM_FRZ"))
        if freeze and self._frozen is not None:
            return replace(self._frozen, time_boot_ms=ms)
        if self._tm_cache is not None and self._tm_cache[0] == self.time_s:
            tm = self._tm_cache[1]  # one sensor sample per step, shared by all messages
        else:
            d = self.derived
            pos, vel = physics.measure(self.state, d.sensor, self.rng_sensor)
            s = self.state
            tm = Telemetry(
                time_boot_ms=ms,
                pos_ned_m=pos,
                vel_ned_m_s=vel,
                roll_rad=s.roll_rad,
                pitch_rad=s.pitch_rad,
                yaw_rad=s.yaw_rad,
                thrust_frac=s.thrust_n / d.phys.thrust_max_n,
                rpm=physics.omega_from_thrust(s.thrust_n, d.phys.k_f) / physics.RPM_TO_RAD_S,
            )
            self._tm_cache = (self.time_s, tm)
        self._frozen = tm if freeze else None
        return tm
