"""The agent's layered failsafe state machine (pure; driven by an explicit ``now``).

States, highest priority first::

    LINK_LOST    no HEARTBEAT / position for link_lost_s: our HEARTBEAT stops (the autopilot's
                 own GCS failsafe and GUID_TIMEOUT take over); cleared only by a fresh link
    LEADER_LAND  leader lost for leader_land_s: land (latched: never clears)
    LEADER_HOLD  no fresh leader state (directly or through a neighbour with a path to the
                 leader) for leader_lost_s: hold the last formation altitude, learning paused;
                 cleared after clear_s of continuous fresh leader information
    NOMINAL

The leader timers arm at the first leader information: a follower that is airborne before
the leader's first state does not count that wait as "leader lost".  Implausible leader
states (a jump beyond ``max_jump_m`` or a climb rate beyond ``max_speed_mps``, like ArduPilot
Follow's FOLL_DIST_MAX) are ignored and counted by :func:`plausible`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class Mode(IntEnum):
    NOMINAL = 0
    LEADER_HOLD = 1
    LEADER_LAND = 2
    LINK_LOST = 3


@dataclass(frozen=True)
class FailsafeConfig:
    link_lost_s: float = 1.0
    leader_lost_s: float = 3.0
    leader_land_s: float = 10.0
    clear_s: float = 1.0
    max_jump_m: float = 5.0
    max_speed_mps: float = 10.0


class Failsafe:
    def __init__(self, cfg: FailsafeConfig) -> None:
        self.cfg = cfg
        self.mode = Mode.NOMINAL
        self._link_bad_since: float | None = None
        self._leader_seen = False
        self._leader_last: float | None = None
        self._leader_back_since: float | None = None
        self.land_latched = False
        self.transitions: list[tuple[float, Mode, Mode]] = []

    def update(self, now: float, link_age_s: float, leader_fresh: bool) -> Mode:
        """Advance to ``now``: ``link_age_s`` is the age of the newest autopilot telemetry;
        ``leader_fresh`` whether a fresh leader state (or a path to the leader) is in hand."""
        c = self.cfg
        if leader_fresh:
            self._leader_seen = True
            self._leader_last = now
            if self._leader_back_since is None:
                self._leader_back_since = now
        else:
            self._leader_back_since = None
        leader_lost_for = (now - self._leader_last) if (self._leader_seen and
                                                        self._leader_last is not None) else 0.0
        if leader_lost_for >= c.leader_land_s:
            self.land_latched = True
        if link_age_s >= c.link_lost_s:
            new = Mode.LINK_LOST
        elif self.land_latched:
            new = Mode.LEADER_LAND
        elif leader_lost_for >= c.leader_lost_s:
            new = Mode.LEADER_HOLD
        elif self.mode == Mode.LEADER_HOLD and not (
                self._leader_back_since is not None and now - self._leader_back_since >= c.clear_s):
            new = Mode.LEADER_HOLD  # clearing rule: leader back continuously for clear_s
        else:
            new = Mode.NOMINAL
        if new != self.mode:
            self.transitions.append((now, self.mode, new))
            self.mode = new
        return new


def plausible(prev_alt_m: float | None, prev_t: float | None, alt_m: float, vz_mps: float,
              t: float, cfg: FailsafeConfig) -> bool:
    """Whether a leader state is believable after the previous accepted one."""
    if abs(vz_mps) > cfg.max_speed_mps:
        return False
    if prev_alt_m is None or prev_t is None:
        return True
    dt = max(t - prev_t, 1e-3)
    return abs(alt_m - prev_alt_m) <= cfg.max_jump_m + cfg.max_speed_mps * dt
