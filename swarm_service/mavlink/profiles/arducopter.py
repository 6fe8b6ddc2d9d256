"""ArduCopter flown in GUIDED by an onboard computer.

Modes: ``custom_mode`` is ArduCopter's ``Mode::Number`` (ArduCopter/mode.h); GUIDED is 4.
In our control: armed and GUIDED.  Preparation (:meth:`ArduCopterGuided.prepare_for_flight`):
GUIDED, arm, MAV_CMD_NAV_TAKEOFF, climb to the start altitude, retrying politely; setpoints
start afterwards (GUIDED holds position without them).  Landing: MAV_CMD_NAV_LAND, else
DO_SET_MODE LAND.

Limits (ArduCopter 4.x, checked in 4.7.0-dev sources):

* ``GUIDED`` hands an acceleration target to ``AC_PosControl::input_accel_U_m``, which shapes
  it with ``shape_accel`` at the jerk ``_jerk_max_u_msss``.  ``set_max_speed_accel_U_m``
  derives that jerk as ``PSC_JERK_Z`` bounded by the acceleration PID's filters:
  ``min(PSC_JERK_Z, min(g, a_max) · 2π · f / 5)`` for ``f`` = ``PSC_ACCZ_FLTT`` and
  ``PSC_ACCZ_FLTE`` where positive, with ``a_max`` = ``WPNAV_ACCEL_Z`` (GUIDED sets the
  position controller's limits from the waypoint navigator's).  Measured on real SITL:
  ``PSC_JERK_Z`` = 50 flew at ~25 m/s³ = 1 m/s² · 2π · 20 Hz / 5.
* No acceleration bound applies to the shaped target itself (steps of 4.4 m/s² were flown
  unsaturated); the thrust does: full throttle gives about ``g (1 / MOT_THST_HOVER − 1)``
  upwards.  Climb and descent rates for GUIDED position/velocity targets are
  ``WPNAV_SPEED_UP`` / ``WPNAV_SPEED_DN`` (cm/s); the agent keeps to them too.
* ``GUID_TIMEOUT`` (s): how long the last acceleration target is flown without a new one.
* Fence: ``FENCE_ENABLE``, ``FENCE_TYPE`` bit 0 = maximum altitude ``FENCE_ALT_MAX`` (m).
* GCS failsafe: ``FS_GCS_ENABLE``; only HEARTBEATs whose *system* id is ``MAV_GCS_SYSID``
  (4.7; before: ``SYSID_MYGCS``) count (``GCS_MAVLINK::handle_heartbeat``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.errors import CommandUnsupported
from swarm_service.mavlink.limits import (
    CONSERVATIVE,
    GRAVITY_MPS2,
    AutopilotLimits,
    ParamRead,
    fallback,
    finite,
    missing_names,
    positive,
    read_first,
    read_values,
)
from swarm_service.mavlink.profiles.base import (
    AutopilotProfile,
    CommandLink,
    FlightLink,
    FlightPrep,
)
from swarm_service.mavlink.telemetry import CommandAck, Heartbeat, LocalPosition

MAV_AUTOPILOT_ARDUPILOTMEGA = 3

#: MAV_TYPE values ArduCopter reports (quad, coaxial, heli, hexa, octo, tri, dodeca, deca).
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})

#: ArduCopter custom_mode numbers (ArduCopter/mode.h ``Mode::Number``).
COPTER_MODES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
COPTER_MODE_GUIDED = 4
COPTER_MODE_LAND = 9

ARDUCOPTER_PARAMS = (
    "PSC_JERK_Z", "PSC_ACCZ_FLTT", "PSC_ACCZ_FLTE", "WPNAV_ACCEL_Z", "WPNAV_SPEED_UP",
    "WPNAV_SPEED_DN", "MOT_THST_HOVER", "GUID_TIMEOUT", "FENCE_ENABLE", "FENCE_TYPE",
    "FENCE_ALT_MAX", "FS_GCS_ENABLE",
)
"""Parameters read from an ArduCopter (``MAV_GCS_SYSID`` is read by either of its names)."""
GCS_SYSID_NAMES = ("MAV_GCS_SYSID", "SYSID_MYGCS")
"""ArduPilot 4.7 renamed ``SYSID_MYGCS`` to ``MAV_GCS_SYSID`` (and ``SYSID_THISMAV`` to
``MAV_SYSID``): the new name first, the old one where it is not known."""


def copter_mode_name(custom_mode: int) -> str:
    """ArduCopter mode name for a custom_mode number (``"MODE_<n>"`` when unknown)."""
    return COPTER_MODES.get(custom_mode, f"MODE_{custom_mode}")


def set_mode(custom_mode: int) -> cmds.CommandSpec:
    """MAV_CMD_DO_SET_MODE with an ArduCopter custom mode number (param2)."""
    return cmds.do_set_mode(copter_mode_name(custom_mode), float(custom_mode))


def arducopter_limits(p: Mapping[str, float | None]) -> AutopilotLimits:
    """Derive the limits from ArduCopter parameter values (None: not read)."""
    missing = missing_names(p, (*ARDUCOPTER_PARAMS, "MAV_GCS_SYSID"))
    if finite(p, "PSC_JERK_Z") is None and finite(p, "WPNAV_ACCEL_Z") is None:
        return fallback(missing)
    jerk = positive(p, "PSC_JERK_Z")
    if not math.isfinite(jerk):
        jerk = CONSERVATIVE.jerk_mps3
    a_max = positive(p, "WPNAV_ACCEL_Z", 0.01)
    if not math.isfinite(a_max):
        a_max = CONSERVATIVE.accel_up_mps2
    for f in ("PSC_ACCZ_FLTT", "PSC_ACCZ_FLTE"):
        hz = finite(p, f)
        if hz is not None and hz > 0:
            jerk = min(jerk, min(GRAVITY_MPS2, a_max) * 2.0 * math.pi * hz / 5.0)
    hover = finite(p, "MOT_THST_HOVER")
    a_up = (GRAVITY_MPS2 * (1.0 / hover - 1.0) if hover is not None and 0.05 < hover < 0.95
            else math.inf)
    fence = None
    fe, ft, fa = finite(p, "FENCE_ENABLE"), finite(p, "FENCE_TYPE"), finite(p, "FENCE_ALT_MAX")
    if fe and ft is not None and int(ft) & 1 and fa is not None:
        fence = fa
    gcs = finite(p, "MAV_GCS_SYSID")
    return AutopilotLimits(
        jerk_mps3=jerk, accel_up_mps2=a_up, accel_down_mps2=GRAVITY_MPS2,
        climb_max_mps=positive(p, "WPNAV_SPEED_UP", 0.01),
        descent_max_mps=positive(p, "WPNAV_SPEED_DN", 0.01),
        setpoint_timeout_s=finite(p, "GUID_TIMEOUT"), fence_alt_max_m=fence,
        gcs_failsafe=bool(finite(p, "FS_GCS_ENABLE")),
        gcs_sysid=int(gcs) if gcs is not None else None,
        source="autopilot" if not missing else "partly read", missing=missing)


class ArduCopterGuided(AutopilotProfile):
    """ArduCopter in GUIDED: acceleration targets through ``AC_PosControl``."""

    key: ClassVar[str] = "ardupilot"
    label: ClassVar[str] = "ArduPilot"
    mav_autopilot: ClassVar[int] = MAV_AUTOPILOT_ARDUPILOTMEGA
    control_mode: ClassVar[str] = "GUIDED"
    setpoint_timeout_param: ClassVar[str] = "GUID_TIMEOUT"

    def mode_name(self, hb: Heartbeat) -> str:
        """ArduCopter's name for the mode; ``"CUSTOM_<n>"`` for other ArduPilot vehicles
        (plane, rover), whose numbers mean other modes."""
        if hb.vehicle_type in COPTER_TYPES:
            return copter_mode_name(hb.custom_mode)
        return f"CUSTOM_{hb.custom_mode}"

    def in_control_mode(self, hb: Heartbeat) -> bool:
        return hb.custom_mode == COPTER_MODE_GUIDED

    def control_mode_command(self) -> cmds.CommandSpec:
        return set_mode(COPTER_MODE_GUIDED)

    def read_limits(self, read: ParamRead) -> AutopilotLimits:
        values = read_values(read, ARDUCOPTER_PARAMS)
        if any(v is not None for v in values.values()):
            gcs = read_first(read, GCS_SYSID_NAMES)
            if gcs is not None:
                values["MAV_GCS_SYSID"] = gcs
        return arducopter_limits(values)

    def land(self, link: CommandLink) -> CommandAck:
        """MAV_CMD_NAV_LAND here; DO_SET_MODE LAND where NAV_LAND is unsupported."""
        try:
            return link.command_long(cmds.land())
        except CommandUnsupported:
            return link.command_long(set_mode(COPTER_MODE_LAND))

    def prepare_for_flight(self, link: FlightLink, prep: FlightPrep) -> LocalPosition:
        """GUIDED → arm → takeoff → climb to the start altitude, retrying politely.

        Real ArduCopter needs ~40 s of EKF start-up: until then GUIDED and arming are refused
        (FAILED / TEMPORARILY_REJECTED, with "PreArm: …" STATUSTEXTs), and an armed copter
        that does not take off disarms itself: the next attempt arms and takes off again.
        """

        def attempt(p: FlightPrep) -> LocalPosition:
            p.ensure_control_mode(self)
            p.ensure_armed()
            if p.below_start_altitude():
                p.report("takeoff", f"takeoff to {p.start_alt_m:g} m")
                link.takeoff(p.start_alt_m)
            return p.climb()

        return prep.run(attempt)


ARDUCOPTER_GUIDED = ArduCopterGuided()
