"""ArduCopter's vertical channel: position controller U axis, throttle path, motors (pure).

Our own Python after ArduCopter V4.7.0-dev (the version the traces in
``tests/data/sitl-traces/`` were recorded from); each piece names the ArduPilot file and
function it follows. Units are SI at the interfaces (up-positive metres, m/s, m/s²); inside,
the PID objects keep ArduPilot's units (cm/s, cm/s², throttle in ‰ = "kt") so that the
PSC_* parameter values mean what they mean on a real vehicle.

The chain an acceleration-only GUIDED target goes through (mode_guided.cpp
``ModeGuided::accel_control_run``):

1. ``PosControlU.input_accel`` (AC_PosControl::input_accel_U_m): the desired acceleration is
   moved towards the target at most ``jerk_max`` per second (``shape_accel``) and integrated
   into a desired velocity and position (``update_pos_vel_accel``). ``jerk_max`` is PSC_JERK_Z
   capped so that the acceleration PID's filters can follow it (set_max_speed_accel_U_m):
   ``min(PSC_JERK_Z, min(g, accel_max)·2π·PSC_ACCZ_FLTE/5)`` (and FLTT if set); with
   WPNAV_ACCEL_Z = 1 m/s² and FLTE = 20 Hz the cap is 25.1 m/s³.
2. ``PosControlU.update`` (AC_PosControl::update_U_controller): position P (sqrt controller,
   PSC_POSZ_P) → velocity PID (PSC_VELZ_*, input filter FLTE) → acceleration PID on the
   measured acceleration (PSC_ACCZ_*, in ‰ of throttle per cm/s²) → throttle
   = PID + MOT_THST_HOVER.
3. ``Motors`` (AC_AttitudeControl_Multi::set_throttle_out, AP_MotorsMulticopter): angle boost,
   the 2 Hz throttle low-pass (POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ), throttle limits that stop
   the integrators, thrust linearisation (MOT_THST_EXPO, MOT_SPIN_MIN/MAX) and hover-throttle
   learning (MOT_HOVER_LEARN).

After GUID_TIMEOUT the same sub-mode brakes with ``input_vel_accel(0, 0)``: a square-root
velocity shaper at the WPNAV_ACCEL_Z limit and the same jerk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock.shaping import (
    clamp,
    inv_sqrt_controller,
    is_zero,
    lowpass_alpha,
    shape_accel,
    shape_pos_vel_accel,
    shape_vel_accel,
    sqrt_controller,
    stopping_distance,
    update_pos_vel_accel,
)

GRAVITY_MSS = 9.80665
"""ArduPilot's GRAVITY_MSS (AP_Math/definitions.h), used in the jerk cap."""
THROTTLE_CUTOFF_HZ = 2.0
"""POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ: the motors' throttle low-pass in the auto modes."""
OVERSPEED_GAIN = 2.0
"""POSCONTROL_OVERSPEED_GAIN_U: acceleration/jerk scale-up beyond the speed limits."""
STOPPING_DIST_UP_MAX_M = 3.0
STOPPING_DIST_DOWN_MAX_M = 2.0
HOVER_TC_S = 10.0
"""AP_MOTORS_THST_HOVER_TC: time constant of the hover-throttle learning."""
HOVER_MIN = 0.125
HOVER_MAX = 0.6875


