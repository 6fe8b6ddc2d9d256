"""ArduPilot's kinematic shaping and filter helpers, one axis, pure functions (SI units).

Our own Python, written from what ArduPilot's ``libraries/AP_Math/control.cpp`` and
``libraries/AP_Math/AP_Math.cpp`` do (V4.7.0-dev); each function names the one it follows.
The position controller (``sitl_mock/vertical.py``) builds its trajectory from these:

* ``shape_accel`` moves the desired acceleration towards its input at most ``jerk_max·dt`` per
  step (the jerk limit a client sees on an acceleration target);
* ``shape_vel_accel`` / ``shape_pos_vel_accel`` put a square-root controller in front of it, so
  a velocity or position target is reached without overshoot at the acceleration and jerk
  limits;
* ``update_pos_vel_accel`` integrates the desired position and velocity from the desired
  acceleration, and stops integrating in a direction where the motors are saturated.

Nothing here reads a clock: every step takes its ``dt``.
"""

from __future__ import annotations

import math

FLT_EPSILON = 1.1920929e-07
"""float32 machine epsilon: ArduPilot's ``is_zero`` tests ``fabsf(x) < FLT_EPSILON``."""


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def is_zero(x: float) -> bool:
    """ArduPilot's ``is_zero`` (AP_Math.h): |x| below float32 epsilon."""
    return abs(x) < FLT_EPSILON


