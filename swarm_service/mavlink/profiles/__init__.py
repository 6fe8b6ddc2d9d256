"""Autopilot profiles: one object per flight stack, chosen from the autopilot's HEARTBEAT.

A new flight stack is one module here (a subclass of :class:`AutopilotProfile`) plus one row
in :data:`PROFILES`.  :func:`select_profile` picks the profile from the HEARTBEAT's
``autopilot`` field (MAV_AUTOPILOT), unless a per-agent override names one::

    select_profile(hb.autopilot)              # "auto"
    select_profile(hb.autopilot, "px4")       # a bridge that reports MAV_AUTOPILOT_GENERIC
"""

from __future__ import annotations

from swarm_service.mavlink.profiles.arducopter import ARDUCOPTER_GUIDED, ArduCopterGuided
from swarm_service.mavlink.profiles.base import (
    AutopilotProfile,
    FlightLink,
    FlightPrep,
    FlightPrepProgress,
    ProgressCallback,
)
from swarm_service.mavlink.profiles.px4 import PX4_OFFBOARD, Px4Offboard
from swarm_service.mavlink.telemetry import Heartbeat

__all__ = [
    "ARDUCOPTER_GUIDED",
    "AUTO",
    "DEFAULT_PROFILE",
    "PROFILES",
    "PX4_OFFBOARD",
    "ArduCopterGuided",
    "AutopilotProfile",
    "FlightLink",
    "FlightPrep",
    "FlightPrepProgress",
    "ProgressCallback",
    "Px4Offboard",
    "mode_name",
    "profile_for_autopilot",
    "select_profile",
]

PROFILES: dict[str, AutopilotProfile] = {
    ARDUCOPTER_GUIDED.key: ARDUCOPTER_GUIDED,
    PX4_OFFBOARD.key: PX4_OFFBOARD,
}
"""Every profile by its configuration value (``autopilot = "ardupilot" | "px4"``)."""

AUTO = "auto"
"""The override value that means: choose from the HEARTBEAT."""

DEFAULT_PROFILE = ARDUCOPTER_GUIDED
"""For an autopilot field no profile answers to (what every non-PX4 autopilot got before
profiles existed); an override names the right one."""

_BY_AUTOPILOT = {p.mav_autopilot: p for p in PROFILES.values()}


def profile_for_autopilot(autopilot: int) -> AutopilotProfile | None:
    """The profile whose flight stack reports ``autopilot`` (MAV_AUTOPILOT), if any."""
    return _BY_AUTOPILOT.get(autopilot)


def select_profile(autopilot: int, override: str = AUTO) -> AutopilotProfile:
    """The profile to fly a vehicle whose HEARTBEAT says ``autopilot``.

    ``override`` is ``"auto"`` or a key of :data:`PROFILES`; anything else is a ValueError
    naming the choices (a config parser checks it first and names the key).
    """
    if override != AUTO:
        try:
            return PROFILES[override]
        except KeyError:
            choices = ", ".join(repr(k) for k in (AUTO, *PROFILES))
            raise ValueError(f"autopilot must be one of {choices}, got {override!r}") from None
    return profile_for_autopilot(autopilot) or DEFAULT_PROFILE


def mode_name(hb: Heartbeat) -> str:
    """The flight mode ``hb`` shows, named by its own flight stack; ``"CUSTOM_<n>"`` when no
    profile answers to its autopilot field."""
    profile = profile_for_autopilot(hb.autopilot)
    return profile.mode_name(hb) if profile is not None else f"CUSTOM_{hb.custom_mode}"
