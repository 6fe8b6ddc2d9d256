"""What every autopilot profile offers, and the flight preparation they share.

A profile is one flight stack driven by an onboard computer in one mode: ArduCopter in
GUIDED, PX4 in OFFBOARD.  It knows the stack's mode numbers and names, when the vehicle is in
our control, how to get it there (:meth:`AutopilotProfile.prepare_for_flight`), which
parameter bounds a lost setpoint stream, which limits to read, and how to land.  Nothing
outside ``profiles/`` asks which flight stack it talks to: it asks the profile.

:class:`FlightPrep` is the polite retry loop both preparations run in (progress reports, our
1 Hz HEARTBEAT, retry on "not now", give up on "never" or at the deadline); a profile
supplies the steps of one attempt.  The link is reached through :class:`FlightLink`, the few
calls of :class:`~swarm_service.mavlink.link.VehicleLink` a preparation uses.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import ClassVar, Protocol

from swarm_service.mavlink.commands import CommandSpec
from swarm_service.mavlink.endpoints import Endpoint
from swarm_service.mavlink.errors import (
    CommandRejected,
    CommandTimeout,
    LinkTimeout,
    VehicleNotReady,
)
from swarm_service.mavlink.limits import AutopilotLimits, ParamRead
from swarm_service.mavlink.setpoints import LocalNedTarget
from swarm_service.mavlink.telemetry import CommandAck, Heartbeat, LocalPosition, StatusText


@dataclass(frozen=True)
class FlightPrepProgress:
    """One report from a flight preparation.

    ``stage`` is ``"mode"``, ``"arm"``, ``"takeoff"``, ``"climb"``, ``"waiting"`` or
    ``"ready"``; ``detail`` says why it is waiting (last rejection, last PreArm STATUSTEXT).
    """

    stage: str
    attempt: int
    elapsed_s: float
    detail: str


ProgressCallback = Callable[[FlightPrepProgress], None]


class CommandLink(Protocol):
    """What a profile needs to send one command."""

    def command_long(self, spec: CommandSpec) -> CommandAck: ...


class FlightLink(CommandLink, Protocol):
    """The calls of ``VehicleLink`` a flight preparation uses."""

    @property
    def endpoint(self) -> Endpoint: ...
    @property
    def sysid(self) -> int: ...
    @property
    def target_component(self) -> int: ...
    @property
    def last_heartbeat(self) -> Heartbeat | None: ...
    @property
    def last_position(self) -> LocalPosition | None: ...
    @property
    def status_texts(self) -> Iterable[StatusText]: ...

    def now(self) -> float: ...
    def time_boot_ms(self) -> int: ...
    def wait_heartbeat(self, expected_sysid: int | None = None,
                       timeout_s: float = 5.0) -> Heartbeat: ...
    def set_control_mode(self) -> CommandAck: ...
    def arm(self, force: bool = False) -> CommandAck: ...
    def takeoff(self, alt_m: float) -> CommandAck: ...
    def wait_armed(self, armed: bool = True, timeout_s: float = 5.0) -> Heartbeat: ...
    def wait_altitude(self, target_m: float, tolerance_m: float = 0.15,
                      timeout_s: float = 30.0) -> LocalPosition: ...
    def pause(self, duration_s: float) -> None: ...
    def send_heartbeat(self) -> bool: ...
    def send_target(self, target: LocalNedTarget) -> bool: ...
    def while_waiting(self, hook: Callable[[], None]) -> AbstractContextManager[None]: ...


class AutopilotProfile(ABC):
    """One flight stack in the mode an onboard computer flies it in."""

    key: ClassVar[str]
    """The configuration value that selects it (``"ardupilot"``, ``"px4"``)."""
    label: ClassVar[str]
    """For people: ``"ArduPilot"``, ``"PX4"``."""
    mav_autopilot: ClassVar[int]
    """The HEARTBEAT ``autopilot`` field (MAV_AUTOPILOT) it answers to."""
    control_mode: ClassVar[str]
    """The mode the agent flies in: ``"GUIDED"``, ``"OFFBOARD"``."""
    setpoint_timeout_param: ClassVar[str]
    """The parameter that says how long the last setpoint is flown once the stream stops
    (``GUID_TIMEOUT``, ``COM_OF_LOSS_T``); its value is ``read_limits().setpoint_timeout_s``."""

    @abstractmethod
    def mode_name(self, hb: Heartbeat) -> str:
        """The flight mode a HEARTBEAT of this stack shows, e.g. ``"GUIDED"``."""

    @abstractmethod
    def in_control_mode(self, hb: Heartbeat) -> bool:
        """True when ``hb`` shows :attr:`control_mode` (armed or not)."""

    def in_control(self, hb: Heartbeat) -> bool:
        """True when the agent's setpoints fly the vehicle: armed and in :attr:`control_mode`."""
        return hb.armed and self.in_control_mode(hb)

    @abstractmethod
    def control_mode_command(self) -> CommandSpec:
        """DO_SET_MODE into :attr:`control_mode`."""

    @abstractmethod
    def read_limits(self, read: ParamRead) -> AutopilotLimits:
        """Read this stack's parameters with ``read(name)`` and derive its limits."""

    @abstractmethod
    def land(self, link: CommandLink) -> CommandAck:
        """Land where the vehicle is; raises like ``command_long``."""

    @abstractmethod
    def prepare_for_flight(self, link: FlightLink, prep: FlightPrep) -> LocalPosition:
        """Bring the vehicle from wherever it is to hovering at ``prep.start_alt_m`` in
        :attr:`control_mode`; raises :class:`VehicleNotReady` when ``prep`` runs out of time."""


