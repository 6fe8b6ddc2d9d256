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
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from sitl_mock import physics
from sitl_mock.arming import FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC, Arming
from sitl_mock.derived import Derived, derive
from sitl_mock.failsafe import GcsFailsafe, Transition, gcs_failsafe_response
from sitl_mock.flight_control import FlightControl
from sitl_mock.modes import MODES_REQUIRING_POSITION, Mode
from sitl_mock.params import ParamStore
from sitl_mock.rc import RcThrottle
from sitl_mock.sensors import Sensors, Telemetry
from sitl_mock.setpoints import (
    Frame,
    GuidedTarget,
    Home,
    Lapse,
    Rejected,
    TargetKind,
    TargetOutcome,
    Vec3,
    decode_attitude_target,
    decode_global_position,
    decode_position_target,
    expires,
    global_to_ned,
    ned_to_global,
    time_out,
)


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

    def count(self, outcome: TargetOutcome) -> TargetOutcome:
        """One more target message with ``outcome``; returns it."""
        name = _OUTCOME_COUNTER[outcome]
        setattr(self, name, getattr(self, name) + 1)
        return outcome


_OUTCOME_COUNTER = {
    TargetOutcome.ACCEPTED: "targets_accepted",
    TargetOutcome.IGNORED_NOT_GUIDED: "targets_ignored_not_guided",
    TargetOutcome.REJECTED_NONFINITE: "targets_rejected_nonfinite",
    TargetOutcome.REJECTED_FRAME: "targets_rejected_frame",
    TargetOutcome.REJECTED_MASK: "targets_rejected_mask",
    TargetOutcome.REJECTED_ABSURD: "targets_rejected_absurd",
}