@dataclass(frozen=True, slots=True)
class VerticalGains:
    """PSC_* vertical gains in ArduPilot's own units (copter defaults, AC_PosControl.cpp)."""

    pos_p: float = 1.0
    """PSC_POSZ_P [(m/s)/m]."""
    vel_p: float = 5.0
    """PSC_VELZ_P [(cm/s²)/(cm/s)]."""
    vel_i: float = 0.0
    vel_d: float = 0.0
    vel_ff: float = 0.0
    vel_imax_cm_s2: float = 1000.0
    vel_flte_hz: float = 5.0
    vel_fltd_hz: float = 5.0
    acc_p: float = 0.5
    """PSC_ACCZ_P [‰ throttle per cm/s²]."""
    acc_i: float = 1.0
    acc_d: float = 0.0
    acc_ff: float = 0.0
    acc_imax: float = 800.0
    """PSC_ACCZ_IMAX [‰]."""
    acc_fltt_hz: float = 0.0
    acc_flte_hz: float = 20.0
    acc_fltd_hz: float = 0.0
    acc_pdmx: float = 0.0
    jerk_max_m_s3: float = 5.0
    """PSC_JERK_Z: the shaping jerk asked for (the one used may be lower, see ``jerk_used``)."""


def jerk_used(gains: VerticalGains, accel_max_m_s2: float) -> float:
    """The vertical jerk AC_PosControl::set_max_speed_accel_U_m actually shapes with: PSC_JERK_Z,
    capped to ``min(g, accel_max)·2π·f/5`` for each positive acceleration-PID filter ``f``
    (FLTT, FLTE) so that the filters do not limit the jerk [m/s³]."""
    j = gains.jerk_max_m_s3
    for f in (gains.acc_fltt_hz, gains.acc_flte_hz):
        if f > 0.0:
            j = min(j, min(GRAVITY_MSS, accel_max_m_s2) * 2.0 * math.pi * f / 5.0)
    return j


class PIDBasic:
    """AC_PID_Basic (libraries/AC_PID/AC_PID_Basic.cpp): filtered error, P + I + D + FF."""

    def __init__(self) -> None:
        self.kp = self.ki = self.kd = self.kff = 0.0
        self.imax = 0.0
        self.filt_e_hz = self.filt_d_hz = 0.0
        self.error = 0.0
        self.derivative = 0.0
        self.integrator = 0.0
        self.reset_pending = True

    def reset_filter(self) -> None:
        self.reset_pending = True

    def update(
        self, target: float, measurement: float, dt: float, limit_neg: bool, limit_pos: bool
    ) -> float:
        """``update_all``: the integrator may only shrink in a limited direction."""
        if self.reset_pending:
            self.reset_pending = False
            self.error = target - measurement
            self.derivative = 0.0
        else:
            last = self.error
            self.error += lowpass_alpha(dt, self.filt_e_hz) * ((target - measurement) - self.error)
            if dt > 0.0:
                d = (self.error - last) / dt
                self.derivative += lowpass_alpha(dt, self.filt_d_hz) * (d - self.derivative)
        if self.ki != 0.0:
            if not ((limit_neg and self.error < 0.0) or (limit_pos and self.error > 0.0)):
                self.integrator = clamp(
                    self.integrator + self.error * self.ki * dt, -self.imax, self.imax
                )
        else:
            self.integrator = 0.0
        return (
            self.error * self.kp + self.integrator + self.derivative * self.kd + target * self.kff
        )


class PID:
    """AC_PID (libraries/AC_PID/AC_PID.cpp) without notch filters and slew limiter: target,
    error and derivative low-passes, PD-sum limit, anti-windup on ``limit``. The feed-forward
    is read separately (``ff``) as AC_PosControl adds it itself."""

    def __init__(self) -> None:
        self.kp = self.ki = self.kd = self.kff = 0.0
        self.imax = 0.0
        self.pdmax = 0.0
        self.filt_t_hz = self.filt_e_hz = self.filt_d_hz = 0.0
        self.target = 0.0
        self.error = 0.0
        self.derivative = 0.0
        self.integrator = 0.0
        self.reset_pending = True

    def reset_filter(self) -> None:
        self.reset_pending = True

    def update(self, target: float, measurement: float, dt: float, limit: bool) -> float:
        if self.reset_pending:
            self.reset_pending = False
            self.target = target
            self.error = self.target - measurement
            self.derivative = 0.0
        else:
            self.target += lowpass_alpha(dt, self.filt_t_hz) * (target - self.target)
            last = self.error
            self.error += lowpass_alpha(dt, self.filt_e_hz) * (
                (self.target - measurement) - self.error
            )
            if dt > 0.0:
                d = (self.error - last) / dt
                self.derivative += lowpass_alpha(dt, self.filt_d_hz) * (d - self.derivative)
        if self.ki != 0.0 and dt > 0.0:
            if (
                not limit
                or (self.integrator > 0.0 and self.error < 0.0)
                or (self.integrator < 0.0 and self.error > 0.0)
            ):
                self.integrator = clamp(
                    self.integrator + self.error * self.ki * dt, -self.imax, self.imax
                )
        elif self.ki == 0.0:
            self.integrator = 0.0
        p_out = self.error * self.kp
        d_out = self.derivative * self.kd
        if self.pdmax > 0.0 and abs(p_out + d_out) > self.pdmax:
            s = self.pdmax / abs(p_out + d_out)
            p_out, d_out = p_out * s, d_out * s
        return p_out + d_out + self.integrator

    @property
    def ff(self) -> float:
        return self.target * self.kff


