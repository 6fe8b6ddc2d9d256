"""Armed or not, landed or not: ArduCopter's arming checks, land detector and auto-disarm.

AP_Arming_Copter.cpp (pre-arm checks, the modes that allow arming), mode.cpp
(``Mode::do_user_takeoff``: armed, landed, a takeoff mode, an altitude above the current one),
land_detector.cpp (``update_land_detector``: ~1 s on the ground with low thrust) and motors.cpp
(``auto_disarm_check``: DISARM_DELAY s landed).
"""

from __future__ import annotations

from dataclasses import dataclass

from sitl_mock.modes import (
    MODES_ALLOWING_ARMING,
    MODES_REQUIRING_POSITION,
    MODES_WITH_TAKEOFF,
    PILOT_MODES,
    Mode,
)
from sitl_mock.params import ParamStore

FORCE_ARM_MAGIC = 2989.0
FORCE_DISARM_MAGIC = 21196.0
LAND_DETECT_S = 1.0
LIFT_OFF_PWM = 1600
"""Throttle stick [µs] above which a pilot mode leaves the ground."""


@dataclass(frozen=True, slots=True)
class GroundStep:
    """What one step armed on the ground asks of the vehicle."""

    lift_off: bool = False
    """A pilot mode with the stick up: start the climb."""
    disarm_reason: str | None = None
    """Disarm now ("landed", "auto-disarm")."""


class Arming:
    """The two flags every other part asks about, ``armed`` and ``land_complete``, and every
    rule that changes them.

    Separate from the vehicle because these rules form one state machine (disarmed → armed
    on the ground → flying → landed → disarmed) with its own timers, while what a transition
    means for the loops (home, controller restarts, motors) is the vehicle's: each method here
    changes only the flags and says whether, or why not."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.armed = False
        self.land_complete = True
        self._landed_timer_s = 0.0
        self._disarm_timer_s = 0.0

    def prearm_failure(self, mode: Mode, ekf_ready: bool) -> str | None:
        """The "PreArm:" STATUSTEXT of the first failing check (ARMING_CHECK 0: none)."""
        if self.params.get("ARMING_CHECK") == 0:
            return None
        if not ekf_ready:
            if mode in MODES_REQUIRING_POSITION:
                return "PreArm: Need Position Estimate"
            return "PreArm: EKF attitude is bad"
        return None

    def arm(self, mode: Mode, ekf_ready: bool, force: bool) -> str | None:
        """Arm a disarmed vehicle (``force``: skip the pre-arm checks); the CRITICAL text
        saying why not, or None when armed."""
        if mode not in MODES_ALLOWING_ARMING:
            return "Arm: Mode not armable"
        if not force:
            failure = self.prearm_failure(mode, ekf_ready)
            if failure is not None:
                return failure
        self.armed = True
        self.land_complete = True
        self._disarm_timer_s = 0.0
        return None

    def disarm(self, force: bool, on_ground: bool) -> str | None:
        """Disarm an armed vehicle, refused while flying unless ``force``; the CRITICAL text
        saying why not, or None when disarmed."""
        if not force and not self.land_complete:
            return "Disarm: vehicle is flying"
        self.armed = False
        self.land_complete = on_ground
        return None

    def takeoff(self, mode: Mode, alt_m: float, altitude_m: float) -> bool:
        """NAV_TAKEOFF to ``alt_m`` from ``altitude_m`` [m above home]: armed, landed, a
        takeoff mode and a higher target, or False."""
        if not self.armed or not self.land_complete or mode not in MODES_WITH_TAKEOFF:
            return False
        if alt_m <= altitude_m:
            return False
        self.land_complete = False
        self._landed_timer_s = 0.0
        return True

    def on_ground(self, mode: Mode, rc_throttle_pwm: int, landing: bool, dt: float) -> GroundStep:
        """One step armed and landed: a pilot mode lifts off with the stick above mid;
        touchdown in a landing mode, or DISARM_DELAY s landed, disarms."""
        lift_off = mode in PILOT_MODES and rc_throttle_pwm > LIFT_OFF_PWM
        if lift_off:
            self.land_complete = False
        self._disarm_timer_s += dt
        delay = self.params.get("DISARM_DELAY")
        if landing:
            return GroundStep(lift_off, "landed")
        if delay > 0 and self._disarm_timer_s >= delay:
            return GroundStep(lift_off, "auto-disarm")
        return GroundStep(lift_off)

    def in_flight(self) -> None:
        """One step armed and flying: the auto-disarm timer starts again on landing."""
        self._disarm_timer_s = 0.0

    def detect_landing(
        self, on_ground: bool, descending: bool, taking_off: bool, dt: float
    ) -> None:
        """The land detector, after the airframe's step: on the ground, not pushing up and not
        in a takeoff for LAND_DETECT_S → landed."""
        if self.armed and not self.land_complete:
            if on_ground and descending and not taking_off:
                self._landed_timer_s += dt
                if self._landed_timer_s >= LAND_DETECT_S:
                    self.land_complete = True
                    self._disarm_timer_s = 0.0
            else:
                self._landed_timer_s = 0.0
        elif not self.armed:
            self.land_complete = True