def lowpass_alpha(dt: float, cutoff_hz: float) -> float:
    """``calc_lowpass_alpha_dt`` (AP_Math.cpp): first-order low-pass gain ``dt/(dt + 1/(2πf))``;
    a cutoff of 0 means no filtering (gain 1)."""
    if cutoff_hz <= 0.0:
        return 1.0
    if dt <= 0.0:
        return 0.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """``sqrt_controller`` (control.cpp): proportional near zero, ``sqrt(2·lim·e)`` beyond
    ``lim/p²`` so that the rate of change of the output stays within ``second_ord_lim``.
    With ``dt > 0`` the output never overshoots the error within one step."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        return clamp(rate, -abs(error) / dt, abs(error) / dt)
    return rate


def inv_sqrt_controller(output: float, p: float, d_max: float) -> float:
    """``inv_sqrt_controller`` (control.cpp): the error at which ``sqrt_controller`` gives
    ``output`` (used for the position controller's error limits and stopping distances)."""
    if d_max > 0.0 and p == 0.0:
        return output * output / (2.0 * d_max)
    if d_max <= 0.0:
        return output / p if p != 0.0 else 0.0
    linear_velocity = d_max / p
    if abs(output) < linear_velocity:
        return output / p
    linear_dist = d_max / (p * p)
    stopping = linear_dist * 0.5 + output * output / (2.0 * d_max)
    return stopping if output > 0.0 else -stopping


def stopping_distance(velocity: float, p: float, accel_max: float) -> float:
    """``stopping_distance`` (control.cpp)."""
    return inv_sqrt_controller(velocity, p, accel_max)


def shape_accel(accel_input: float, accel: float, jerk_max: float, dt: float) -> float:
    """``shape_accel`` (control.cpp): the new desired acceleration, moved from ``accel`` towards
    ``accel_input`` by at most ``jerk_max·dt``."""
    if jerk_max <= 0.0 or dt <= 0.0:
        return accel
    step = jerk_max * dt
    return accel + clamp(accel_input - accel, -step, step)


def shape_vel_accel(
    vel_input: float,
    accel_input: float,
    vel: float,
    accel: float,
    accel_min: float,
    accel_max: float,
    jerk_max: float,
    dt: float,
    limit_total_accel: bool,
) -> float:
    """``shape_vel_accel`` (control.cpp): the new desired acceleration that takes the desired
    velocity ``vel`` to ``vel_input`` (plus feed-forward ``accel_input``) within
    ``[accel_min, accel_max]`` and the jerk limit."""
    if accel_min >= 0.0 or accel_max <= 0.0 or jerk_max <= 0.0:
        return accel
    vel_error = vel_input - vel
    kpa = jerk_max / accel_max if vel_error > 0.0 else jerk_max / -accel_min
    accel_target = sqrt_controller(vel_error, kpa, jerk_max, dt)
    accel_target = clamp(accel_target, accel_min, accel_max) + accel_input
    if limit_total_accel:
        accel_target = clamp(accel_target, accel_min, accel_max)
    return shape_accel(accel_target, accel, jerk_max, dt)


def shape_pos_vel_accel(
    pos_input: float,
    vel_input: float,
    accel_input: float,
    pos: float,
    vel: float,
    accel: float,
    vel_min: float,
    vel_max: float,
    accel_min: float,
    accel_max: float,
    jerk_max: float,
    dt: float,
    limit_total: bool,
) -> float:
    """``shape_pos_vel_accel`` (control.cpp): the new desired acceleration that brings the
    desired position ``pos`` to ``pos_input`` within the velocity, acceleration and jerk
    limits (a square-root controller on the position error feeds ``shape_vel_accel``)."""
    if vel_min > 0.0 or vel_max < 0.0 or accel_min >= 0.0 or accel_max <= 0.0 or jerk_max <= 0.0:
        return accel
    pos_error = pos_input - pos
    if pos_error > 0.0:
        accel_tc_max = -0.5 * accel_min
        kpv = 0.5 * jerk_max / -accel_min
    else:
        accel_tc_max = 0.5 * accel_max
        kpv = 0.5 * jerk_max / accel_max
    vel_target = sqrt_controller(pos_error, kpv, accel_tc_max, dt)
    if vel_min < 0.0 or vel_max > 0.0:
        vel_target = clamp(vel_target, vel_min, vel_max)
    vel_target += vel_input
    if limit_total and vel_max > vel_min:
        vel_target = clamp(vel_target, vel_min, vel_max)
    return shape_vel_accel(
        vel_target, accel_input, vel, accel, accel_min, accel_max, jerk_max, dt, limit_total
    )


def update_vel_accel(vel: float, accel: float, dt: float, limit: float, vel_error: float) -> float:
    """``update_vel_accel`` (control.cpp): ``vel + accel·dt``, except in the direction of an
    active ``limit`` (sign: +1 up, −1 down) where it would increase the velocity error."""
    delta = accel * dt
    if delta * limit > 0.0 and vel_error * limit > 0.0:
        delta = clamp(delta, -abs(vel), abs(vel)) if vel * limit < 0.0 else 0.0
    return vel + delta


def update_pos_vel_accel(
    pos: float,
    vel: float,
    accel: float,
    dt: float,
    limit: float,
    pos_error: float,
    vel_error: float,
) -> tuple[float, float]:
    """``update_pos_vel_accel`` (control.cpp): position and velocity moved forward by ``dt``
    under ``accel``, held in the direction of an active limit that they would make worse."""
    delta_pos = vel * dt + accel * 0.5 * dt * dt
    if delta_pos * limit > 0.0 and pos_error * limit > 0.0:
        delta_pos = 0.0
    return pos + delta_pos, update_vel_accel(vel, accel, dt, limit, vel_error)


class LowPass2p:
    """Second-order Butterworth low-pass (ArduPilot's ``LowPassFilter2p``/``DigitalBiquadFilter``,
    Filter/LowPassFilter2p.cpp), as the IMU applies with INS_ACCEL_FILTER. Starts settled on
    the first sample."""

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        self.sample_hz = sample_hz
        self.cutoff_hz = cutoff_hz
        self.enabled = cutoff_hz > 0.0 and sample_hz > 2.0 * cutoff_hz
        if self.enabled:
            ohm = math.tan(math.pi * cutoff_hz / sample_hz)
            c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.b2 = self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self._d1: float | None = None
        self._d2 = 0.0
        self.output = 0.0

    def reset(self, value: float) -> None:
        self.output = value
        if self.enabled:
            self._d1 = self._d2 = value / (1.0 + self.a1 + self.a2)

    def apply(self, x: float) -> float:
        if not self.enabled:
            self.output = x
            return x
        if self._d1 is None:
            self.reset(x)
        d1 = self._d1 if self._d1 is not None else 0.0
        d0 = x - d1 * self.a1 - self._d2 * self.a2
        y = d0 * self.b0 + d1 * self.b1 + self._d2 * self.b2
        self._d2 = d1
        self._d1 = d0
        self.output = y
        return y