class PosControlU:
    """AC_PosControl's U (up) axis: kinematic shaping of the desired trajectory and the
    position → velocity → acceleration → throttle cascade around it. Explicit ``dt``."""

    def __init__(self, gains: VerticalGains | None = None) -> None:
        self.pid_vel = PIDBasic()
        self.pid_acc = PID()
        # limits (set_max_speed_accel_U_m / set_correction_speed_accel_U_mss); the defaults are
        # AC_PosControl's POSCONTROL_SPEED_UP/DOWN_MS and POSCONTROL_ACCEL_U_MSS
        self.vel_max_up = 2.5
        self.vel_max_down = -1.5
        self.accel_max = 2.5
        self._err_min = 0.0
        self._err_max = 0.0
        self._d1_max = 0.0
        self.gains = gains or VerticalGains()
        self.jerk_max = jerk_used(self.gains, self.accel_max)
        self.configure(self.gains)
        # desired trajectory (shaped), and what the loops work on [m, m/s, m/s², up]
        self.pos_desired = 0.0
        self.vel_desired = 0.0
        self.accel_desired = 0.0
        self.pos_target = 0.0
        self.vel_target = 0.0
        self.accel_target = 0.0
        self.limit_vector = 0.0
        """+1 while the motors are at the upper throttle limit, −1 at the lower one."""
        self.pos_error = 0.0
        self.throttle_in = 0.0
        """Last throttle asked of the attitude controller (before angle boost) [0..1]."""

    # ------------------------------------------------------------------ configuration
    def configure(self, g: VerticalGains) -> None:
        """Take new PSC_* values (parameter change) without resetting the controller."""
        self.gains = g
        v = self.pid_vel
        v.kp, v.ki, v.kd, v.kff = g.vel_p, g.vel_i, g.vel_d, g.vel_ff
        v.imax = max(g.vel_imax_cm_s2, 0.0)
        v.filt_e_hz, v.filt_d_hz = max(g.vel_flte_hz, 0.0), max(g.vel_fltd_hz, 0.0)
        a = self.pid_acc
        a.kp, a.ki, a.kd, a.kff = g.acc_p, g.acc_i, g.acc_d, g.acc_ff
        a.imax = max(g.acc_imax, 0.0)
        a.pdmax = max(g.acc_pdmx, 0.0)
        a.filt_t_hz = max(g.acc_fltt_hz, 0.0)
        a.filt_e_hz = max(g.acc_flte_hz, 0.0)
        a.filt_d_hz = max(g.acc_fltd_hz, 0.0)
        self.jerk_max = jerk_used(g, self.accel_max)

    def set_max_speed_accel(self, speed_down: float, speed_up: float, accel: float) -> None:
        """set_max_speed_accel_U_m: shaping limits [m/s, m/s, m/s²] and the jerk they allow."""
        speed_down = -abs(speed_down)
        if speed_down < 0.0:
            self.vel_max_down = speed_down
        if speed_up > 0.0:
            self.vel_max_up = speed_up
        if accel > 0.0:
            self.accel_max = accel
        self.jerk_max = jerk_used(self.gains, self.accel_max)

    def set_correction_speed_accel(self, speed_down: float, speed_up: float, accel: float) -> None:
        """set_correction_speed_accel_U_mss → AC_P_1D::set_limits: the position error is held
        where the sqrt controller would ask for more than these speeds."""
        kp = self.gains.pos_p
        self._d1_max = max(accel, 0.0)
        self._err_min = inv_sqrt_controller(-abs(speed_down), kp, self._d1_max) if kp > 0 else 0.0
        self._err_max = inv_sqrt_controller(speed_up, kp, self._d1_max) if kp > 0 else 0.0

    def set_limits(self, speed_down: float, speed_up: float, accel: float) -> None:
        self.set_max_speed_accel(speed_down, speed_up, accel)
        self.set_correction_speed_accel(speed_down, speed_up, accel)

    # ------------------------------------------------------------------ initialisation
    def init(
        self, pos: float, vel: float, accel_meas: float, throttle_in: float, hover: float
    ) -> None:
        """init_U_controller: trajectory at the vehicle's state, velocity PID cleared,
        acceleration integrator set so the throttle does not jump."""
        self.pos_target = self.pos_desired = pos
        self.vel_target = self.vel_desired = vel
        self.pid_vel.reset_filter()
        self.pid_vel.integrator = 0.0
        self.accel_target = clamp(accel_meas, -self.accel_max, self.accel_max)
        self.accel_desired = self.accel_target
        self.pid_acc.reset_filter()
        a = self.pid_acc
        a.integrator = clamp(
            (throttle_in - hover) * 1000.0
            - a.kp * (self.accel_target - accel_meas) * 100.0
            - a.kff * self.accel_target * 100.0,
            -a.imax,
            a.imax,
        )
        self.throttle_in = throttle_in
        self.limit_vector = 0.0

    def stopping_point(self, pos: float, vel: float) -> float:
        """get_stopping_point_U_m [m]."""
        if self.gains.pos_p <= 0.0 or self.accel_max <= 0.0:
            return pos
        d = stopping_distance(vel, self.gains.pos_p, self.accel_max)
        return pos + clamp(d, -STOPPING_DIST_DOWN_MAX_M, STOPPING_DIST_UP_MAX_M)

    # ------------------------------------------------------------------ inputs
    def _overspeed_gain(self) -> float:
        """calculate_overspeed_gain: more acceleration and jerk beyond the speed limits."""
        if self.vel_desired < self.vel_max_down < 0.0:
            return OVERSPEED_GAIN * self.vel_desired / self.vel_max_down
        if self.vel_desired > self.vel_max_up > 0.0:
            return OVERSPEED_GAIN * self.vel_desired / self.vel_max_up
        return 1.0

    def _advance(self, dt: float) -> None:
        self.pos_desired, self.vel_desired = update_pos_vel_accel(
            self.pos_desired,
            self.vel_desired,
            self.accel_desired,
            dt,
            self.limit_vector,
            self.pos_error,
            self.pid_vel.error,
        )

    def input_accel(self, accel: float, dt: float) -> None:
        """input_accel_U_m: jerk-limited desired acceleration, integrated into the trajectory."""
        jerk = self.jerk_max * self._overspeed_gain()
        self._advance(dt)
        self.accel_desired = shape_accel(accel, self.accel_desired, jerk, dt)

    def input_vel_accel(
        self, vel: float, accel: float, dt: float, limit_output: bool = False
    ) -> None:
        """input_vel_accel_U_m: shape the trajectory towards climb rate ``vel`` (+ ``accel``)."""
        og = self._overspeed_gain()
        amax = self.accel_max * og
        jerk = self.jerk_max * og
        self._advance(dt)
        self.accel_desired = shape_vel_accel(
            vel,
            accel,
            self.vel_desired,
            self.accel_desired,
            -clamp(amax, 0.0, 7.5),
            amax,
            jerk,
            dt,
            limit_output,
        )

    def input_pos_vel_accel(
        self, pos: float, vel: float, accel: float, dt: float, limit_output: bool = False
    ) -> None:
        """input_pos_vel_accel_U_m: follow a client trajectory (position with feed-forward)."""
        og = self._overspeed_gain()
        amax = self.accel_max * og
        jerk = self.jerk_max * og
        self._advance(dt)
        self.accel_desired = shape_pos_vel_accel(
            pos,
            vel,
            accel,
            self.pos_desired,
            self.vel_desired,
            self.accel_desired,
            self.vel_max_down,
            self.vel_max_up,
            -clamp(amax, 0.0, 7.5),
            amax,
            jerk,
            dt,
            limit_output,
        )

    def input_pos(self, pos: float, dt: float) -> None:
        """The vertical part of input_pos_NEU_m for a pure vertical move: shape towards ``pos``
        at the climb or descent speed limit (ArduPilot scales the limit along the 3-D travel
        direction with kinematic_limit; the mock takes the vertical limit alone)."""
        og = self._overspeed_gain()
        amax = self.accel_max * og
        jerk = self.jerk_max * og
        self._advance(dt)
        vmax = self.vel_max_up if pos > self.pos_desired else -self.vel_max_down
        self.accel_desired = shape_pos_vel_accel(
            pos,
            0.0,
            0.0,
            self.pos_desired,
            self.vel_desired,
            self.accel_desired,
            -vmax,
            vmax,
            -clamp(amax, 0.0, 7.5),
            amax,
            jerk,
            dt,
            False,
        )

    # ------------------------------------------------------------------ the cascade
    def update(
        self,
        pos: float,
        vel: float,
        accel_meas: float,
        hover: float,
        limit_lower: bool,
        limit_upper: bool,
        dt: float,
    ) -> float:
        """update_U_controller: throttle [0..1, before angle boost] for the shaped trajectory,
        from the estimated position, velocity and measured acceleration (up-positive)."""
        # position: AC_P_1D::update_all with the correction limits
        error = self.pos_desired - pos
        if self._err_min < 0.0 and error < self._err_min:
            error = self._err_min
            self.pos_desired = pos + error
        elif self._err_max > 0.0 and error > self._err_max:
            error = self._err_max
            self.pos_desired = pos + error
        self.pos_error = error
        self.pos_target = self.pos_desired
        self.vel_target = sqrt_controller(error, self.gains.pos_p, self._d1_max, 0.0)
        self.vel_target += self.vel_desired
        # velocity PID in cm/s → cm/s²
        self.accel_target = (
            self.pid_vel.update(self.vel_target * 100.0, vel * 100.0, dt, limit_lower, limit_upper)
            * 0.01
        )
        self.accel_target += self.accel_desired
        # acceleration PID in cm/s² → ‰ of throttle; the integrator may hold the hover throttle
        a = self.pid_acc
        if hover * 1000.0 > a.imax:
            a.imax = hover * 1000.0
        thr = (
            a.update(self.accel_target * 100.0, accel_meas * 100.0, dt, limit_lower or limit_upper)
            * 0.001
        )
        thr += a.ff * 0.001
        thr += hover
        self.throttle_in = thr
        self.limit_vector = 1.0 if limit_upper else -1.0 if limit_lower else 0.0
        return thr

    @property
    def climbing_demand(self) -> bool:
        """True while the controller asks to go up (for the land detector)."""
        return self.vel_target > 0.05


