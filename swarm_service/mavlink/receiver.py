"""Reading the vehicle: decode what arrives, keep it, hand it out, wait for something.

:class:`Receiver` drains the :class:`~swarm_service.mavlink.connection.Connection` into the
:class:`~swarm_service.mavlink.cache.TelemetryCache` and a bounded backlog (so telemetry read
while a blocking call waited still reaches :meth:`Receiver.drain`).  Every wait has a
deadline on the injected clock and keeps reading while it waits; hooks registered with
:meth:`Receiver.while_waiting` run on every slice of every wait (a setpoint stream that must
not pause while a command waits for its ACK).
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from swarm_service.mavlink.cache import TelemetryCache
from swarm_service.mavlink.connection import Clock, Connection, Frames
from swarm_service.mavlink.errors import LinkClosed, LinkTimeout, SysidMismatch
from swarm_service.mavlink.telemetry import Heartbeat, LocalPosition, Telemetry

WAIT_SLICE_S = 0.05
BACKLOG = 2048


class Receiver:
    """Telemetry of system ``sysid`` from ``conn`` into ``cache``; other systems are counted."""

    def __init__(self, conn: Connection, cache: TelemetryCache, *, sysid: int,
                 clock: Clock) -> None:
        self.conn = conn
        self.cache = cache
        self.sysid = sysid
        self._clock = clock
        self.backlog: collections.deque[Telemetry] = collections.deque(maxlen=BACKLOG)
        self.foreign_frames = 0
        self._hooks: list[Callable[[], None]] = []

    # -- non-blocking ---------------------------------------------------------------------

    def read_once(self) -> list[Telemetry]:
        """Decode what arrived; returns the fresh telemetry of our system."""
        frames = self.conn.read()
        if not frames:
            return []
        now = self._clock()
        fresh: list[Telemetry] = []
        for frame, telemetry in frames:
            if frame.sysid != self.sysid:
                self.foreign_frames += 1
                continue
            if telemetry is None:
                continue
            self.cache.absorb(telemetry, now)
            fresh.append(telemetry)
        self.backlog.extend(fresh)
        return fresh

    def drain(self) -> list[Telemetry]:
        """Everything decoded since the last call; never blocks or raises."""
        if self.conn.transport is not None:
            self.read_once()
        out = list(self.backlog)
        self.backlog.clear()
        return out

    # -- waiting --------------------------------------------------------------------------

    @contextmanager
    def while_waiting(self, hook: Callable[[], None]) -> Iterator[None]:
        """Call ``hook()`` on every slice of every wait inside the ``with`` block."""
        self._hooks.append(hook)
        try:
            yield
        finally:
            self._hooks.remove(hook)

    def wait_for(
        self, predicate: Callable[[Telemetry], bool], deadline: float
    ) -> Telemetry | None:
        """Read until a telemetry item satisfies ``predicate`` or ``deadline`` passes."""
        self.conn.check_open()
        while True:
            for hook in list(self._hooks):
                hook()
            if self.conn.transport is not None:
                for t in self.read_once():
                    if predicate(t):
                        return t
            remaining = deadline - self._clock()
            if remaining <= 0:
                return None
            self.conn.wait(min(remaining, WAIT_SLICE_S))

    def pause(self, duration_s: float) -> None:
        """Keep reading telemetry for ``duration_s`` (a polite wait between retries)."""
        self.wait_for(lambda t: False, self._clock() + duration_s)

    def wait_heartbeat(self, expected_sysid: int, timeout_s: float) -> Heartbeat:
        """Wait for an autopilot HEARTBEAT; :class:`SysidMismatch` if it is another sysid.

        Frames from other systems are counted as foreign and otherwise ignored by the link,
        so the mismatch check looks at raw frames here.
        """
        self.conn.check_open()
        deadline = self._clock() + timeout_s
        while True:
            frames = self.conn.read()
            if frames:
                hb = self._autopilot_heartbeat_in(frames, expected_sysid, self._clock())
                if hb is not None:
                    return hb
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise LinkTimeout(
                    f"{self.conn.endpoint}: no autopilot HEARTBEAT within {timeout_s:.1f} s"
                    + self.conn.signing_hint()
                )
            if self.conn.transport is None:
                raise LinkClosed(f"{self.conn.endpoint}: not connected")
            self.conn.transport.wait_readable(min(remaining, WAIT_SLICE_S))

    def _autopilot_heartbeat_in(self, frames: Frames, expected: int,
                                now: float) -> Heartbeat | None:
        """Keep our system's telemetry up to the first autopilot HEARTBEAT, and return it."""
        for frame, t in frames:
            is_autopilot = isinstance(t, Heartbeat) and self.cache.is_autopilot(t)
            if is_autopilot and frame.sysid != expected:
                raise SysidMismatch(expected, frame.sysid)
            if frame.sysid != self.sysid:
                self.foreign_frames += 1
                continue
            if t is None:
                continue
            self.cache.absorb(t, now)
            self.backlog.append(t)
            if is_autopilot:
                assert isinstance(t, Heartbeat)
                return t
        return None

    def wait_armed(self, armed: bool, timeout_s: float) -> Heartbeat:
        """Wait until a HEARTBEAT shows the requested arming state."""
        hb = self.cache.last_heartbeat
        if hb is not None and hb.armed == armed:
            return hb
        got = self.wait_for(
            lambda t: (
                isinstance(t, Heartbeat)
                and t.compid == self.cache.autopilot_component
                and t.armed == armed
            ),
            self._clock() + timeout_s,
        )
        if not isinstance(got, Heartbeat):
            state = "armed" if armed else "disarmed"
            raise LinkTimeout(f"{self.conn.endpoint}: vehicle not {state} within {timeout_s:.1f} s")
        return got

    def wait_altitude(self, target_m: float, tolerance_m: float, timeout_s: float) -> LocalPosition:
        """Wait until LOCAL_POSITION_NED altitude is within ``tolerance_m`` of ``target_m``."""

        def close_enough(t: Telemetry) -> bool:
            return isinstance(t, LocalPosition) and abs(t.altitude_m - target_m) <= tolerance_m

        last = self.cache.last_position
        if last is not None and close_enough(last):
            return last
        got = self.wait_for(close_enough, self._clock() + timeout_s)
        if not isinstance(got, LocalPosition):
            last = self.cache.last_position
            alt = "unknown" if last is None else f"{last.altitude_m:.2f}"
            raise LinkTimeout(
                f"{self.conn.endpoint}: altitude {target_m:g}±{tolerance_m:g} m not reached "
                f"within {timeout_s:.1f} s (last {alt} m)"
            )
        return got