class FlightPrep:
    """One run of a flight preparation: the deadline, the attempts, the reports.

    Every refusal is reported through ``progress_cb`` and retried after ``retry_interval_s``
    until ``ready_timeout_s``; a permanent refusal (DENIED, UNSUPPORTED) raises at once.
    Sends our HEARTBEAT at 1 Hz between steps unless ``send_heartbeats`` is False.
    """

    def __init__(
        self,
        link: FlightLink,
        start_alt_m: float,
        ready_timeout_s: float,
        progress_cb: ProgressCallback | None = None,
        *,
        retry_interval_s: float = 2.0,
        altitude_tolerance_m: float = 0.2,
        send_heartbeats: bool = True,
    ) -> None:
        self.link = link
        self.start_alt_m = start_alt_m
        self.ready_timeout_s = ready_timeout_s
        self.progress_cb = progress_cb
        self.retry_interval_s = retry_interval_s
        self.altitude_tolerance_m = altitude_tolerance_m
        self.send_heartbeats = send_heartbeats
        self.t_start = link.now()
        self.deadline = self.t_start + ready_timeout_s
        self.attempt = 0
        self.detail = ""
        self._last_hb_sent = -math.inf

    # -- the loop -------------------------------------------------------------------------

    def remaining_s(self, floor: float) -> float:
        return max(self.deadline - self.link.now(), floor)

    def report(self, stage: str, text: str) -> None:
        if self.progress_cb is not None:
            elapsed = self.link.now() - self.t_start
            self.progress_cb(FlightPrepProgress(stage, self.attempt, elapsed, text))

    def beat(self) -> None:
        """Our HEARTBEAT, at most once a second."""
        if self.send_heartbeats and self.link.now() - self._last_hb_sent >= 1.0:
            self.link.send_heartbeat()
            self._last_hb_sent = self.link.now()

    def run(self, attempt: Callable[[FlightPrep], LocalPosition]) -> LocalPosition:
        """Call ``attempt`` until it returns, it is refused for good, or time runs out."""
        if self.link.last_heartbeat is None:
            self.link.wait_heartbeat(self.link.sysid, self.remaining_s(0.1))
        while self.link.now() < self.deadline:
            self.attempt += 1
            self.beat()
            try:
                return attempt(self)
            except (CommandRejected, CommandTimeout, LinkTimeout) as exc:
                if isinstance(exc, CommandRejected) and not exc.retry_may_succeed:
                    raise
                self.detail = self._why(exc)
                self.report("waiting", self.detail)
                self._wait_retry()
        raise VehicleNotReady(
            f"{self.link.endpoint}: not ready for flight within {self.ready_timeout_s:.0f} s"
            + (f": {self.detail}" if self.detail else "")
        )

    def _wait_retry(self) -> None:
        end = min(self.link.now() + self.retry_interval_s, self.deadline)
        while self.link.now() < end:
            self.beat()
            self.link.pause(min(0.5, end - self.link.now()))

    def _why(self, exc: Exception) -> str:
        text = str(exc)
        prearm = [s.text for s in self.link.status_texts if "arm" in s.text.lower()]
        return f"{text}; {prearm[-1]}" if prearm else text

    # -- steps an attempt is made of ------------------------------------------------------

    def ensure_control_mode(self, profile: AutopilotProfile) -> None:
        hb = self.link.last_heartbeat
        if hb is None or not profile.in_control_mode(hb):
            self.report("mode", self.detail or f"setting {profile.control_mode}")
            self.link.set_control_mode()
            self.link.pause(0.1)

    def ensure_armed(self) -> None:
        hb = self.link.last_heartbeat
        if not (hb is not None and hb.armed):
            self.report("arm", "arming")
            self.link.arm()
            self.link.wait_armed(True, min(3.0, self.remaining_s(0.1)))

    def below_start_altitude(self) -> bool:
        pos = self.link.last_position
        return pos is None or pos.altitude_m < self.start_alt_m - self.altitude_tolerance_m

    def climb(self) -> LocalPosition:
        """Wait (beating) until the start altitude; LinkTimeout when the vehicle disarmed
        itself (it did not climb) or time ran out."""
        self.report("climb", f"climbing to {self.start_alt_m:g} m")
        while True:
            self.beat()
            try:
                pos = self.link.wait_altitude(
                    self.start_alt_m, self.altitude_tolerance_m, min(1.0, self.remaining_s(0.05))
                )
                self.report("ready", f"at {pos.altitude_m:.2f} m")
                return pos
            except LinkTimeout:
                hb = self.link.last_heartbeat
                if hb is None or not hb.armed or self.link.now() >= self.deadline:
                    raise  # disarmed itself (no climb) or out of time: retry / give up

    def wait_position(self) -> LocalPosition:
        """The vehicle's position, waiting for a first LOCAL_POSITION_NED if need be."""
        while self.link.last_position is None and self.link.now() < self.deadline:
            self.beat()
            self.link.pause(min(0.1, self.remaining_s(0.0)))
        if self.link.last_position is None:
            raise VehicleNotReady(
                f"{self.link.endpoint}: no LOCAL_POSITION_NED within {self.ready_timeout_s:.0f} s"
                " (configure the streams first)"
            )
        return self.link.last_position