class Motors:
    """The throttle path of AC_AttitudeControl_Multi and AP_MotorsMulticopter for a vehicle
    flying level or nearly so (roll/pitch/yaw mixing is not simulated: with no rate demands
    AP_MotorsMatrix::output_armed_stabilizing passes the throttle through, and
    throttle_rpy_mix only takes effect when roll/pitch/yaw need room below the throttle)."""

    def __init__(self, hover: float = 0.39) -> None:
        self.throttle_in = 0.0
        """Throttle asked for, after angle boost [0..1]."""
        self.throttle = 0.0
        """Filtered throttle the motors fly (AP_Motors::get_throttle) [0..1]."""
        self.cutoff_hz = THROTTLE_CUTOFF_HZ
        self.hover = clamp(hover, HOVER_MIN, HOVER_MAX)
        self.limit_lower = False
        self.limit_upper = False

    def reset(self, throttle: float = 0.0) -> None:
        self.throttle_in = self.throttle = throttle
        self.limit_lower = self.limit_upper = False

    def set_throttle(self, throttle: float, cutoff_hz: float) -> None:
        """AC_AttitudeControl_Multi::set_throttle_out (after get_throttle_boosted)."""
        self.throttle_in = throttle
        self.cutoff_hz = cutoff_hz

    def output(self, dt: float) -> float:
        """AP_MotorsMulticopter::update_throttle_filter and the throttle limits of
        AP_MotorsMatrix::output_armed_stabilizing: the throttle flown this step [0..1]."""
        self.throttle += lowpass_alpha(dt, self.cutoff_hz) * (self.throttle_in - self.throttle)
        self.throttle = clamp(self.throttle, 0.0, 1.0)
        self.limit_lower = self.throttle <= 0.0
        self.limit_upper = self.throttle >= 1.0
        return self.throttle

    def learn_hover(self, dt: float) -> None:
        """AP_MotorsMulticopter::update_throttle_hover: first-order tracking of the throttle
        with a 10 s time constant (called only in a level, steady hover, see the vehicle)."""
        self.hover = clamp(
            self.hover + dt / (dt + HOVER_TC_S) * (self.throttle - self.hover), HOVER_MIN, HOVER_MAX
        )


