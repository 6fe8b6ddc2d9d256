"""The throttle path: the vertical controller's throttle (or a mode's own) through angle boost,
the motors' throttle filter and the thrust curve to the rotors; and the hover throttle the
motors learn, kept in step with MOT_THST_HOVER.

The live hover throttle is the motors' (AP_MotorsMulticopter's ``_throttle_hover``); the
parameter follows it once a second while learning and is saved on disarm with MOT_HOVER_LEARN
2, and a client's PARAM_SET replaces it. ``_written`` is the parameter's value as last seen
here, so that the vehicle's own writes are not taken for a client's.
"""

from __future__ import annotations

import math

from sitl_mock import physics
from sitl_mock.derived import Derived
from sitl_mock.params import ParamStore
from sitl_mock.shaping import is_zero
from sitl_mock.vertical import (
    THROTTLE_CUTOFF_HZ,
    Motors,
    PosControlU,
    throttle_boosted,
    thrust_to_actuator,
)


class Propulsion:
    """The motors, fed by ``zctl`` (the vehicle's vertical controller, which it owns)."""

    def __init__(self, params: ParamStore, zctl: PosControlU) -> None:
        self.params = params
        self.zctl = zctl
        self.motors = Motors(params.get("MOT_THST_HOVER"))
        self._written = params.get("MOT_THST_HOVER")
        self._push_s = 0.0

    def take_param(self, hover_param: float) -> None:
        """MOT_THST_HOVER as now stored: a client set it, the autopilot takes the new value."""
        if hover_param != self._written:
            self.motors.hover = min(max(hover_param, 0.125), 0.6875)
            self._written = hover_param

    def learn_hover(
        self, now_s: float, dt: float, s: physics.State, learn: int, manual_throttle: bool
    ) -> None:
        """Copter::update_throttle_hover (MOT_HOVER_LEARN ``learn`` != 0): learn in a level,
        steady hover of an auto-throttle mode (desired climb rate exactly zero, |vz| < 0.6 m/s,
        roll and pitch < 5°); the parameter reads the live value within a second."""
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
        if now_s - self._push_s >= 1.0:
            self._push_s = now_s
            if abs(self.motors.hover - self._written) > 1e-6:
                self.params.set_volatile("MOT_THST_HOVER", self.motors.hover)
                self._written = self.params.get("MOT_THST_HOVER")

    def disarmed(self) -> None:
        """Motors off; AP_MotorsMulticopter::save_params_on_disarm keeps a learned hover."""
        self.motors.reset(0.0)
        if int(self.params.get("MOT_HOVER_LEARN")) == 2:
            self.params.set("MOT_THST_HOVER", self.motors.hover)
            self._written = self.params.get("MOT_THST_HOVER")

    def idle_thrust(self, d: Derived) -> float:
        """Rotor thrust at MOT_SPIN_ARM [N] (armed on the ground: no lift)."""
        return physics.rotor_thrust(d.spin[3], d.phys)

    def throttle_path(
        self,
        manual: float | None,
        roll: float,
        pitch: float,
        s: physics.State,
        accel_up_meas_m_s2: float,
        d: Derived,
        dt: float,
    ) -> tuple[float, bool]:
        """Rotor thrust [N] for this step, and whether the vehicle is trying to descend.

        The throttle is ``zctl``'s, or ``manual`` (stick, thrust target; PILOT_THR_FILT 0: not
        filtered, and later auto modes start from it); then angle boost, the motors' throttle
        filter and the thrust curve."""
        zc, m = self.zctl, self.motors
        if manual is None:
            thr = zc.update(
                s.altitude_m,
                -s.vel_ned_m_s[2],
                accel_up_meas_m_s2,
                m.hover,
                m.limit_lower,
                m.limit_upper,
                dt,
            )
            cutoff = THROTTLE_CUTOFF_HZ
            descending = not zc.climbing_demand
        else:
            thr = manual
            zc.throttle_in = thr
            cutoff = 0.0
            descending = thr * d.phys.thrust_max_n < d.nominal_mass_kg * d.phys.gravity_m_s2
        m.set_throttle(throttle_boosted(thr, roll, pitch), cutoff)
        out = m.output(dt)
        spin_min, spin_max, expo, _ = d.spin
        thrust = physics.rotor_thrust(thrust_to_actuator(out, spin_min, spin_max, expo), d.phys)
        return thrust, descending
