"""Typed errors of the MAVLink adapter.

Every error subclasses :class:`swarm_service.errors.SwarmError` and the closest built-in, so
callers may catch either.  Errors about a command name it (``"arm"``, ``"set_mode GUIDED"``)
and carry the numeric ``MAV_CMD`` and ``MAV_RESULT`` values.
"""

from __future__ import annotations

from swarm_service.errors import SwarmError

# MAV_RESULT values (MAVLink common.xml); kept here so this module needs no pymavlink.
MAV_RESULT_NAMES: dict[int, str] = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
}


def result_name(result: int) -> str:
    """Name of a MAV_RESULT value, e.g. ``4 -> "FAILED"``; unknown values as ``"RESULT_<n>"``."""
    return MAV_RESULT_NAMES.get(result, f"RESULT_{result}")


class MavlinkError(SwarmError):
    """Base of every error raised on purpose by the MAVLink adapter."""


class EndpointError(MavlinkError, ValueError):
    """A connection string is malformed; the message names the bad part."""


class SetpointError(MavlinkError, ValueError):
    """A setpoint input is non-finite or out of its domain; the message names the field."""


class TelemetryRejected(MavlinkError, ValueError):
    """A decoded message carries a value we refuse to trust (NaN/inf); names the field."""


class TelemetryImplausible(TelemetryRejected):
    """A finite value no vehicle can report (a position 100 km from the EKF origin, a speed
    above 300 m/s): a corrupted or forged frame, dropped before it reaches the filter."""


class LinkError(MavlinkError, ConnectionError):
    """The transport could not be opened, or broke."""


class LinkClosed(LinkError):
    """The link was used after :meth:`VehicleLink.close`, or the peer closed the stream."""


class LinkTimeout(MavlinkError, TimeoutError):
    """Nothing (or not the expected thing) arrived from the autopilot in time."""


class SysidMismatch(MavlinkError, ValueError):
    """The autopilot on this endpoint answers with another system id than configured."""

    def __init__(self, expected: int, found: int) -> None:
        super().__init__(f"expected autopilot sysid {expected}, endpoint answers as sysid {found}")
        self.expected = expected
        self.found = found


class CommandTimeout(MavlinkError, TimeoutError):
    """No matching COMMAND_ACK arrived for a command after all retries."""

    def __init__(self, command: str, attempts: int, waited_s: float) -> None:
        super().__init__(
            f"{command}: no COMMAND_ACK after {attempts} attempt(s) in {waited_s:.1f} s"
        )
        self.command = command
        self.attempts = attempts
        self.waited_s = waited_s


class CommandRejected(MavlinkError, RuntimeError):
    """The autopilot answered a command with a result other than ACCEPTED.

    ``result`` is the MAV_RESULT value; subclasses name the common cases so a caller can
    catch exactly the one it handles (e.g. retry on :class:`CommandTemporarilyRejected`).
    """

    def __init__(self, command: str, result: int, detail: str = "") -> None:
        text = f"{command}: rejected with MAV_RESULT_{result_name(result)} ({result})"
        if detail:
            text += f"; {detail}"
        super().__init__(text)
        self.command = command
        self.result = result
        self.detail = detail

    @property
    def retry_may_succeed(self) -> bool:
        """True for results that say "not now" rather than "never" (TEMPORARILY_REJECTED,
        FAILED: ArduPilot answers FAILED to arming while pre-arm checks fail)."""
        return self.result in (1, 4)


class CommandTemporarilyRejected(CommandRejected):
    """MAV_RESULT_TEMPORARILY_REJECTED: valid command, autopilot busy; retry later."""


class CommandDenied(CommandRejected):
    """MAV_RESULT_DENIED: invalid parameters for this command; retrying will not help."""


class CommandUnsupported(CommandRejected):
    """MAV_RESULT_UNSUPPORTED: the autopilot does not implement this command."""


class CommandFailed(CommandRejected):
    """MAV_RESULT_FAILED: the command was valid but executing it failed (e.g. pre-arm)."""


class CommandCancelled(CommandRejected):
    """MAV_RESULT_CANCELLED: a long-running command was cancelled."""


_REJECTION_BY_RESULT: dict[int, type[CommandRejected]] = {
    1: CommandTemporarilyRejected,
    2: CommandDenied,
    3: CommandUnsupported,
    4: CommandFailed,
    6: CommandCancelled,
}


def rejection_for(command: str, result: int, detail: str = "") -> CommandRejected:
    """The most specific :class:`CommandRejected` for a non-ACCEPTED MAV_RESULT."""
    cls = _REJECTION_BY_RESULT.get(result, CommandRejected)
    return cls(command, result, detail)


class VehicleNotReady(MavlinkError, TimeoutError):
    """The autopilot did not accept GUIDED/arm/takeoff within the ready timeout."""


class SigningError(MavlinkError, ValueError):
    """A signing key file is missing, unreadable or not exactly 32 bytes."""
