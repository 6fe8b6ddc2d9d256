"""Plausibility of the consensus states an agent reads from its neighbours (pure; every time
is an explicit argument on the agent's monotonic clock).

The bus only vouches that a sample is well formed, comes from a member under its own key and
is in order (:mod:`swarm_service.bus.bus`); without the router's ACL anyone on the network can
publish a sample under the leader's name.  What a sample *says* is checked here, on every field
the agent uses: ``zeta`` drives the observer (eq. 9), ``hops_to_leader`` decides whether a path
to the leader exists (leader loss), ``altitude_m`` and ``vz_mps`` are what the leader's ``zeta``
must equal.  Checks, the first that fails names the reason (:class:`Reason`):

``role``          the configured leader says role leader with 0 hops; every other member says
                  follower with at least 1 hop (a follower claiming 0 hops fakes a direct link
                  to the leader, and a leader-role state from a follower fakes the leader)
``zeta_shape``    ``zeta`` has the observer's ``q`` entries
``altitude``      ``altitude_m`` within the swarm's envelope ``[min_altitude_m - margin,
                  max_altitude_m + margin]``
``climb_rate``    ``|vz_mps| <= max_speed_mps``
``zeta``          ``zeta[0]`` (the leader's altitude) within the envelope, ``|zeta[1]|`` (its
                  climb rate) within ``max_speed_mps``; every entry finite
``inconsistent``  leader only: ``zeta`` is the leader's own ``(altitude_m, vz_mps)`` (``ζ_0 =
                  v``), within ``consistency_m`` / ``consistency_mps``; a state with a true
                  altitude and ``zeta`` 40 m off fails here
``jump_sender``   against the sender's previous plausible sample ``dt`` earlier:
                  ``|Δ altitude_m|`` and ``|Δ zeta[0]|`` at most ``max_jump_m +
                  max_speed_mps·dt`` (as ArduPilot Follow's FOLL_DIST_MAX)
``jump_estimate`` against what the receiver's own observer holds now: ``|zeta[0] - ζ_i[0]|``
                  at most ``max_jump_m + max_speed_mps·dt``, ``dt`` since the sender's previous
                  plausible sample (before the first one: since the sender was first heard,
                  so a receiver whose first guess was far off accepts the truth after a while)

Hop counts above ``N - 1`` are not a lie but a stale relay loop: the caller treats them as "no
path" (they pass here).  An implausible sample is dropped and counted by reason; a sender with
``quarantine_after`` implausible samples within ``quarantine_window_s`` is *quarantined* for
``quarantine_s``: all its samples are ignored (it leaves the observer's weights, and counts as
no path to the leader), the quarantine is counted and reported once
(:class:`Quarantined`).  Defaults keep a quarantine (5 s) shorter than the gap between
LEADER_HOLD and LEADER_LAND (7 s), so a wrongly quarantined leader costs a hold, not a landing.
Each sample is judged once (by sender and sequence number), however often it is read.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

from swarm_service.agent.ports import StateBody as StateLike


class Reason(StrEnum):
    """Why a neighbour's state was judged implausible."""

    ROLE = "role"
    ZETA_SHAPE = "zeta_shape"
    ALTITUDE = "altitude"
    CLIMB_RATE = "climb_rate"
    ZETA = "zeta"
    INCONSISTENT = "inconsistent"
    JUMP_SENDER = "jump_sender"
    JUMP_ESTIMATE = "jump_estimate"


