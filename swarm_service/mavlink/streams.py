"""Telemetry streams and parameters: what the autopilot sends, and what it is set to.

:class:`StreamsAndParams` asks for message rates (SET_MESSAGE_INTERVAL with a
REQUEST_DATA_STREAM fallback), remembers them so a re-opened link can ask again, and reads
parameters one by one (PARAM_REQUEST_READ → PARAM_VALUE).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.commander import Commander
from swarm_service.mavlink.connection import Clock
from swarm_service.mavlink.errors import CommandRejected, CommandTimeout
from swarm_service.mavlink.telemetry import (
    MSG_ID_ATTITUDE,
    MSG_ID_LOCAL_POSITION_NED,
    MSG_ID_SYS_STATUS,
    ParamValue,
)

#: Default stream rates [Hz] requested by :meth:`StreamsAndParams.configure_streams`.
DEFAULT_STREAM_RATES_HZ: dict[int, float] = {
    MSG_ID_LOCAL_POSITION_NED: 25.0,
    MSG_ID_ATTITUDE: 10.0,
    MSG_ID_SYS_STATUS: 2.0,
}


@dataclass(frozen=True)
class StreamSetup:
    """Outcome of :meth:`StreamsAndParams.configure_streams` per message id."""

    by_interval: tuple[int, ...]
    """Message ids the autopilot accepted SET_MESSAGE_INTERVAL for."""
    by_data_stream: tuple[int, ...]
    """Message ids requested through the REQUEST_DATA_STREAM fallback (no ACK exists)."""


class StreamsAndParams:
    """Streams and parameters of the autopilot ``commander`` talks to."""

    def __init__(self, commander: Commander, *, clock: Clock) -> None:
        self.cmd = commander
        self.conn = commander.conn
        self._clock = clock
        self.requested_rates: dict[int, float] = {}

    def configure_streams(self, rates_hz: dict[int, float] | None = None) -> StreamSetup:
        """Ask for telemetry (default: LOCAL_POSITION_NED 25 Hz, ATTITUDE 10, SYS_STATUS 2).

        Real ArduCopter streams nothing until asked.  Each message is requested with
        SET_MESSAGE_INTERVAL; where that is rejected or unanswered, the matching
        REQUEST_DATA_STREAM is sent instead.
        """
        rates = DEFAULT_STREAM_RATES_HZ if rates_hz is None else rates_hz
        by_interval: list[int] = []
        by_stream: list[int] = []
        for msg_id, hz in rates.items():
            self.requested_rates[msg_id] = hz
            if self._interval_or_stream(msg_id, hz, self.cmd.timeout_s):
                by_interval.append(msg_id)
            else:
                by_stream.append(msg_id)
        return StreamSetup(tuple(by_interval), tuple(by_stream))

    def reapply(self, deadline: float) -> None:
        """Ask again for every rate requested so far (after a re-opened link)."""
        for msg_id, hz in list(self.requested_rates.items()):
            self._interval_or_stream(msg_id, hz, max(deadline - self._clock(), 0.5))

    def request_data_stream(self, stream_id: int, rate_hz: int) -> bool:
        """Legacy REQUEST_DATA_STREAM (no ACK exists; check the stream's age instead)."""
        self.conn.check_open()
        return self.conn.send(
            self.conn.enc.request_data_stream_encode(
                self.cmd.sysid, self.cmd.target_component, stream_id, max(1, int(rate_hz)), 1
            )
        )

    def _interval_or_stream(self, msg_id: int, hz: float, timeout_s: float) -> bool:
        try:
            self.cmd.command_long(
                cmds.message_interval(msg_id, hz),
                timeout_s=min(self.cmd.timeout_s, timeout_s),
            )
            return True
        except (CommandRejected, CommandTimeout):
            stream = cmds.DATA_STREAM_OF_MESSAGE.get(msg_id)
            if stream is not None:
                self.request_data_stream(stream, math.ceil(hz))
            return False

    def read_param(self, name: str, timeout_s: float = 1.0, attempts: int = 2) -> float | None:
        """One parameter by name (PARAM_REQUEST_READ → PARAM_VALUE); ``None`` if the
        autopilot does not answer (or has no such parameter) within the attempts."""
        self.conn.check_open()
        if not name or len(name) > 16 or not name.isascii():
            raise ValueError(f"parameter name must be 1-16 ASCII characters, got {name!r}")
        for _ in range(max(1, attempts)):
            self.conn.send(self.conn.enc.param_request_read_encode(
                self.cmd.sysid, self.cmd.target_component, name.encode(), -1))
            got = self.cmd.rx.wait_for(lambda t: isinstance(t, ParamValue) and t.name == name,
                                       self._clock() + timeout_s)
            if isinstance(got, ParamValue) and math.isfinite(got.value):
                return float(got.value)
        return None
