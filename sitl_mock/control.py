"""The simulated autopilot's horizontal loops: targets in, a north/east acceleration and lean
angles out (NED, SI). The vertical channel is ArduCopter's own, in ``sitl_mock/vertical.py``.

Shaped after ArduCopter's AC_PosControl NE axes, much simplified:

* position target → velocity demand ``v = Kp_pos (p* - p)`` limited to the horizontal speed
  limit (WPNAV_SPEED);
* the velocity target is slewed at the acceleration limit (WPNAV_ACCEL) and integrated into a
  reference position, so that a velocity command of zero (brake, GUID_TIMEOUT) stops the
  vehicle at the acceleration limit and then holds where it stopped;
* velocity PI → acceleration demand (the integrator takes up steady wind);
* acceleration demand → lean angles with the tilt limited to ANGLE_MAX (``lean_angles``).

``PosVelController`` still has a vertical axis (``axes``), which the vehicle no longer uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Limits:
    """Kinematic limits of the position controller [m/s, m/s², rad]."""

    speed_xy_m_s: float = 10.0
    speed_up_m_s: float = 2.5
    speed_dn_m_s: float = 1.5
    accel_xy_m_s2: float = 2.5
    accel_z_m_s2: float = 2.5
    angle_max_rad: float = math.radians(30.0)


@dataclass(frozen=True, slots=True)
class Gains:
    kp_pos_xy: float = 1.0
    kp_pos_z: float = 1.0
    kp_vel_xy: float = 2.0
    ki_vel_xy: float = 0.5
    kp_vel_z: float = 5.0
    ki_vel_z: float = 2.0
    i_max_m_s2: float = 3.0


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _slew(current: float, target: float, rate: float, dt: float) -> float:
    step = rate * dt
    return current + _clamp(target - current, -step, step)


def lean_angles(
    accel_ne: tuple[float, float], yaw_rad: float, gravity_m_s2: float, angle_max_rad: float
) -> tuple[float, float]:
    """Roll and pitch [rad] for a horizontal acceleration demand [m/s², north, east], as
    AC_PosControl::accel_NE_mss_to_lean_angles_rad (the thrust vector keeps gravity as its
    vertical part; the throttle's angle boost makes up the lost lift). The demand is first
    limited to ``g·tan(angle_max)`` (AC_PosControl limits the NE acceleration to the lean
    angle)."""
    an, ae = accel_ne
    a_max = gravity_m_s2 * math.tan(angle_max_rad)
    h = math.hypot(an, ae)
    if h > a_max > 0.0:
        an, ae = an * a_max / h, ae * a_max / h
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    forward = an * cy + ae * sy
    right = -an * sy + ae * cy
    pitch = math.atan(-forward / gravity_m_s2)
    roll = math.atan(right * math.cos(pitch) / gravity_m_s2)
    return roll, pitch


class PosVelController:
    """Cascaded position/velocity controller with an injected ``dt`` (no clock inside).

    State: the shaped reference velocity ``v_ref`` and position ``p_ref`` and the velocity-loop
    integrator. ``reset`` aligns the references with the vehicle for a bumpless start.
    """

    def __init__(self, gains: Gains | None = None) -> None:
        self.gains = gains or Gains()
        self.p_ref: list[float] = [0.0, 0.0, 0.0]
        self.v_ref: list[float] = [0.0, 0.0, 0.0]
        self.i_term: list[float] = [0.0, 0.0, 0.0]

    def reset(self, pos: Vec3, vel: Vec3, keep_integrator: bool = True) -> None:
        self.p_ref = list(pos)
        self.v_ref = list(vel)
        if not keep_integrator:
            self.i_term = [0.0, 0.0, 0.0]

    def _speed_limits(self, lim: Limits, axis: int) -> tuple[float, float]:
        if axis == 2:
            return -lim.speed_up_m_s, lim.speed_dn_m_s  # NED: up is negative
        return -lim.speed_xy_m_s, lim.speed_xy_m_s

    def update(
        self,
        dt: float,
        pos: Vec3,
        vel: Vec3,
        lim: Limits,
        pos_target: Vec3 | None = None,
        vel_target: Vec3 | None = None,
        accel_ff: Vec3 = (0.0, 0.0, 0.0),
        axes: tuple[bool, bool, bool] = (True, True, True),
    ) -> Vec3:
        """Acceleration demand [m/s², NED] for the given targets.

        Position only: fly to ``pos_target`` within the speed limits. Velocity only: follow
        ``vel_target`` (shaped at the accel limits) and hold the integrated reference position.
        Both: track the client's trajectory with velocity feed-forward. ``axes`` selects which
        axes are controlled; uncontrolled axes get zero demand and follow the vehicle.
        """
        g = self.gains
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            if not axes[i]:
                self.p_ref[i], self.v_ref[i] = pos[i], vel[i]
                continue
            vmin, vmax = self._speed_limits(lim, i)
            amax = lim.accel_z_m_s2 if i == 2 else lim.accel_xy_m_s2
            kp_pos = g.kp_pos_z if i == 2 else g.kp_pos_xy
            v_prev = self.v_ref[i]
            ff = accel_ff[i]
            if pos_target is not None and vel_target is None:
                v_des = _clamp(kp_pos * (pos_target[i] - pos[i]), vmin, vmax)
                # stop-distance limit: never ask for more speed than we can shed before p*
                d = abs(pos_target[i] - pos[i])
                v_stop = math.sqrt(2.0 * amax * d)
                v_des = _clamp(v_des, -v_stop, v_stop)
                self.v_ref[i] = _slew(self.v_ref[i], v_des, amax, dt)
                self.p_ref[i] = pos[i]
                p_err = 0.0
                ff += (self.v_ref[i] - v_prev) / dt  # shaped-trajectory acceleration
            elif pos_target is not None and vel_target is not None:
                self.v_ref[i] = vel_target[i]
                self.p_ref[i] = pos_target[i]
                p_err = pos_target[i] - pos[i]
            else:
                v_des = _clamp(vel_target[i] if vel_target is not None else 0.0, vmin, vmax)
                self.v_ref[i] = _slew(self.v_ref[i], v_des, amax, dt)
                self.p_ref[i] += self.v_ref[i] * dt
                p_err = self.p_ref[i] - pos[i]
                ff += (self.v_ref[i] - v_prev) / dt
            kp_v = g.kp_vel_z if i == 2 else g.kp_vel_xy
            ki_v = g.ki_vel_z if i == 2 else g.ki_vel_xy
            v_err = self.v_ref[i] + kp_pos * p_err - vel[i]
            self.i_term[i] = _clamp(self.i_term[i] + ki_v * v_err * dt, -g.i_max_m_s2, g.i_max_m_s2)
            out[i] = ff + kp_v * v_err + self.i_term[i]
        return (out[0], out[1], out[2])
