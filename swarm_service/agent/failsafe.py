"""The agent's layered failsafe state machine (pure; driven by an explicit ``now``).

States, highest priority first::

    LINK_LOST    no position/HEARTBEAT from the autopilot for link_lost_s: our HEARTBEAT and
                 setpoints stop (the autopilot's own GUID_TIMEOUT / GCS failsafe take over).
                 Cleared only by a fresh link *and* a HEARTBEAT received after the loss was
                 detected, so that mode and arming are re-read, never assumed.
    OVERRIDE     the vehicle is not armed in GUIDED (OFFBOARD): a pilot, a GCS or the
                 autopilot's own failsafe has taken it.  We stay passive (no setpoints, no
                 learning) and resume only after clear_s of armed + GUIDED again.
    LEADER_LAND  leader lost for leader_land_s: land (latched: never clears).
    LEADER_HOLD  no fresh leader state (directly or through a neighbour with a path to the
                 leader) for leader_lost_s, or the leader's liveliness token is gone: hold the
                 last formation altitude, learning paused; cleared after clear_s of
                 continuous fresh leader information (and the token back).
    NOMINAL

The leader timers arm at the first leader information: a follower that is airborne before
the leader's first state does not count that wait as "leader lost".  Implausible states
of the leader or of any neighbour (outside the envelope, a jump beyond ``max_jump_m`` +
``max_speed_mps``·dt like ArduPilot Follow's FOLL_DIST_MAX, a leader whose ``zeta`` is not its
own altitude, a faked hop count) are ignored and counted by
:mod:`swarm_service.agent.plausibility`, and a neighbour that keeps lying is quarantined; the
agent also ignores neighbours whose state is stale or whose liveliness token is gone (they
leave the observer's weights), so losing the last path to the leader is leader loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum


class Mode(IntEnum):
    NOMINAL = 0
    LEADER_HOLD = 1
    LEADER_LAND = 2
    OVERRIDE = 3
    LINK_LOST = 4

    @property
    def flying(self) -> bool:
        """Whether the agent commands the vehicle in this mode."""
        return ACTIONS[self].commands

    @property
    def actions(self) -> ModeActions:
        """What the agent does in this mode (:data:`ACTIONS`)."""
        return ACTIONS[self]


@dataclass(frozen=True)
class ModeActions:
    """What one failsafe mode makes the agent do; the tick reads this, never the mode.

    A new rule is a new :class:`Mode`, its row in :data:`ACTIONS` and its transition in
    :meth:`Failsafe.update`; the tick needs no change.
    """

    commands: bool
    """Setpoints go to the autopilot (and our HEARTBEAT marks us as its controller)."""
    learns: bool
    """The follower's samples are regular: they feed the learner, the lag identifier and the
    payload monitor."""
    leader_publishes: bool
    """The leader publishes its state (False: its telemetry is stale; it has nothing true to
    tell its followers).  Followers always publish their leader estimate."""
    holds_formation_point: bool
    """The follower freezes its leader estimate and ignores its neighbours."""
    lands: bool
    """The flight ends: the agent stops and lands the vehicle."""
    observer_runs: bool
    """The follower's leader observer advances on its neighbours' states."""


ACTIONS: dict[Mode, ModeActions] = {
    Mode.NOMINAL: ModeActions(commands=True, learns=True, leader_publishes=True,
                              holds_formation_point=False, lands=False, observer_runs=True),
    Mode.LEADER_HOLD: ModeActions(commands=True, learns=False, leader_publishes=True,
                                  holds_formation_point=True, lands=False, observer_runs=False),
    Mode.LEADER_LAND: ModeActions(commands=True, learns=False, leader_publishes=True,
                                  holds_formation_point=False, lands=True, observer_runs=False),
    # passive: no command, no learning; the observer keeps running on the neighbours' states
    # so that the formation point is current when control resumes
    Mode.OVERRIDE: ModeActions(commands=False, learns=False, leader_publishes=True,
                               holds_formation_point=False, lands=False, observer_runs=True),
    Mode.LINK_LOST: ModeActions(commands=False, learns=False, leader_publishes=False,
                                holds_formation_point=False, lands=False, observer_runs=True),
}
"""The failsafe modes' actions, one row per mode."""


