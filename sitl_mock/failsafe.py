"""ArduCopter's GCS failsafe: when it triggers, and what it does then.

FS_GCS_ENABLE != 0 and heartbeats from MAV_GCS_SYSID seen once and then missing for
FS_GCS_TIMEOUT s → disarm if landed, else RTL or LAND by FS_GCS_ENABLE, unless FS_OPTIONS bits
3, 4 let a landing or a pilot mode continue (events.cpp, failsafe_gcs_on_event). The decision
is pure; the vehicle carries it out (disarm, mode change, STATUSTEXT).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from sitl_mock.modes import PILOT_MODES, Mode

FS_OPTION_CONTINUE_LANDING = 8
FS_OPTION_CONTINUE_PILOT = 16


class Transition(Enum):
    NONE = 0
    TRIGGERED = 1
    CLEARED = 2


@dataclass(frozen=True, slots=True)
class Response:
    """What the vehicle does when the failsafe triggers."""

    text: str | None = None
    """STATUSTEXT (WARNING) to send."""
    disarm: bool = False
    mode: Mode | None = None


class GcsFailsafe:
    """Tracks the GCS's heartbeats; ``update`` says when the failsafe triggers or clears."""

    def __init__(self) -> None:
        self.last_seen_s: float | None = None
        """Last HEARTBEAT from MAV_GCS_SYSID [s since boot]; None until the first one."""
        self.active = False

    def heartbeat(self, now_s: float) -> None:
        self.last_seen_s = now_s

    def update(self, now_s: float, enable: float, timeout_s: float) -> Transition:
        """Disabled, or no GCS seen yet: quietly off."""
        if enable == 0 or self.last_seen_s is None:
            self.active = False
            return Transition.NONE
        silent = now_s - self.last_seen_s
        timeout = max(timeout_s, 0.0)
        if silent < timeout and self.active:
            self.active = False
            return Transition.CLEARED
        if silent > timeout and not self.active:
            self.active = True
            return Transition.TRIGGERED
        return Transition.NONE


def gcs_failsafe_response(
    armed: bool, landed: bool, mode: Mode, fs_enable: int, options: int, ekf_ready: bool
) -> Response:
    """The action for FS_GCS_ENABLE ``fs_enable`` (4, 5: LAND; otherwise RTL, or LAND without
    a position estimate) and FS_OPTIONS ``options``."""
    if not armed:
        return Response()
    if landed:
        return Response(disarm=True)
    if mode == Mode.LAND and options & FS_OPTION_CONTINUE_LANDING:
        return Response("GCS Failsafe - Continuing Landing")
    if mode in PILOT_MODES and options & FS_OPTION_CONTINUE_PILOT:
        return Response("GCS Failsafe - Continuing Pilot Control")
    if fs_enable in (4, 5):
        return Response("GCS Failsafe On: LAND", mode=Mode.LAND)
    return Response("GCS Failsafe On: RTL", mode=Mode.RTL if ekf_ready else Mode.LAND)
