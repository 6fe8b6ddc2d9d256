"""Commands to the autopilot: COMMAND_LONG out, COMMAND_ACK awaited, typed errors.

:class:`Commander` is the I/O shell around :class:`~swarm_service.mavlink.commands.AckWaiter`:
it sends what the waiter says and feeds it the ACKs the
:class:`~swarm_service.mavlink.receiver.Receiver` reads, so every command has a checked
result and a timeout (``CommandRejected("arm", result)``, :class:`CommandTimeout`).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.connection import Clock, Connection
from swarm_service.mavlink.errors import CommandRejected, CommandTimeout
from swarm_service.mavlink.receiver import Receiver
from swarm_service.mavlink.telemetry import AutopilotVersion, CommandAck


class Commander:
    """Commands from ``(sysid, own_component)`` to ``(sysid, target_component)``."""

    def __init__(
        self,
        conn: Connection,
        rx: Receiver,
        *,
        sysid: int,
        own_component: int,
        target_component: int,
        clock: Clock,
        timeout_s: float,
        retries: int,
    ) -> None:
        self.conn = conn
        self.rx = rx
        self.sysid = sysid
        self.own_component = own_component
        self.target_component = target_component
        self._clock = clock
        self.timeout_s = timeout_s
        self.retries = retries
        self.heartbeat_requests = 0

    def command_long(
        self,
        spec: cmds.CommandSpec,
        timeout_s: float | None = None,
        retries: int | None = None,
        in_progress_timeout_s: float = 10.0,
    ) -> CommandAck:
        """Send COMMAND_LONG and wait for its COMMAND_ACK (see :class:`AckWaiter`).

        Retries bump ``confirmation``.  Returns the ACCEPTED ack; raises
        :class:`CommandTimeout` or a :class:`CommandRejected` subclass naming the command.
        """
        self.conn.check_open()
        waiter = cmds.AckWaiter(
            spec,
            target_system=self.sysid,
            own_system=self.sysid,
            own_component=self.own_component,
            timeout_s=self.timeout_s if timeout_s is None else timeout_s,
            retries=self.retries if retries is None else retries,
            in_progress_timeout_s=in_progress_timeout_s,
        )
        while True:
            step = waiter.step(self._clock())
            if isinstance(step, cmds.SendCommand):
                self._send(spec, step.confirmation)
                continue
            ack = self.rx.wait_for(
                lambda t: isinstance(t, CommandAck) and waiter.matches(t), step.deadline
            )
            if isinstance(ack, CommandAck) and waiter.feed(ack, self._clock()):
                return ack

    def _send(self, spec: cmds.CommandSpec, confirmation: int) -> bool:
        return self.conn.send(self.conn.enc.command_long_encode(
            self.sysid, self.target_component, spec.command, confirmation, *spec.params))

    def request_capabilities(self, timeout_s: float = 2.0) -> AutopilotVersion | None:
        """Read AUTOPILOT_VERSION (REQUEST_MESSAGE 148, else the deprecated
        REQUEST_AUTOPILOT_CAPABILITIES).  ``None`` when the autopilot offers neither."""
        for spec in (cmds.request_autopilot_version(), cmds.request_autopilot_capabilities()):
            deadline = self._clock() + timeout_s
            try:
                self.command_long(spec, timeout_s=min(timeout_s, 1.0), retries=1)
            except (CommandRejected, CommandTimeout):
                continue
            if self.rx.cache.autopilot_version is not None:
                return self.rx.cache.autopilot_version
            got = self.rx.wait_for(lambda t: isinstance(t, AutopilotVersion), deadline)
            if isinstance(got, AutopilotVersion):
                return got
        return self.rx.cache.autopilot_version

    def request_heartbeat(self) -> bool:
        """Ask for one HEARTBEAT now (REQUEST_MESSAGE 0, no wait for the ACK); non-blocking.

        For a lossy link whose position stream is fresh but whose 1 Hz HEARTBEATs went
        missing: every request is one more chance to hear the mode and arming state before
        the HEARTBEAT timeout.  ArduPilot (GCS_Common's message map) and PX4 answer it.
        """
        self.conn.check_open()
        self.heartbeat_requests += 1
        return self._send(cmds.request_message(dialect.MAVLINK_MSG_ID_HEARTBEAT), 0)