@dataclass(frozen=True)
class FailsafeConfig:
    link_lost_s: float = 1.0
    leader_lost_s: float = 3.0
    leader_land_s: float = 10.0
    clear_s: float = 1.0
    max_jump_m: float = 5.0
    max_speed_mps: float = 10.0

    def __post_init__(self) -> None:
        for name in ("link_lost_s", "leader_lost_s", "leader_land_s", "max_jump_m",
                     "max_speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"failsafe {name} must be a positive number, got {v}")
        if not (math.isfinite(self.clear_s) and self.clear_s >= 0):
            raise ValueError(f"failsafe clear_s must be >= 0, got {self.clear_s}")
        if self.leader_land_s <= self.leader_lost_s:
            raise ValueError("failsafe leader_land_s must be longer than leader_lost_s")


@dataclass(frozen=True)
class VehicleView:
    """What the newest HEARTBEAT says; ``received_s`` on the failsafe's clock."""

    armed: bool
    guided: bool
    received_s: float


class Failsafe:
    def __init__(self, cfg: FailsafeConfig) -> None:
        self.cfg = cfg
        self.mode = Mode.NOMINAL
        self._leader_seen = False
        self._leader_last: float | None = None
        self._leader_back_since: float | None = None
        self._link_lost_at: float | None = None
        self._ready_since: float | None = None
        self.land_latched = False
        self.transitions: list[tuple[float, Mode, Mode]] = []

    def update(self, now: float, link_age_s: float, leader_fresh: bool,
               leader_gone: bool = False, vehicle: VehicleView | None = None) -> Mode:
        """Advance to ``now``.

        ``link_age_s`` is the age of the newest autopilot telemetry; ``leader_fresh`` whether
        a fresh, plausible leader state (or a neighbour's path to the leader) is in hand;
        ``leader_gone`` whether the leader's liveliness token was seen and has disappeared;
        ``vehicle`` the newest HEARTBEAT (None: assume armed in GUIDED, e.g. in unit use).
        """
        leader_lost_for = self._track_leader(now, leader_fresh and not leader_gone)
        self._track_ready(now, vehicle)
        self._track_link(link_age_s >= self.cfg.link_lost_s, now, vehicle)
        new = self._next_mode(now, leader_lost_for, leader_gone,
                              vehicle is None or (vehicle.armed and vehicle.guided))
        if new != self.mode:
            self.transitions.append((now, self.mode, new))
            self.mode = new
        return new

    def _track_leader(self, now: float, fresh: bool) -> float:
        """Record fresh leader information; returns for how long the leader is lost [s]."""
        if fresh:
            self._leader_seen = True
            self._leader_last = now
            if self._leader_back_since is None:
                self._leader_back_since = now
        else:
            self._leader_back_since = None
        leader_lost_for = (now - self._leader_last) if (self._leader_seen and
                                                        self._leader_last is not None) else 0.0
        if leader_lost_for >= self.cfg.leader_land_s:
            self.land_latched = True
        return leader_lost_for

    def _track_ready(self, now: float, vehicle: VehicleView | None) -> None:
        ready = vehicle is None or (vehicle.armed and vehicle.guided)
        if not ready:
            self._ready_since = None
        elif self._ready_since is None:
            self._ready_since = now

    def _track_link(self, link_bad: bool, now: float, vehicle: VehicleView | None) -> None:
        if link_bad and self._link_lost_at is None:
            self._link_lost_at = now
        if (not link_bad and self._link_lost_at is not None and vehicle is not None
                and vehicle.received_s > self._link_lost_at):
            self._link_lost_at = None  # link back and a HEARTBEAT re-read after the loss
        if not link_bad and self._link_lost_at is not None and vehicle is None:
            self._link_lost_at = None

    def _next_mode(self, now: float, leader_lost_for: float, leader_gone: bool,
                   ready: bool) -> Mode:
        c = self.cfg
        if self._link_lost_at is not None:
            return Mode.LINK_LOST
        if not ready or (self.mode in (Mode.OVERRIDE, Mode.LINK_LOST) and
                         self._ready_since is not None and now - self._ready_since < c.clear_s):
            return Mode.OVERRIDE
        if self.land_latched:
            return Mode.LEADER_LAND
        if leader_lost_for >= c.leader_lost_s or (leader_gone and self._leader_seen):
            return Mode.LEADER_HOLD
        if self.mode == Mode.LEADER_HOLD and not (
                self._leader_back_since is not None and now - self._leader_back_since >= c.clear_s):
            return Mode.LEADER_HOLD  # clearing rule: leader back continuously for clear_s
        return Mode.NOMINAL