class Vehicle:
    """One simulated ArduCopter. Time is simulated seconds since boot, advanced by ``step``.

    It owns its parts and runs them in ArduCopter's order each step: timers (GUID_TIMEOUT, RC
    override, GCS failsafe), the loops from mode to rotors (:class:`FlightControl`), the
    airframe (:mod:`physics`), the IMU, hover learning and the land detector (:class:`Arming`).
    Targets are decoded by :mod:`sitl_mock.setpoints`, parameters by :mod:`sitl_mock.derived`;
    here they are applied."""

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
        self.sensors = Sensors(np.random.default_rng(sensor_seed))
        self.time_s = 0.0
        self.state = physics.State()
        self.arming = Arming(params)
        self.mode = Mode.STABILIZE
        self.target = GuidedTarget()
        self.loops = FlightControl(params, self.sensors)
        self.ctrl = self.loops.ctrl
        self.zctl = self.loops.zctl
        self.modes = self.loops.modes
        self.propulsion = self.loops.propulsion
        self.motors = self.loops.motors
        self.last_cmd = physics.Command()
        self.outbox: deque[tuple[Severity, str]] = deque(maxlen=64)
        self.counters = Counters()
        self.gcs = GcsFailsafe()
        self.rc = RcThrottle()
        self.home_ned_m: Vec3 = (0.0, 0.0, 0.0)
        self._d = self._derive()

    # ------------------------------------------------------------------ parameters
    def _derive(self) -> Derived:
        """The parameters' values, and the gains handed to the loops that hold them."""
        d = derive(self.params)
        self.loops.configure(d)
        return d

    @property
    def derived(self) -> Derived:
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
    def armed(self) -> bool:
        return self.arming.armed

    @property
    def land_complete(self) -> bool:
        """ArduCopter's ap.land_complete: on the ground, by the land detector."""
        return self.arming.land_complete

    @property
    def flying(self) -> bool:
        return self.armed and not self.land_complete

    @property
    def accel_up_meas_m_s2(self) -> float:
        """Vertical acceleration as the IMU measures it after INS_ACCEL_FILTER [m/s², up]."""
        return self.sensors.accel_up_m_s2

    @property
    def failsafe_gcs(self) -> bool:
        return self.gcs.active

    @property
    def gcs_last_seen_s(self) -> float | None:
        return self.gcs.last_seen_s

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

    def _enter_mode(self, mode: Mode) -> None:
        self.mode = mode
        s = self.state
        self.loops.restart(s)
        self.target = GuidedTarget(updated_s=self.time_s)
        if mode == Mode.GUIDED:
            self._guided_hold()
        self.modes.enter(mode, s.altitude_m)

    def _guided_hold(self) -> None:
        """ArduCopter's ModeGuided::init(true): stop where we are and hold."""
        s = self.state
        self.target = GuidedTarget(
            kind=TargetKind.VEL, vel_ned_m_s=(0.0, 0.0, 0.0), updated_s=self.time_s, timed_out=True
        )
        self.loops.restart(s)

    def arm(self, force: bool = False) -> Result:
        """Arm (``force``: skip the pre-arm checks); home is where the vehicle is."""
        if self.armed:
            return Result.ACCEPTED
        refusal = self.arming.arm(self.mode, self.ekf_ready, force)
        if refusal is not None:
            self.send_text(Severity.CRITICAL, refusal)
            return Result.FAILED
        self.home_ned_m = self.state.pos_ned_m
        self.ctrl.reset(self.state.pos_ned_m, self.state.vel_ned_m_s, keep_integrator=False)
        self.motors.reset(0.0)
        self.loops.init_z(self.state, throttle=0.0)
        if self.mode == Mode.GUIDED:
            self._guided_hold()
        return Result.ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> Result:
        if not self.armed:
            return Result.ACCEPTED
        refusal = self.arming.disarm(force, self.state.on_ground)
        if refusal is not None:
            self.send_text(Severity.CRITICAL, refusal)
            return Result.FAILED
        self.propulsion.disarmed()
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
        if not self.arming.takeoff(self.mode, alt_m, self.state.altitude_m):
            return Result.FAILED
        s = self.state
        self.ctrl.reset(s.pos_ned_m, (0.0, 0.0, 0.0))
        # the motors are spooled up to the hover throttle as the climb starts (the mock skips
        # ArduCopter's spool-up sequence)
        self.loops.init_z(s, throttle=self.motors.hover)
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
            self.gcs.heartbeat(self.time_s)

    def rc_override(self, throttle_pwm: int) -> None:
        """RC_CHANNELS_OVERRIDE for channel 3 (0 releases, 65535 ignores)."""
        self.rc.override(throttle_pwm, self.time_s)

    @property
    def rc_throttle_pwm(self) -> int:
        return self.rc.pwm

    # ------------------------------------------------------------------ GUIDED targets
    def _take_target(self, decoded: GuidedTarget | Rejected) -> TargetOutcome:
        """Fly a decoded target, or refuse it (holding where ArduCopter does)."""
        if isinstance(decoded, Rejected):
            if decoded.hold:
                self._guided_hold()
            return self.counters.count(decoded.outcome)
        prev_kind = self.target.kind
        self.target = decoded
        if prev_kind != decoded.kind:
            # a new sub-mode: ModeGuided::*_control_start → pva_control_start → init_U_controller
            # (a timed-out acceleration target is still the Accel sub-mode: no restart)
            self.loops.restart(self.state)
        return self.counters.count(TargetOutcome.ACCEPTED)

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
        GLOBAL_INT variant whose ``pos`` is local NED); ignored outside GUIDED."""
        if self.mode != Mode.GUIDED:
            return self.counters.count(TargetOutcome.IGNORED_NOT_GUIDED)
        s = self.state
        decoded = decode_position_target(
            frame,
            type_mask,
            pos,
            vel,
            acc,
            yaw,
            yaw_rate,
            global_pos=global_pos,
            here_ned_m=s.pos_ned_m,
            heading_rad=s.yaw_rad,
            yaw_kept_rad=self.target.yaw_rad,
            now_s=self.time_s,
        )
        return self._take_target(decoded)

    def global_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> Vec3:
        """Local NED [m] of a global position; relative/terrain frames are above home."""
        return global_to_ned(self.ekf_origin, self.home_ned_m[2], lat_deg, lon_deg, alt_m, frame)

    def ned_to_global(self, ned: Vec3) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of a local NED position."""
        return ned_to_global(self.ekf_origin, ned)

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
            return self.counters.count(TargetOutcome.IGNORED_NOT_GUIDED)
        pos = decode_global_position(
            frame, type_mask, lat_int, lon_int, alt_m, self.ekf_origin, self.home_ned_m[2]
        )
        if isinstance(pos, Rejected):
            return self._take_target(pos)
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
            return self.counters.count(TargetOutcome.IGNORED_NOT_GUIDED)
        decoded = decode_attitude_target(
            type_mask,
            q,
            body_yaw_rate,
            thrust,
            heading_rad=self.state.yaw_rad,
            use_thrust=bool(int(self.params.get("GUID_OPTIONS")) & 8),
            now_s=self.time_s,
        )
        return self._take_target(decoded)

    # ------------------------------------------------------------------ simulation
    def _update_timers(self) -> None:
        """RC override release, GUID_TIMEOUT, GCS failsafe."""
        self.rc.update(self.time_s)
        t = self.target
        if self.mode == Mode.GUIDED and expires(t, self.time_s, self.params.get("GUID_TIMEOUT")):
            self.counters.guided_timeouts += 1
            lapse = time_out(t)
            if lapse == Lapse.HORIZONTAL:
                self.ctrl.reset(self.state.pos_ned_m, self.state.vel_ned_m_s)
            elif lapse == Lapse.VERTICAL:
                self.loops.init_z(self.state)
        self._check_gcs_failsafe()

    def _check_gcs_failsafe(self) -> None:
        p = self.params
        change = self.gcs.update(self.time_s, p.get("FS_GCS_ENABLE"), p.get("FS_GCS_TIMEOUT"))
        if change == Transition.CLEARED:
            self.send_text(Severity.WARNING, "GCS Failsafe Cleared")
        elif change == Transition.TRIGGERED:
            self.counters.gcs_failsafes += 1
            r = gcs_failsafe_response(
                self.armed,
                self.land_complete,
                self.mode,
                int(p.get("FS_GCS_ENABLE")),
                int(p.get("FS_OPTIONS")),
                self.ekf_ready,
            )
            if r.disarm:
                self.disarm(force=True, reason="GCS failsafe")
            if r.text is not None:
                self.send_text(Severity.WARNING, r.text)
            if r.mode is not None:
                self._enter_mode(r.mode)

    def _on_ground(self, d: Derived, dt: float) -> physics.Command:
        """Armed and landed: motors at MOT_SPIN_ARM (no lift); a pilot mode lifts off with the
        stick above mid; touchdown in a landing mode, or DISARM_DELAY s landed, disarms."""
        cmd = self.loops.idle(self.state, d)
        landing = self.modes.landing(self.mode)
        g = self.arming.on_ground(self.mode, self.rc_throttle_pwm, landing, dt)
        if g.lift_off:
            self.loops.init_z(self.state, throttle=self.motors.hover)
        if g.disarm_reason is not None:
            self.disarm(force=True, reason=g.disarm_reason)
        return cmd

    def step(self, dt: float) -> None:
        """Advance autopilot and airframe by ``dt`` simulated seconds."""
        self.time_s += dt
        self._update_timers()
        d = self.derived
        manual = True
        descending = True
        if not self.armed:
            cmd = physics.Command(yaw_rad=self.state.yaw_rad)
        elif self.land_complete:
            cmd = self._on_ground(d, dt)
        else:
            self.arming.in_flight()
            cmd, descending = self.loops.command(
                self.mode, self.state, self.target, self.home_ned_m, self.rc_throttle_pwm, d, dt
            )
            t = self.target
            manual = self.mode == Mode.STABILIZE or (
                self.mode == Mode.GUIDED and t.kind == TargetKind.ANGLE and t.use_thrust
            )
        self.last_cmd = cmd
        self.state = physics.step(self.state, cmd, d.phys, dt, self.rng_physics)
        self.sensors.measure_accel(self.state, self.params.get("INS_ACCEL_FILTER"), dt)
        if self.armed and not self.land_complete:
            learn = int(self.params.get("MOT_HOVER_LEARN"))
            self.propulsion.learn_hover(self.time_s, dt, self.state, learn, manual)
        taking_off = self.target.kind == TargetKind.TAKEOFF
        self.arming.detect_landing(self.state.on_ground, descending, taking_off, dt)

    # ------------------------------------------------------------------ telemetry
    def telemetry(self) -> Telemetry:
        """The vehicle's reported state; constant values (but live time) while SIM_TELEM_FRZ."""
        freeze = bool(self.params.get("SIM_TELEM_FRZ"))
        return self.sensors.report(self.time_s, self.state, lambda: self.derived, freeze)
