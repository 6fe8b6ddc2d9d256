"""ArduCopter's flight modes as a table: what each mode asks of the inner loops for one step.

Each mode gives the horizontal loops (``ctrl``, north/east only) their target and the vertical
controller (``zctl``, ArduCopter's AC_PosControl U axis) its input, and returns a
:class:`Demand`: the horizontal acceleration (or a target attitude) and, for the modes that do
not use ``zctl``'s throttle, a throttle of their own. What follows the demand (lean angles,
throttle path, motors) is the same for every mode and is the vehicle's. A new mode is one
method and one row of :attr:`FlightModes.table`. Time only through the ``dt`` of each step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import IntEnum

from sitl_mock import physics
from sitl_mock.control import Limits, PosVelController
from sitl_mock.params import ParamStore
from sitl_mock.setpoints import GuidedTarget, TargetKind, Vec3, propagate
from sitl_mock.vertical import PosControlU, pilot_desired_throttle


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
PILOT_SHAPED_MODES = {Mode.LOITER, Mode.ALT_HOLD}
"""Modes whose vertical shaping uses the PILOT_* limits instead of the WPNAV_* ones."""

_XY = (True, True, False)


@dataclass(frozen=True, slots=True)
class Demand:
    """What a flight mode asks of the attitude and throttle path for one step."""

    accel_ne: tuple[float, float] = (0.0, 0.0)
    """Horizontal acceleration [m/s², north, east], flown by leaning."""
    attitude: tuple[float, float] | None = None
    """Roll and pitch [rad] straight from a target instead of from ``accel_ne``."""
    throttle: float | None = None
    """A throttle not from ``zctl`` (stick, thrust target) [0..1]; None: ``zctl``'s."""
    yaw_rad: float | None = None
    """Heading to fly [rad]; None: keep the current one."""


@dataclass(frozen=True, slots=True)
class ModeInput:
    """What the modes read in one step (the target is changed in place as ArduCopter moves
    its own copy on)."""

    dt: float
    state: physics.State
    target: GuidedTarget
    limits: Limits
    home_ned_m: Vec3
    rc_throttle_pwm: int
    hover: float
    """The learned hover throttle (mid-stick in STABILIZE)."""
    pilot_up_m_s: float
    pilot_dn_m_s: float


def pilot_climb_m_s(pwm: int, up_m_s: float, dn_m_s: float) -> float:
    """Climb rate [m/s, up-positive] from the throttle stick (1000..2000 us, 10% deadzone)."""
    x = (pwm - 1000) / 1000.0
    if x > 0.6:
        return min((x - 0.6) / 0.4, 1.0) * up_m_s
    if x < 0.4:
        return -min((0.4 - x) / 0.4, 1.0) * dn_m_s
    return 0.0


