"""PX4 flown in OFFBOARD by an onboard computer.

Modes: ``custom_mode`` packs the main mode in bits 16–23 and the sub mode in bits 24–31
(``px4_custom_mode.h``); OFFBOARD is main mode 6.  In our control: armed and OFFBOARD.

Preparation (:meth:`Px4Offboard.prepare_for_flight`): PX4 refuses OFFBOARD unless setpoints
already stream (faster than 2 Hz, ``COM_OF_LOSS_T``), and takes off by setpoints, not by
MAV_CMD_NAV_TAKEOFF.  So: stream a position target above where the vehicle stands at the start
altitude at 10 Hz (kept up while every command waits for its ACK), then OFFBOARD, arm, climb
by that target.  Written from PX4's offboard documentation and its ROS 2 offboard example;
it is unit-tested against a scripted PX4-like fake only, never flown against PX4 SITL.

Limits (multicopter position control): ``MPC_ACC_UP_MAX``, ``MPC_ACC_DOWN_MAX`` (m/s²),
``MPC_Z_VEL_MAX_UP`` / ``MPC_Z_VEL_MAX_DN`` (m/s), ``COM_OF_LOSS_T`` (s).
Landing: MAV_CMD_NAV_LAND (PX4 has no mode-change fallback worth taking).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.limits import (
    AutopilotLimits,
    ParamRead,
    fallback,
    finite,
    missing_names,
    positive,
    read_values,
)
from swarm_service.mavlink.profiles.base import (
    AutopilotProfile,
    CommandLink,
    FlightLink,
    FlightPrep,
)
from swarm_service.mavlink.setpoints import position_target
from swarm_service.mavlink.telemetry import CommandAck, Heartbeat, LocalPosition

MAV_AUTOPILOT_PX4 = 12

#: PX4 main modes (px4_custom_mode.h); custom_mode = main_mode << 16 | sub_mode << 24.
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
}
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
_MAIN_MODE_MASK = 0x00FF0000

PX4_PARAMS = ("MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
              "COM_OF_LOSS_T")

SETPOINT_PERIOD_S = 0.1
"""Setpoints stream at 10 Hz during the preparation (PX4 wants > 2 Hz)."""
STREAM_BEFORE_OFFBOARD_S = 1.0
"""How long setpoints stream before OFFBOARD is asked for."""


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 HEARTBEAT/SET_MODE custom_mode: bytes 2 and 3 of the little-endian uint32."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name, e.g. ``"OFFBOARD"`` or ``"AUTO.LAND"``."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MAIN_{main}")
    if main == PX4_MAIN_MODE_AUTO:
        name += "." + PX4_AUTO_SUB_MODES.get(sub, f"SUB_{sub}")
    return name


def set_mode(main_mode: int, sub_mode: int = 0) -> cmds.CommandSpec:
    """MAV_CMD_DO_SET_MODE for PX4: param2 = main mode, param3 = sub mode."""
    return cmds.do_set_mode(f"px4 main={main_mode} sub={sub_mode}", float(main_mode),
                            float(sub_mode))


def px4_limits(p: Mapping[str, float | None]) -> AutopilotLimits:
    """Derive the limits from PX4 parameter values (None: not read)."""
    missing = missing_names(p, PX4_PARAMS)
    if len(missing) == len(PX4_PARAMS):
        return fallback(missing)
    return AutopilotLimits(
        accel_up_mps2=positive(p, "MPC_ACC_UP_MAX"),
        accel_down_mps2=positive(p, "MPC_ACC_DOWN_MAX"),
        climb_max_mps=positive(p, "MPC_Z_VEL_MAX_UP"),
        descent_max_mps=positive(p, "MPC_Z_VEL_MAX_DN"),
        setpoint_timeout_s=finite(p, "COM_OF_LOSS_T"),
        source="autopilot" if not missing else "partly read", missing=missing)


class _SetpointStream:
    """Resends one position target at most every :data:`SETPOINT_PERIOD_S` when called."""

    def __init__(self, link: FlightLink, north_m: float, east_m: float, altitude_m: float):
        self.link = link
        self.where = (north_m, east_m, altitude_m)
        self.sent = 0
        self._last = -math.inf

    def __call__(self) -> None:
        if self.link.now() - self._last < SETPOINT_PERIOD_S:
            return
        self._last = self.link.now()
        target = position_target(*self.where, target_system=self.link.sysid,
                                 target_component=self.link.target_component,
                                 time_boot_ms=self.link.time_boot_ms())
        if self.link.send_target(target):
            self.sent += 1


class Px4Offboard(AutopilotProfile):
    """PX4 in OFFBOARD: acceleration setpoints through the multicopter position control."""

    key: ClassVar[str] = "px4"
    label: ClassVar[str] = "PX4"
    mav_autopilot: ClassVar[int] = MAV_AUTOPILOT_PX4
    control_mode: ClassVar[str] = "OFFBOARD"
    setpoint_timeout_param: ClassVar[str] = "COM_OF_LOSS_T"

    def mode_name(self, hb: Heartbeat) -> str:
        return px4_mode_name(hb.custom_mode)

    def in_control_mode(self, hb: Heartbeat) -> bool:
        return (hb.custom_mode & _MAIN_MODE_MASK) == px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)

    def control_mode_command(self) -> cmds.CommandSpec:
        return set_mode(PX4_MAIN_MODE_OFFBOARD)

    def read_limits(self, read: ParamRead) -> AutopilotLimits:
        return px4_limits(read_values(read, PX4_PARAMS))

    def land(self, link: CommandLink) -> CommandAck:
        return link.command_long(cmds.land())

    def prepare_for_flight(self, link: FlightLink, prep: FlightPrep) -> LocalPosition:
        """Stream a target at the start altitude above where the vehicle stands, then
        OFFBOARD → arm → climb by that target, retrying politely (untested on PX4 SITL)."""
        here = prep.wait_position()
        stream = _SetpointStream(link, here.north_m, here.east_m, prep.start_alt_m)

        def attempt(p: FlightPrep) -> LocalPosition:
            p.ensure_control_mode(self)
            p.ensure_armed()
            return p.climb()

        with link.while_waiting(stream):
            stream()
            link.pause(min(STREAM_BEFORE_OFFBOARD_S, prep.remaining_s(0.0)))
            return prep.run(attempt)


PX4_OFFBOARD = Px4Offboard()
