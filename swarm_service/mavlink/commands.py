"""Pure command builders and the COMMAND_ACK state machine.

A command is a :class:`CommandSpec` (name for errors, MAV_CMD number, seven float params).
:class:`AckWaiter` decides, from the acknowledgements fed to it and the clock values passed to
it, when to (re)send, when to give up and what to raise.  The I/O shell in ``commander.py`` only
sends what it says and feeds it what arrives, so the retry/timeout behaviour is unit-tested
without sockets or sleeps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from swarm_service.mavlink.errors import CommandTimeout, SetpointError, rejection_for
from swarm_service.mavlink.telemetry import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MSG_ID_AUTOPILOT_VERSION,
    CommandAck,
)

# MAV_CMD numbers (common.xml).
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

ARM_FORCE_MAGIC = 21196.0  # param2 of COMPONENT_ARM_DISARM that bypasses pre-arm checks

# MAV_RESULT
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5

# MAV_DATA_STREAM ids for the REQUEST_DATA_STREAM fallback, and the message ids ArduPilot
# sends in each stream (ArduCopter/GCS_Mavlink.cpp STREAM_*_msgs).
MAV_DATA_STREAM_EXTENDED_STATUS = 2  # SYS_STATUS, ...
MAV_DATA_STREAM_POSITION = 6  # GLOBAL_POSITION_INT, LOCAL_POSITION_NED
MAV_DATA_STREAM_EXTRA1 = 10  # ATTITUDE, ...
MAV_DATA_STREAM_EXTRA3 = 12  # EKF_STATUS_REPORT, ...
DATA_STREAM_OF_MESSAGE: dict[int, int] = {
    1: MAV_DATA_STREAM_EXTENDED_STATUS,
    32: MAV_DATA_STREAM_POSITION,
    30: MAV_DATA_STREAM_EXTRA1,
    193: MAV_DATA_STREAM_EXTRA3,
}

Params = tuple[float, float, float, float, float, float, float]


class CommandSpec(NamedTuple):
    """One COMMAND_LONG: ``name`` names it in errors, ``params`` are param1..param7."""

    name: str
    command: int
    params: Params


def _params(*values: float) -> Params:
    padded = [float(v) for v in values] + [0.0] * (7 - len(values))
    p1, p2, p3, p4, p5, p6, p7 = padded
    return (p1, p2, p3, p4, p5, p6, p7)


def do_set_mode(name: str, *custom: float) -> CommandSpec:
    """MAV_CMD_DO_SET_MODE with the custom-mode flag and the flight stack's own numbers in
    param2.. (each autopilot profile says what they mean); ``name`` names it in errors."""
    return CommandSpec(
        f"set_mode {name}",
        MAV_CMD_DO_SET_MODE,
        _params(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *custom),
    )


def arm(force: bool = False) -> CommandSpec:
    """MAV_CMD_COMPONENT_ARM_DISARM param1=1; ``force`` skips pre-arm checks (21196)."""
    return CommandSpec(
        "arm (forced)" if force else "arm",
        MAV_CMD_COMPONENT_ARM_DISARM,
        _params(1.0, ARM_FORCE_MAGIC if force else 0.0),
    )


def disarm(force: bool = False) -> CommandSpec:
    """MAV_CMD_COMPONENT_ARM_DISARM param1=0; ``force`` disarms even in flight."""
    return CommandSpec(
        "disarm (forced)" if force else "disarm",
        MAV_CMD_COMPONENT_ARM_DISARM,
        _params(0.0, ARM_FORCE_MAGIC if force else 0.0),
    )


def takeoff(altitude_m: float) -> CommandSpec:
    """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above home [m; up-positive] (param7)."""
    if not math.isfinite(altitude_m) or altitude_m <= 0:
        raise SetpointError(f"takeoff altitude_m must be finite and > 0, got {altitude_m!r}")
    return CommandSpec(
        f"takeoff {altitude_m:g} m",
        MAV_CMD_NAV_TAKEOFF,
        _params(0, 0, 0, math.nan, 0, 0, altitude_m),
    )


def land() -> CommandSpec:
    """MAV_CMD_NAV_LAND at the current position (lat/lon 0 = here, yaw NaN = keep)."""
    return CommandSpec("land", MAV_CMD_NAV_LAND, _params(0, 0, 0, math.nan, 0, 0, 0))


def message_interval(msg_id: int, rate_hz: float) -> CommandSpec:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``msg_id`` at ``rate_hz`` (param2 = interval in µs)."""
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise SetpointError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    interval_us = round(1e6 / rate_hz)
    return CommandSpec(
        f"set_message_interval {msg_id} @ {rate_hz:g} Hz",
        MAV_CMD_SET_MESSAGE_INTERVAL,
        _params(msg_id, interval_us),
    )