class FlightModes:
    """The per-mode half of the autopilot's step, and RTL's own state (its leg and altitude).

    It drives the vehicle's loops, which it is given (the vehicle owns them: commands and
    sub-mode changes restart them too)."""

    def __init__(self, params: ParamStore, ctrl: PosVelController, zctl: PosControlU) -> None:
        self.params = params
        self.ctrl = ctrl
        self.zctl = zctl
        self.rtl_phase = 0
        """0 climb to the return altitude, 1 return, 2 land."""
        self.rtl_alt_m = 0.0
        self.table: dict[Mode, Callable[[ModeInput], Demand]] = {
            Mode.STABILIZE: self._stabilize,
            Mode.ALT_HOLD: self._alt_hold,
            Mode.AUTO: self._brake,
            Mode.GUIDED: self._guided,
            Mode.LOITER: self._loiter,
            Mode.RTL: self._rtl,
            Mode.LAND: self._land,
            Mode.BRAKE: self._brake,
        }
        self._guided_table: dict[TargetKind, Callable[[ModeInput], Demand]] = {
            TargetKind.HOLD: self._brake,
            TargetKind.TAKEOFF: self._guided_pos,
            TargetKind.POS: self._guided_pos,
            TargetKind.POSVEL: self._guided_posvel,
            TargetKind.VEL: self._guided_vel,
            TargetKind.ACCEL: self._guided_accel,
            TargetKind.ANGLE: self._guided_angle,
        }

    def enter(self, mode: Mode, altitude_m: float) -> None:
        """A new flight mode starts (RTL: at the climb leg, RTL_ALT or higher)."""
        if mode == Mode.RTL:
            self.rtl_phase = 0
            self.rtl_alt_m = max(self.params.get("RTL_ALT") / 100.0, altitude_m)

    def landing(self, mode: Mode) -> bool:
        """LAND, or RTL's final leg: touchdown disarms."""
        return mode == Mode.LAND or (mode == Mode.RTL and self.rtl_phase >= 2)

    def demand(self, mode: Mode, i: ModeInput) -> Demand:
        return self.table[mode](i)

    # ------------------------------------------------------------------ helpers
    def _hold_xy(self, i: ModeInput) -> tuple[float, float]:
        s = i.state
        a = self.ctrl.update(
            i.dt, s.pos_ned_m, s.vel_ned_m_s, i.limits, vel_target=(0.0, 0.0, 0.0), axes=_XY
        )
        return a[0], a[1]

    def _to_xy(self, i: ModeInput, target: Vec3) -> tuple[float, float]:
        s, lim = i.state, i.limits
        a = self.ctrl.update(i.dt, s.pos_ned_m, s.vel_ned_m_s, lim, pos_target=target, axes=_XY)
        return a[0], a[1]

    def _release_xy(self, i: ModeInput) -> None:
        """The horizontal loops follow the vehicle (a mode that does not use them)."""
        self.ctrl.reset(i.state.pos_ned_m, i.state.vel_ned_m_s)

    # ------------------------------------------------------------------ modes
    def _stabilize(self, i: ModeInput) -> Demand:
        """Throttle from the stick (mid-stick = hover), level attitude."""
        self._release_xy(i)
        stick = min(max((i.rc_throttle_pwm - 1000) / 1000.0, 0.0), 1.0)
        return Demand(throttle=pilot_desired_throttle(stick, i.hover))

    def _loiter(self, i: ModeInput) -> Demand:
        return self._pilot(i, hold_xy=True)

    def _alt_hold(self, i: ModeInput) -> Demand:
        return self._pilot(i, hold_xy=False)

    def _pilot(self, i: ModeInput, hold_xy: bool) -> Demand:
        """LOITER (``hold_xy``) and ALT_HOLD: climb rate from the stick
        (set_pos_target_U_from_climb_rate_m); ALT_HOLD leaves the horizontal axes alone. A
        takeoff climbs to its altitude first, then the stick has the vehicle again."""
        t = i.target
        if t.kind == TargetKind.TAKEOFF:
            accel_ne = self._to_xy(i, t.pos_ned_m)
            self.zctl.input_pos(-t.pos_ned_m[2], i.dt)
            if abs(i.state.pos_ned_m[2] - t.pos_ned_m[2]) < 0.1:
                t.kind = TargetKind.HOLD
            return Demand(accel_ne)
        climb = pilot_climb_m_s(i.rc_throttle_pwm, i.pilot_up_m_s, i.pilot_dn_m_s)
        accel_ne = (0.0, 0.0)
        if hold_xy:
            accel_ne = self._hold_xy(i)
        else:
            self._release_xy(i)
        self.zctl.input_vel_accel(climb, 0.0, i.dt)
        return Demand(accel_ne)

    def _brake(self, i: ModeInput) -> Demand:
        """BRAKE, AUTO (no mission) and GUIDED's hold: stop and hold position and height."""
        accel_ne = self._hold_xy(i)
        self.zctl.input_vel_accel(0.0, 0.0, i.dt)
        return Demand(accel_ne)

    def _land(self, i: ModeInput) -> Demand:
        """Descend at LAND_SPEED (LAND_SPEED_HIGH above LAND_ALT_LOW) holding position
        (land_at_climb_rate_m)."""
        p = self.params
        speed = p.get("LAND_SPEED") / 100.0
        if i.state.altitude_m > p.get("LAND_ALT_LOW") / 100.0:
            speed = p.get("LAND_SPEED_HIGH") / 100.0 or i.limits.speed_dn_m_s
        accel_ne = self._hold_xy(i)
        self.zctl.input_vel_accel(-max(speed, 0.1), 0.0, i.dt)
        return Demand(accel_ne)

    def _rtl(self, i: ModeInput) -> Demand:
        """RTL's climb and return legs at the return altitude, then LAND's descent."""
        if self.rtl_phase >= 2:
            return self._land(i)
        s = i.state
        lim = i.limits
        home = i.home_ned_m
        self.zctl.input_pos(-(home[2] - self.rtl_alt_m), i.dt)
        if self.rtl_phase == 0:
            tgt = (s.pos_ned_m[0], s.pos_ned_m[1], home[2] - self.rtl_alt_m)
            if abs(s.pos_ned_m[2] - tgt[2]) < 0.2:
                self.rtl_phase = 1
        else:
            rtl_speed = self.params.get("RTL_SPEED") / 100.0
            if rtl_speed > 0:
                lim = replace(lim, speed_xy_m_s=rtl_speed)
            tgt = (home[0], home[1], home[2] - self.rtl_alt_m)
            if math.hypot(s.pos_ned_m[0] - home[0], s.pos_ned_m[1] - home[1]) < 0.3:
                self.rtl_phase = 2
        a = self.ctrl.update(i.dt, s.pos_ned_m, s.vel_ned_m_s, lim, pos_target=tgt, axes=_XY)
        return Demand((a[0], a[1]))

    # ------------------------------------------------------------------ GUIDED sub-modes
    def _guided(self, i: ModeInput) -> Demand:
        """The target's heading (turning at its yaw rate), then its sub-mode."""
        t = i.target
        yaw_cmd = i.state.yaw_rad
        if t.yaw_rad is not None:
            yaw_cmd = t.yaw_rad
        if t.yaw_rate_rad_s != 0.0:
            t.yaw_rad = (
                t.yaw_rad if t.yaw_rad is not None else i.state.yaw_rad
            ) + t.yaw_rate_rad_s * i.dt
            yaw_cmd = t.yaw_rad
        return replace(self._guided_table[t.kind](i), yaw_rad=yaw_cmd)

    def _guided_pos(self, i: ModeInput) -> Demand:
        """A position target (or GUIDED's takeoff, which becomes one at its altitude)."""
        t = i.target
        accel_ne = self._to_xy(i, t.pos_ned_m)
        self.zctl.input_pos(-t.pos_ned_m[2], i.dt)
        if t.kind == TargetKind.TAKEOFF and abs(i.state.pos_ned_m[2] - t.pos_ned_m[2]) < 0.1:
            t.kind = TargetKind.POS
        return Demand(accel_ne)

    def _guided_posvel(self, i: ModeInput) -> Demand:
        """Position, velocity and acceleration; input_pos_vel_accel_* move the client's
        target on with its own velocity and acceleration until the next message
        (ModeGuided::posvelaccel_control_run)."""
        t, s, dt = i.target, i.state, i.dt
        a = self.ctrl.update(
            dt,
            s.pos_ned_m,
            s.vel_ned_m_s,
            i.limits,
            t.pos_ned_m,
            t.vel_ned_m_s,
            t.accel_ned_m_s2,
            axes=_XY,
        )
        self.zctl.input_pos_vel_accel(-t.pos_ned_m[2], -t.vel_ned_m_s[2], -t.accel_ned_m_s2[2], dt)
        t.pos_ned_m = propagate(t.pos_ned_m, t.vel_ned_m_s, t.accel_ned_m_s2, dt)
        t.vel_ned_m_s = propagate(t.vel_ned_m_s, t.accel_ned_m_s2, None, dt)
        return Demand((a[0], a[1]))

    def _guided_vel(self, i: ModeInput) -> Demand:
        """Velocity (and acceleration feed-forward); input_vel_accel_*: the target velocity
        integrates the target acceleration."""
        t, s, dt = i.target, i.state, i.dt
        a = self.ctrl.update(
            dt,
            s.pos_ned_m,
            s.vel_ned_m_s,
            i.limits,
            vel_target=t.vel_ned_m_s,
            accel_ff=t.accel_ned_m_s2,
            axes=_XY,
        )
        self.zctl.input_vel_accel(-t.vel_ned_m_s[2], -t.accel_ned_m_s2[2], dt)
        t.vel_ned_m_s = propagate(t.vel_ned_m_s, t.accel_ned_m_s2, None, dt)
        return Demand((a[0], a[1]))

    def _guided_accel(self, i: ModeInput) -> Demand:
        """Acceleration; once timed out, a brake to zero climb in the same sub-mode."""
        t = i.target
        if t.timed_out:
            return self._brake(i)
        self._release_xy(i)
        self.zctl.input_accel(-t.accel_ned_m_s2[2], i.dt)
        return Demand((t.accel_ned_m_s2[0], t.accel_ned_m_s2[1]))

    def _guided_angle(self, i: ModeInput) -> Demand:
        """Attitude within ANGLE_MAX; thrust is a throttle (GUID_OPTIONS bit 3) or a climb
        rate scaled by the PILOT_SPEED_* limits."""
        t = i.target
        self._release_xy(i)
        amax = i.limits.angle_max_rad
        attitude = (max(min(t.roll_rad, amax), -amax), max(min(t.pitch_rad, amax), -amax))
        if t.use_thrust:
            return Demand(attitude=attitude, throttle=max(t.thrust, 0.0))
        climb = (t.thrust - 0.5) * 2.0
        climb *= i.pilot_up_m_s if climb > 0 else i.pilot_dn_m_s
        self.zctl.input_vel_accel(climb, 0.0, i.dt)
        return Demand(attitude=attitude)