def throttle_boosted(throttle: float, roll_rad: float, pitch_rad: float) -> float:
    """AC_AttitudeControl_Multi::get_throttle_boosted: throttle / cos(tilt), faded out when
    inverted."""
    cos_tilt = math.cos(roll_rad) * math.cos(pitch_rad)
    inverted = clamp(10.0 * cos_tilt, 0.0, 1.0)
    return throttle * inverted / clamp(cos_tilt, 0.1, 1.0)


def thrust_to_actuator(throttle: float, spin_min: float, spin_max: float, expo: float) -> float:
    """Thrust_Linearization::thrust_to_actuator (AP_Motors): the motor output [0..1] that gives
    the thrust fraction ``throttle`` on a rotor whose thrust is ``(1−e)c + e·c²`` in its
    command ``c`` (MOT_THST_EXPO = e), mapped into [MOT_SPIN_MIN, MOT_SPIN_MAX]. No battery
    voltage compensation (the mock has no battery sag)."""
    t = clamp(throttle, 0.0, 1.0)
    e = clamp(expo, -1.0, 1.0)
    if is_zero(e):
        ratio = t
    else:
        ratio = ((e - 1.0) + math.sqrt(max((1.0 - e) * (1.0 - e) + 4.0 * e * t, 0.0))) / (2.0 * e)
    return spin_min + (spin_max - spin_min) * clamp(ratio, 0.0, 1.0)


def pilot_desired_throttle(stick: float, hover: float) -> float:
    """Mode::get_pilot_desired_throttle (ArduCopter/mode.cpp): throttle stick [0..1] to
    throttle with mid-stick at the hover throttle (an expo curve)."""
    x = clamp(stick, 0.0, 1.0)
    thr_mid = clamp(hover, 0.1, 0.9)
    expo = clamp(-(thr_mid - 0.5) / 0.375, -0.5, 1.0)
    return x * (1.0 - expo) + expo * x * x * x
