"""The loops between a flight mode and the rotors: the mode table, the horizontal
position/velocity controller, AC_PosControl's U axis, lean angles and the throttle path.

ArduCopter runs them in this order each loop: the mode's ``run()`` feeds the position
controllers (mode.cpp and mode_*.cpp), the attitude controller turns the horizontal
acceleration into lean angles, and AP_Motors turns the throttle into rotor thrust.
"""

from __future__ import annotations

from dataclasses import replace

from sitl_mock import physics
from sitl_mock.control import PosVelController, lean_angles
from sitl_mock.derived import Derived
from sitl_mock.modes import PILOT_SHAPED_MODES, Demand, FlightModes, Mode, ModeInput
from sitl_mock.params import ParamStore
from sitl_mock.propulsion import Propulsion
from sitl_mock.sensors import Sensors
from sitl_mock.setpoints import GuidedTarget, Vec3
from sitl_mock.vertical import PosControlU


class FlightControl:
    """From a flight mode's demand to the airframe's command, and the loops' own state.

    Separate from the vehicle because it makes no autopilot decision: given the state, the
    mode and the target it computes one command. When the loops start again (a new mode or
    GUIDED sub-mode, arming, takeoff) is the vehicle's call, through :meth:`restart` and
    :meth:`init_z`."""

    def __init__(self, params: ParamStore, sensors: Sensors) -> None:
        self.sensors = sensors
        """The IMU the vertical loop reads (its filtered vertical acceleration)."""
        self.ctrl = PosVelController()
        """Horizontal position/velocity loops (the vertical axis is ``zctl``)."""
        self.zctl = PosControlU()
        """ArduCopter's vertical position controller (AC_PosControl U axis)."""
        self.modes = FlightModes(params, self.ctrl, self.zctl)
        self.propulsion = Propulsion(params, self.zctl)
        self.motors = self.propulsion.motors
        self._zlim: tuple[float, float, float] | None = None

    def configure(self, d: Derived) -> None:
        """Hand the parameters' gains to the loops that hold them."""
        self.ctrl.gains = replace(self.ctrl.gains, kp_pos_xy=d.pos_xy_p, kp_vel_xy=d.vel_xy_p)
        self.zctl.configure(d.vertical)
        self._zlim = None  # re-apply the shaping limits (the jerk cap depends on the gains)
        self.propulsion.take_param(d.hover_param)

    def init_z(self, s: physics.State, throttle: float | None = None) -> None:
        """AC_PosControl::init_U_controller at state ``s``: a flight mode or a GUIDED sub-mode
        starts (ModeGuided::pva_control_start), or a takeoff begins. ``throttle`` is the
        throttle to continue from (default: the last one asked for)."""
        thr = self.zctl.throttle_in if throttle is None else throttle
        accel_up = self.sensors.accel_up_m_s2
        self.zctl.init(s.altitude_m, -s.vel_ned_m_s[2], accel_up, thr, self.motors.hover)

    def restart(self, s: physics.State) -> None:
        """Both axes start again from state ``s`` (a new flight mode or GUIDED sub-mode)."""
        self.ctrl.reset(s.pos_ned_m, s.vel_ned_m_s)
        self.init_z(s)

    def command(
        self,
        mode: Mode,
        s: physics.State,
        target: GuidedTarget,
        home_ned_m: Vec3,
        rc_throttle_pwm: int,
        d: Derived,
        dt: float,
    ) -> tuple[physics.Command, bool]:
        """Inner-loop command for this step and whether the vehicle is trying to descend:
        the mode's demand, then the throttle path to the rotors."""
        zlim = d.z_pilot if mode in PILOT_SHAPED_MODES else d.z_auto
        if zlim != self._zlim:
            self.zctl.set_limits(*zlim)
            self._zlim = zlim
        demand = self.modes.demand(
            mode,
            ModeInput(
                dt=dt,
                state=s,
                target=target,
                limits=d.limits,
                home_ned_m=home_ned_m,
                rc_throttle_pwm=rc_throttle_pwm,
                hover=self.motors.hover,
                pilot_up_m_s=d.pilot_up_m_s,
                pilot_dn_m_s=d.pilot_dn_m_s,
            ),
        )
        return self._actuate(demand, s, d, dt)

    def _actuate(
        self, demand: Demand, s: physics.State, d: Derived, dt: float
    ) -> tuple[physics.Command, bool]:
        """Lean angles from the demanded acceleration, throttle from ``zctl`` (or the mode's
        own), the motors' throttle path and thrust curve → the airframe's command."""
        g = d.phys.gravity_m_s2
        yaw_cmd = s.yaw_rad if demand.yaw_rad is None else demand.yaw_rad
        if demand.attitude is None:
            roll, pitch = lean_angles(demand.accel_ne, yaw_cmd, g, d.limits.angle_max_rad)
        else:
            roll, pitch = demand.attitude
        thrust, descending = self.propulsion.throttle_path(
            demand.throttle, roll, pitch, s, self.sensors.accel_up_m_s2, d, dt
        )
        cmd = physics.Command(thrust_n=thrust, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw_cmd)
        return cmd, descending

    def idle(self, s: physics.State, d: Derived) -> physics.Command:
        """Armed on the ground: motors at MOT_SPIN_ARM, no lift."""
        self.motors.reset(0.0)
        self.zctl.throttle_in = 0.0
        return physics.Command(thrust_n=self.propulsion.idle_thrust(d), yaw_rad=s.yaw_rad)