def request_message(msg_id: int) -> CommandSpec:
    """MAV_CMD_REQUEST_MESSAGE: ask for one instance of ``msg_id``."""
    return CommandSpec(f"request_message {msg_id}", MAV_CMD_REQUEST_MESSAGE, _params(msg_id))


def request_autopilot_version() -> CommandSpec:
    """REQUEST_MESSAGE(AUTOPILOT_VERSION): the current way to read capabilities."""
    return CommandSpec(
        "request AUTOPILOT_VERSION", MAV_CMD_REQUEST_MESSAGE, _params(MSG_ID_AUTOPILOT_VERSION)
    )


def request_autopilot_capabilities() -> CommandSpec:
    """MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (deprecated, still answered by older firmware)."""
    return CommandSpec(
        "request autopilot capabilities", MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, _params(1)
    )


class SendCommand(NamedTuple):
    """Step: (re)send the command now with this ``confirmation`` (0 first, +1 per retry)."""

    confirmation: int


class WaitUntil(NamedTuple):
    """Step: read the link until this clock value (or until an ACK arrives)."""

    deadline: float


@dataclass
class AckWaiter:
    """State machine for one command awaiting its COMMAND_ACK.

    * no ACK within ``timeout_s`` of a send: resend with ``confirmation + 1``, at most
      ``retries`` times, then raise :class:`CommandTimeout`;
    * IN_PROGRESS: stop resending; wait up to ``in_progress_timeout_s`` from the latest
      IN_PROGRESS for the final result;
    * ACCEPTED: done; any other result raises the matching :class:`CommandRejected` subclass
      (TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, CANCELLED are distinct classes).
    """

    spec: CommandSpec
    target_system: int
    own_system: int
    own_component: int
    timeout_s: float
    retries: int
    in_progress_timeout_s: float = 10.0
    attempts: int = 0
    in_progress: bool = False
    progress: int | None = None
    _deadline: float = field(default=-math.inf, repr=False)
    _started: float | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not math.isfinite(self.timeout_s) or self.timeout_s <= 0:
            raise ValueError(f"timeout_s must be finite and > 0, got {self.timeout_s!r}")
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries!r}")

    def step(self, now: float) -> SendCommand | WaitUntil:
        """What to do at clock value ``now``; raises :class:`CommandTimeout` when exhausted."""
        if self._started is None:
            self._started = now
        if now < self._deadline:
            return WaitUntil(self._deadline)
        if self.in_progress or self.attempts > self.retries:
            raise CommandTimeout(self.spec.name, self.attempts, now - self._started)
        self.attempts += 1
        self._deadline = now + self.timeout_s
        return SendCommand(confirmation=min(self.attempts - 1, 255))

    def matches(self, ack: CommandAck) -> bool:
        """True when ``ack`` answers this command from the target (wildcard 0 targets ok)."""
        return (
            ack.command == self.spec.command
            and ack.sysid == self.target_system
            and ack.target_system in (0, self.own_system)
            and ack.target_component in (0, self.own_component)
        )

    def feed(self, ack: CommandAck, now: float) -> bool:
        """Feed an ACK; True when the command was accepted, False to keep waiting.

        Raises the matching :class:`CommandRejected` for a final non-ACCEPTED result.
        ACKs that do not :meth:`match` are ignored.
        """
        if not self.matches(ack):
            return False
        if ack.result == MAV_RESULT_ACCEPTED:
            return True
        if ack.result == MAV_RESULT_IN_PROGRESS:
            self.in_progress = True
            self.progress = None if ack.progress == 255 else ack.progress
            self._deadline = now + self.in_progress_timeout_s
            return False
        raise rejection_for(self.spec.name, ack.result)
