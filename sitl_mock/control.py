"""The simulated autopilot's inner loops: targets in, roll/pitch/thrust out (NED, SI).

Shaped after ArduCopter's AC_PosControl, much simplified:

* position target → velocity demand ``v = Kp_pos (p* - p)`` limited to the climb, descent and
  horizontal speed limits (PILOT_SPEED_UP/DN, WPNAV_SPEED*);
* the velocity target is slewed at the acceleration limits (WPNAV_ACCEL, WPNAV_ACCEL_Z) and
  integrated into a reference position, so that a velocity command of zero (brake, GUID_TIMEOUT)
  stops the vehicle at the acceleration limit and then holds where it stopped;
* velocity PI → acceleration demand (the integrator takes up mass errors and steady wind);
* acceleration demand → thrust vector ``F b3 = m (g e_d - a)`` with tilt limited to ANGLE_MAX,
  vertical given priority, thrust limited to ``[0, F_max]``.

An acceleration target skips the first three stages: ``F_z = m (g - a_up)`` exactly as the
paper's model expects, with the autopilot's nominal mass (it does not know a payload change).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock.physics import Command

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


def accel_to_command(
    accel_ned: Vec3,
    yaw_rad: float,
    mass_kg: float,
    gravity_m_s2: float,
    thrust_max_n: float,
    angle_max_rad: float,
) -> Command:
    """Thrust and tilt that produce ``accel_ned`` (drag ignored), tilt and thrust limited."""
    fx = -mass_kg * accel_ned[0]
    fy = -mass_kg * accel_ned[1]
    fz = mass_kg * (gravity_m_s2 - accel_ned[2])  # vertical thrust component, up-positive
    if fz < 1e-3 * mass_kg * gravity_m_s2:
        # asked to fall faster than gravity: cut thrust, level (the airframe cannot pull down)
        return Command(thrust_n=0.0, roll_rad=0.0, pitch_rad=0.0, yaw_rad=yaw_rad)
    fz = min(fz, thrust_max_n)
    h = math.hypot(fx, fy)
    h_max = fz * math.tan(angle_max_rad)
    # vertical has priority: horizontal gets what is left of the thrust and of the tilt
    h_max = min(h_max, math.sqrt(max(thrust_max_n * thrust_max_n - fz * fz, 0.0)))
    if h > h_max and h > 0.0:
        fx, fy = fx * h_max / h, fy * h_max / h
    thrust = math.sqrt(fx * fx + fy * fy + fz * fz)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    bx = (cy * fx + sy * fy) / thrust  # body-heading frame: forward, right, down
    by = (-sy * fx + cy * fy) / thrust
    bz = fz / thrust
    roll = math.asin(_clamp(-by, -1.0, 1.0))
    pitch = math.atan2(bx, bz)
    return Command(
        thrust_n=min(thrust, thrust_max_n), roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw_rad
    )


def attitude_to_command(
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    accel_down_m_s2: float,
    mass_kg: float,
    gravity_m_s2: float,
    thrust_max_n: float,
    angle_max_rad: float,
) -> Command:
    """Given attitude, with the (tilt-boosted) thrust for vertical acceleration ``accel_down``."""
    r = _clamp(roll_rad, -angle_max_rad, angle_max_rad)
    p = _clamp(pitch_rad, -angle_max_rad, angle_max_rad)
    fz = mass_kg * (gravity_m_s2 - accel_down_m_s2)
    thrust = _clamp(fz / max(math.cos(r) * math.cos(p), 0.1), 0.0, thrust_max_n)
    return Command(thrust_n=thrust, roll_rad=r, pitch_rad=p, yaw_rad=yaw_rad)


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