@dataclass(frozen=True)
class PlausibilityLimits:
    """Bounds of a believable state; the envelope and speed come from the swarm config."""

    min_altitude_m: float
    max_altitude_m: float
    max_speed_mps: float
    """Largest believable climb rate [m/s] (``failsafe.max_speed_mps``)."""
    max_jump_m: float
    """Believable jump on top of ``max_speed_mps·dt`` [m] (``failsafe.max_jump_m``)."""
    envelope_margin_m: float = 2.0
    """Allowance beyond the altitude envelope [m] (take-off, landing, overshoot)."""
    consistency_m: float = 0.5
    """How far the leader's ``zeta[0]`` may be from its ``altitude_m`` [m].  Ours publishes
    them equal; the slack admits a leader that publishes a filtered estimate."""
    consistency_mps: float = 1.0
    """Likewise for ``zeta[1]`` and ``vz_mps`` [m/s]."""
    quarantine_after: int = 5
    """Implausible samples within ``quarantine_window_s`` that quarantine a sender."""
    quarantine_window_s: float = 2.0
    quarantine_s: float = 5.0
    """How long a quarantined sender is ignored [s]."""

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_jump_m", "quarantine_window_s", "quarantine_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"plausibility {name} must be a positive number, got {v}")
        for name in ("envelope_margin_m", "consistency_m", "consistency_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"plausibility {name} must be >= 0, got {v}")
        if not (math.isfinite(self.min_altitude_m) and math.isfinite(self.max_altitude_m)
                and self.min_altitude_m < self.max_altitude_m):
            raise ValueError("plausibility: min_altitude_m must be below max_altitude_m")
        if self.quarantine_after < 1:
            raise ValueError("plausibility quarantine_after must be >= 1")

    def jump_allowance_m(self, dt_s: float) -> float:
        return self.max_jump_m + self.max_speed_mps * max(dt_s, 0.0)


def implausible(
    sender_is_leader: bool,
    st: StateLike,
    q: int,
    lim: PlausibilityLimits,
    prev: tuple[float, float, float] | None = None,
    own_zeta0_m: float | None = None,
    dt_s: float = 0.0,
) -> Reason | None:
    """The first check ``st`` fails, or ``None`` (believable).

    ``prev`` is ``(altitude_m, zeta[0], receive time)`` of the sender's previous plausible
    sample (``None``: none yet) and ``dt_s`` the time since it (or since the sender was first
    heard); ``own_zeta0_m`` the receiver's current leader
    altitude estimate (``None``: no estimate yet).  Pure.
    """
    return (_role(sender_is_leader, st) or _fields(sender_is_leader, st, q, lim)
            or _jump(st.altitude_m, st.zeta[0], lim.jump_allowance_m(dt_s), prev, own_zeta0_m))


def _role(sender_is_leader: bool, st: StateLike) -> Reason | None:
    hops = st.hops_to_leader
    if sender_is_leader:
        return Reason.ROLE if st.role != "leader" or hops != 0 else None
    return Reason.ROLE if st.role != "follower" or hops == 0 else None


def _fields(sender_is_leader: bool, st: StateLike, q: int,
            lim: PlausibilityLimits) -> Reason | None:
    zeta = st.zeta
    if len(zeta) != q or q < 2:
        return Reason.ZETA_SHAPE
    lo, hi = lim.min_altitude_m - lim.envelope_margin_m, lim.max_altitude_m + lim.envelope_margin_m
    if not (math.isfinite(st.altitude_m) and lo <= st.altitude_m <= hi):
        return Reason.ALTITUDE
    if not (math.isfinite(st.vz_mps) and abs(st.vz_mps) <= lim.max_speed_mps):
        return Reason.CLIMB_RATE
    if not (all(math.isfinite(z) for z in zeta) and lo <= zeta[0] <= hi
            and abs(zeta[1]) <= lim.max_speed_mps):
        return Reason.ZETA
    if sender_is_leader and (abs(zeta[0] - st.altitude_m) > lim.consistency_m
                             or abs(zeta[1] - st.vz_mps) > lim.consistency_mps):
        return Reason.INCONSISTENT
    return None


def _jump(altitude_m: float, zeta0_m: float, allow: float,
          prev: tuple[float, float, float] | None, own_zeta0_m: float | None) -> Reason | None:
    if prev is not None and (abs(altitude_m - prev[0]) > allow
                             or abs(zeta0_m - prev[1]) > allow):
        return Reason.JUMP_SENDER
    if own_zeta0_m is not None and abs(zeta0_m - own_zeta0_m) > allow:
        return Reason.JUMP_ESTIMATE
    return None


@dataclass(frozen=True)
class Quarantined:
    """A sender was quarantined (reported once)."""

    sender: str
    at_s: float
    until_s: float
    reasons: dict[str, int]
    """Its implausible samples by reason, so far."""


@dataclass
class _Sender:
    last_seq: int | None = None
    last_ok: bool = True
    prev: tuple[float, float, float] | None = None  # altitude, zeta[0], receive time
    first_s: float | None = None  # receive time of its first sample
    bad_at: deque[float] = field(default_factory=deque)
    until_s: float = -math.inf
    reasons: dict[str, int] = field(default_factory=dict)


class NeighbourFilter:
    """Judges every neighbour's state once, counts what it drops, quarantines liars.

    ``accept(sender, seq, state, received_s, now_s, own_zeta0_m)`` is the one entry point;
    ``counts`` (by reason), ``quarantines``, ``ignored_quarantined`` and :meth:`quarantined`
    are what the agent reports; :meth:`take_events` returns new quarantines once.
    """

    def __init__(self, leader_id: str, q: int, limits: PlausibilityLimits) -> None:
        self.leader_id = leader_id
        self.q = q
        self.limits = limits
        self.counts: dict[str, int] = dict.fromkeys((r.value for r in Reason), 0)
        self.by_sender: dict[str, int] = {}
        """Implausible samples per sender."""
        self.quarantines = 0
        self.ignored_quarantined = 0
        """Samples ignored because their sender was quarantined."""
        self._senders: dict[str, _Sender] = {}
        self._events: list[Quarantined] = []

    def accept(self, sender: str, seq: int, st: StateLike, received_s: float, now_s: float,
               own_zeta0_m: float | None) -> bool:
        """Whether to use ``st`` (``seq`` from ``sender``, received at ``received_s``) now;
        ``own_zeta0_m``: the receiver's current leader-altitude estimate (``None``: none yet).
        A sample already judged keeps its verdict (counted once)."""
        s = self._senders.setdefault(sender, _Sender())
        if now_s < s.until_s:
            if seq != s.last_seq:
                s.last_seq, s.last_ok = seq, False
                self.ignored_quarantined += 1
            return False
        if seq == s.last_seq:
            return s.last_ok
        if s.first_s is None:
            s.first_s = received_s
        dt = received_s - (s.prev[2] if s.prev is not None else s.first_s)
        reason = implausible(sender == self.leader_id, st, self.q, self.limits, s.prev,
                             own_zeta0_m, max(dt, 1e-3))
        s.last_seq, s.last_ok = seq, reason is None
        if reason is None:
            s.prev = (st.altitude_m, st.zeta[0], received_s)
            return True
        self.counts[reason.value] += 1
        self.by_sender[sender] = self.by_sender.get(sender, 0) + 1
        s.reasons[reason.value] = s.reasons.get(reason.value, 0) + 1
        lim = self.limits
        s.bad_at.append(now_s)
        while s.bad_at and s.bad_at[0] < now_s - lim.quarantine_window_s:
            s.bad_at.popleft()
        if len(s.bad_at) >= lim.quarantine_after:
            s.until_s = now_s + lim.quarantine_s
            s.bad_at.clear()
            self.quarantines += 1
            self._events.append(Quarantined(sender, now_s, s.until_s, dict(s.reasons)))
        return False

    def quarantined(self, now_s: float) -> frozenset[str]:
        """Senders ignored at ``now_s``."""
        return frozenset(k for k, s in self._senders.items() if now_s < s.until_s)

    def take_events(self) -> list[Quarantined]:
        out, self._events = self._events, []
        return out

    @property
    def implausible_total(self) -> int:
        return sum(self.counts.values())
