"""The agent-facing bus: :class:`AgentBus` for one drone's controller and :class:`SwarmWatcher`
for the monitor.  No zenoh type crosses this API; zenoh is imported when a bus is opened.

Receive rules (applied by :class:`Inbox`, shared by both, pure apart from its lock and clock):

1. the key must be ``swarm/<swarm>/<agent>/<state|telemetry|gain|cmd>`` (else ``bad_key``),
   and a DELETE sample on a data key is ``not_put``;
2. the payload must decode as the kind the key carries (codec reasons: ``malformed``,
   ``bad_version``, ``wrong_kind``, ``non_finite``, ``too_large``);
3. the envelope's sender must be a configured member (for ``cmd``: a member or an operator;
   else ``unknown_sender``), must not be this process's own id arriving from the network
   (``own_id``: a second process runs under our name), and for state/telemetry/gain must equal
   the key's agent segment (``sender_mismatch``: one agent publishing another's state, or a
   replay of another agent's payload on its key);
4. sequence numbers increase per (sender, kind).  A number above the high-water mark is
   accepted and becomes the mark; equal to it is ``duplicate``; below it is ``out_of_order``
   (a replay or a reordering), with two exceptions:

   * **Restart rule**: a lower number is accepted as a sender restart (a) for the first sample
     of each kind after the sender's liveliness token was (re-)declared, or (b) if
     ``restart_silence_s`` is set and nothing of that kind was accepted from the sender for at
     least that long on the receive clock.  Publishers start each kind's sequence at their wall
     clock in microseconds, so a restarted sender's numbers normally continue upwards and need
     no reset at all; (a) and (b) cover a clock stepped backwards (``sequence_resets``).
   * **Takeover rule** (a forged number cannot lock a sender out).  The envelope is not
     signed, so without the router's ACL anyone on the network can publish one sample under
     a member's name with seq = 2^64-1; a plain high-water mark would then refuse that
     member for ever (for the leader: LEADER_HOLD after 3.5 s, LEADER_LAND after 10.5 s).
     So a lower number that is *fresh* -- never accepted, and above the oldest of the last
     :data:`SEQ_HISTORY` accepted numbers (older ones stay ``out_of_order`` for good, which
     keeps replays out) -- is filed in a *challenger* stream (each number at most
     :data:`STREAM_GAP` above the stream's last).  A challenger that has gathered
     :data:`TAKEOVER_SAMPLES` samples, and more than twice as many as the slot accepted since
     the challenger began, takes over: its newest sample is accepted and becomes the
     high-water mark, and everything below it is stale (``sequence_takeovers``).  A burst of
     forged samples, whatever their numbers, thus holds back ``TAKEOVER_SAMPLES - 1`` of the
     sender's samples (0.1 s of states at 20 Hz, 0.4 s of 5 Hz telemetry: within one lease;
     each forged sample accepted while a challenger gathers asks two more of it), and each
     forged number above the mark is accepted once: what it *says* is for the agent
     to judge (:mod:`swarm_service.agent.plausibility`).  A sender whose numbers jump ahead
     (restart, lost samples) is accepted at once, as before; a reordered sample is still
     ``out_of_order`` (one sample is no stream).  What this cannot do: tell the sender from a
     forger who keeps publishing at more than half the sender's rate, or stop a stream of
     fresh numbers injected while the real sender is silent -- only the router's ACL can
     (``deploy/zenoh/*-acl.json5``, ``*-mtls.json5``).

Accepted state samples go to a latest-value table (one entry per sender, no backlog) stamped
with the receive time on the injected monotonic clock; :meth:`AgentBus.latest` is a lock-free
dict read.  Staleness is for the caller to judge from the returned age.
"""

from __future__ import annotations

import itertools
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, cast

from swarm_service.bus.codec import (
    BY_CHANNEL,
    MESSAGES,
    Body,
    Command,
    GainEvent,
    JsonValue,
    Kind,
    Message,
    PayloadError,
    State,
    Telemetry,
    decode,
    encode,
)
from swarm_service.bus.keys import ALIVE_SEGMENT, Channel, SwarmKeys, validate_name
from swarm_service.bus.session import BusConfig, BusError, open_session
from swarm_service.errors import ConfigError

if TYPE_CHECKING:
    import zenoh

Clock = Callable[[], float]

SEQ_HISTORY = 64
"""Accepted sequence numbers remembered per (sender, kind); below the oldest is stale."""
STREAM_GAP = 64
"""Largest step between consecutive samples of one challenger stream (lost samples)."""
TAKEOVER_SAMPLES = 3
"""Samples a challenger stream needs (and > 2x the accepted ones meanwhile) to take over."""
MAX_CHALLENGERS = 4
"""Challenger streams tracked per (sender, kind); the least recently extended is evicted."""


class DropReason(StrEnum):
    """Why a received sample was dropped (codec reasons first, then bus rules)."""

    MALFORMED = "malformed"
    BAD_VERSION = "bad_version"
    WRONG_KIND = "wrong_kind"
    NON_FINITE = "non_finite"
    TOO_LARGE = "too_large"
    BAD_KEY = "bad_key"
    NOT_PUT = "not_put"
    UNKNOWN_SENDER = "unknown_sender"
    SENDER_MISMATCH = "sender_mismatch"
    OWN_ID = "own_id"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    QUEUE_OVERFLOW = "queue_overflow"
    """Watcher/command queue full: the oldest entry was discarded."""
    INTERNAL_ERROR = "internal_error"
    """A bug in a receive handler; counted so that it shows, never raised on zenoh's thread."""


_CHANNEL_KIND = {channel: m.kind for channel, m in BY_CHANNEL.items()}
_KIND_NAME = {m.kind: m.channel.value for m in MESSAGES}
"""Counter names: a kind is counted under its channel (``state``, ``telemetry``, ``gain``,
``cmd``)."""


@dataclass(frozen=True)
class MembershipEvent:
    """A member's liveliness token appeared (``joined``) or disappeared."""

    agent: str
    joined: bool
    at_s: float
    """Receive time on the bus's monotonic clock [s]."""


@dataclass(frozen=True)
class BusCounters:
    """A snapshot of a bus's counters."""

    accepted: Mapping[str, int]
    """Accepted samples by kind (``state``, ``telemetry``, ``gain``, ``cmd``)."""
    dropped: Mapping[str, int]
    """Dropped samples by :class:`DropReason` value (every reason present, zeros included)."""
    published: Mapping[str, int]
    """Samples this bus published, by kind."""
    joins: int
    leaves: int
    sequence_resets: int
    """Lower sequence numbers accepted under the restart rule."""
    sequence_takeovers: int = 0
    """Lower-numbered streams that took over under the takeover rule (a stray or forged high
    number was out-voted by the sender's own stream)."""

    def as_dict(self) -> dict[str, int]:
        """Flat ``{"accepted.state": n, "dropped.malformed": n, ...}`` (for Prometheus)."""
        out = {f"accepted.{k}": v for k, v in self.accepted.items()}
        out.update({f"dropped.{k}": v for k, v in self.dropped.items()})
        out.update({f"published.{k}": v for k, v in self.published.items()})
        out.update(joins=self.joins, leaves=self.leaves, sequence_resets=self.sequence_resets,
                   sequence_takeovers=self.sequence_takeovers)
        return out

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


class _Challenger:
    """A run of fresh sequence numbers below the high-water mark (see the takeover rule)."""

    __slots__ = ("last", "n", "since")

    def __init__(self, seq: int, since: int) -> None:
        self.last = seq
        self.n = 0
        self.since = since
        """The slot's accepted count when this stream began."""


class _SeqTrack:
    """Sequence state of one (sender, kind): pure, driven by :meth:`Inbox._on_sample`."""

    __slots__ = ("accepted", "at", "challengers", "floor", "recent")

    def __init__(self, seq: int, now: float) -> None:
        self.recent: deque[int] = deque((seq,), maxlen=SEQ_HISTORY)
        """The last accepted numbers, increasing; ``recent[-1]`` is the high-water mark."""
        self.floor = -1
        """Numbers ``<= floor`` are stale (forgotten, or below a reset/takeover point)."""
        self.at = now
        """Receive time of the last accepted sample [s]."""
        self.accepted = 1
        self.challengers: list[_Challenger] = []

    @property
    def high(self) -> int:
        return self.recent[-1]

    def advance(self, seq: int, now: float) -> None:
        """Accept ``seq`` above the high-water mark."""
        if len(self.recent) == SEQ_HISTORY:
            self.floor = self.recent[0]  # about to be forgotten: stale from now on
        self.recent.append(seq)
        self.at = now
        self.accepted += 1

    def restart_at(self, seq: int, now: float) -> None:
        """Accept ``seq`` below the mark as the start of the stream from now on."""
        self.recent = deque((seq,), maxlen=SEQ_HISTORY)
        self.floor = seq - 1
        self.at = now
        self.accepted += 1
        self.challengers.clear()

    def challenge(self, seq: int) -> bool:
        """File a fresh number below the mark; True when its stream takes over."""
        # the stream this number continues: the closest predecessor (the longest on a tie)
        fits = [c for c in self.challengers if c.last < seq <= c.last + STREAM_GAP]
        ch = max(fits, key=lambda c: (c.last, c.n)) if fits else None
        if ch is None:
            if len(self.challengers) >= MAX_CHALLENGERS:
                self.challengers.pop(0)
            ch = _Challenger(seq, self.accepted)
        else:
            self.challengers.remove(ch)
        self.challengers.append(ch)  # most recently extended last
        ch.last = seq
        ch.n += 1
        return ch.n >= TAKEOVER_SAMPLES and ch.n > 2 * (self.accepted - ch.since)


class Inbox:
    """Validation, sequence tracking, latest-value tables, liveliness and counters.

    Thread-safe: zenoh calls :meth:`on_sample` / :meth:`on_liveliness` on its own threads.
    Writers serialise on one lock; :meth:`latest_state` reads a dict without taking it.
    """

    def __init__(
        self,
        keys: SwarmKeys,
        *,
        self_id: str,
        members: frozenset[str],
        operators: frozenset[str],
        clock: Clock,
        restart_silence_s: float | None = None,
    ) -> None:
        self.keys = keys
        self.self_id = self_id
        self.members = members
        self.operators = operators
        self._clock = clock
        self._restart_silence_s = restart_silence_s
        # Re-entrant: wait_for() predicates run under this lock and may read counters().
        self._lock = threading.RLock()
        self.changed = threading.Condition(self._lock)
        self._seq: dict[tuple[str, Kind], _SeqTrack] = {}
        self._armed: set[tuple[str, Kind]] = set()
        self._latest: dict[tuple[str, Kind], tuple[Message[Body], float]] = {}
        self._alive: frozenset[str] = frozenset()
        self._events: deque[MembershipEvent] = deque(maxlen=256)
        self._accepted = dict.fromkeys(_KIND_NAME.values(), 0)
        self._dropped = dict.fromkeys((r.value for r in DropReason), 0)
        self._joins = 0
        self._leaves = 0
        self._resets = 0
        self._takeovers = 0

    # ----------------------------------------------------------------- receive (zenoh threads)

    def drop(self, reason: DropReason) -> None:
        with self._lock:
            self._dropped[reason.value] += 1
            self.changed.notify_all()

    def on_sample(self, key: str, payload: bytes, is_put: bool = True) -> Message[Body] | None:
        """Validate one sample; return the accepted message or ``None`` (dropped, counted)."""
        try:
            return self._on_sample(key, payload, is_put)
        except Exception:  # a bug here must not kill zenoh's callback thread; it is counted
            self.drop(DropReason.INTERNAL_ERROR)
            return None

    def _on_sample(self, key: str, payload: bytes, is_put: bool) -> Message[Body] | None:
        parsed = self.keys.parse(key)
        kind = None if parsed is None else _CHANNEL_KIND.get(parsed[1])
        if parsed is None or kind is None:
            self.drop(DropReason.BAD_KEY)
            return None
        key_agent = parsed[0]
        if not is_put:
            self.drop(DropReason.NOT_PUT)
            return None
        try:
            msg = decode(payload, kind)
        except PayloadError as e:
            self.drop(DropReason(e.reason.value))
            return None
        sender = msg.sender
        if kind is Kind.COMMAND:
            if key_agent != self.self_id:
                self.drop(DropReason.BAD_KEY)
                return None
            allowed = sender in self.members or sender in self.operators
        else:
            allowed = sender in self.members
        if not allowed:
            self.drop(DropReason.UNKNOWN_SENDER)
            return None
        if sender == self.self_id:
            self.drop(DropReason.OWN_ID)
            return None
        if kind is not Kind.COMMAND and key_agent != sender:
            self.drop(DropReason.SENDER_MISMATCH)
            return None
        now = self._clock()
        with self._lock:
            slot = (sender, kind)
            reason = self._sequence(slot, msg.seq, now)
            if reason is not None:
                self.drop(reason)
                return None
            if kind is Kind.STATE or kind is Kind.TELEMETRY:
                # One dict store: readers see the old or the new tuple, never a mix.
                self._latest[slot] = (msg, now)
            self._accepted[_KIND_NAME[kind]] += 1
            self.changed.notify_all()
        return msg

    def _sequence(self, slot: tuple[str, Kind], seq: int, now: float) -> DropReason | None:
        """Apply rule 4 (module docstring) to ``seq``; ``None``: accepted.  Under the lock."""
        track = self._seq.get(slot)
        armed = slot in self._armed
        self._armed.discard(slot)
        if track is None:
            self._seq[slot] = _SeqTrack(seq, now)
            return None
        if seq > track.high:
            track.advance(seq, now)
            return None
        silent = self._restart_silence_s is not None and now - track.at >= self._restart_silence_s
        if armed or silent:
            track.restart_at(seq, now)
            self._resets += 1
            return None
        if seq == track.high:
            return DropReason.DUPLICATE
        if seq <= track.floor or seq in track.recent:
            return DropReason.OUT_OF_ORDER  # a replay, or older than anything remembered
        if track.challenge(seq):
            track.restart_at(seq, now)
            self._takeovers += 1
            return None
        return DropReason.OUT_OF_ORDER

    def on_liveliness(self, key: str, alive: bool) -> None:
        """Track a liveliness token PUT (``alive``) or DELETE."""
        try:
            self._on_liveliness(key, alive)
        except Exception:  # see on_sample
            self.drop(DropReason.INTERNAL_ERROR)

    def _on_liveliness(self, key: str, alive: bool) -> None:
        parsed = self.keys.parse(key)
        if parsed is None or parsed[1] != ALIVE_SEGMENT:
            self.drop(DropReason.BAD_KEY)
            return
        agent = parsed[0]
        if agent not in self.members and agent not in self.operators:
            self.drop(DropReason.UNKNOWN_SENDER)
            return
        now = self._clock()
        with self._lock:
            if alive:
                # (Re-)declared token: the sender may have restarted; allow one reset per kind.
                self._armed.update((agent, k) for k in Kind)
            if agent in self.members and agent != self.self_id:
                was = agent in self._alive
                if alive and not was:
                    self._alive = self._alive | {agent}
                    self._joins += 1
                    self._events.append(MembershipEvent(agent, True, now))
                elif not alive and was:
                    self._alive = self._alive - {agent}
                    self._leaves += 1
                    self._events.append(MembershipEvent(agent, False, now))
            self.changed.notify_all()

    # ------------------------------------------------------------------- reads (any thread)

    def latest(self, sender: str, kind: Kind) -> tuple[Message[Body], float] | None:
        """Latest accepted message of ``kind`` from ``sender`` and its age [s], or ``None``."""
        entry = self._latest.get((sender, kind))  # lock-free: one atomic dict read
        if entry is None:
            return None
        msg, received_at = entry
        return msg, self._clock() - received_at

    def alive(self) -> frozenset[str]:
        """Members (other than this process) whose liveliness token is present."""
        return self._alive

    def take_membership_events(self) -> list[MembershipEvent]:
        with self._lock:
            out = list(self._events)
            self._events.clear()
        return out

    def counters(self, published: Mapping[str, int]) -> BusCounters:
        with self._lock:
            return BusCounters(
                accepted=MappingProxyType(dict(self._accepted)),
                dropped=MappingProxyType(dict(self._dropped)),
                published=MappingProxyType(dict(published)),
                joins=self._joins,
                leaves=self._leaves,
                sequence_resets=self._resets,
                sequence_takeovers=self._takeovers,
            )

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (real time, bounded) until ``predicate()`` holds; re-checked on every accepted
        or dropped sample and membership change.  Returns the predicate's last value."""
        with self.changed:
            return self.changed.wait_for(predicate, timeout=timeout_s)


class _Publishing:
    """Per-kind sequence counters and publishers of one sender."""

    def __init__(self, sender: str, wall_clock: Clock) -> None:
        self.sender = sender
        self._wall_clock = wall_clock
        base = int(wall_clock() * 1e6)  # µs since the epoch: survives restarts upwards
        self._seq = {k: itertools.count(base) for k in Kind}
        self.published = dict.fromkeys(_KIND_NAME.values(), 0)

    def payload(self, body: Body, kind: Kind) -> bytes:
        seq = next(self._seq[kind])
        data = encode(body, sender=self.sender, seq=seq, sent_at_s=self._wall_clock())
        return data

    def count(self, kind: Kind) -> None:
        self.published[_KIND_NAME[kind]] += 1


def _put(publisher: Any, data: bytes, what: str) -> None:
    import zenoh

    try:
        publisher.put(data)
    except zenoh.ZError as e:
        raise BusError(f"publishing {what} failed: {e}") from None


def _names(what: str, names: Iterable[str]) -> frozenset[str]:
    return frozenset(validate_name(what, n) for n in names)


class _BusBase(ABC):
    def __init__(
        self,
        config: BusConfig,
        *,
        swarm: str,
        self_id: str,
        members: Iterable[str],
        operators: Iterable[str],
        clock: Clock,
        wall_clock: Clock,
        restart_silence_s: float | None,
    ) -> None:
        self.config = config
        self.keys = SwarmKeys(swarm)
        self.self_id = validate_name("agent", self_id)
        member_set = _names("member", members)
        operator_set = _names("operator", operators)
        if member_set & operator_set:
            raise ConfigError(
                f"names are both member and operator: {sorted(member_set & operator_set)}"
            )
        if restart_silence_s is not None and not restart_silence_s > 0:
            raise ConfigError(f"restart_silence_s must be > 0, got {restart_silence_s!r}")
        self.inbox = Inbox(
            self.keys,
            self_id=self.self_id,
            members=member_set,
            operators=operator_set,
            clock=clock,
            restart_silence_s=restart_silence_s,
        )
        self._clock = clock
        self._pub = _Publishing(self.self_id, wall_clock)
        self._stack: ExitStack | None = None
        self._session: zenoh.Session | None = None
        self._keep: list[object] = []  # declared entities, kept referenced until close

    # ----------------------------------------------------------------------- lifetime

    def __enter__(self) -> _BusBase:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the session and declare everything; all or nothing."""
        if self._stack is not None:
            raise BusError("bus is already open")
        stack = ExitStack()
        try:
            session = stack.enter_context(open_session(self.config))
            self._session = session
            self._declare(session)
        except BaseException:
            self._session = None
            self._keep.clear()
            stack.close()
            raise
        self._stack = stack

    def close(self) -> None:
        """Close the session (undeclares the token: peers see this agent leave)."""
        stack, self._stack = self._stack, None
        self._session = None
        self._keep.clear()
        if stack is not None:
            stack.close()

    @property
    def is_open(self) -> bool:
        return self._stack is not None

    @abstractmethod
    def _declare(self, session: zenoh.Session) -> None:
        """Declare this bus's publishers and subscribers on an open session."""

    def _declare_common(self, session: zenoh.Session) -> None:
        import zenoh

        inbox = self.inbox

        def on_alive(sample: zenoh.Sample) -> None:
            inbox.on_liveliness(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        try:
            self._keep.append(session.liveliness().declare_token(self.keys.alive(self.self_id)))
            self._keep.append(
                session.liveliness().declare_subscriber(
                    self.keys.all_alive(), on_alive, history=True
                )
            )
        except zenoh.ZError as e:
            raise BusError(f"declaring liveliness for {self.self_id!r} failed: {e}") from None

    def _subscribe(
        self, session: zenoh.Session, key: str, on_accept: Callable[[Message[Body]], None] | None
    ) -> None:
        import zenoh

        inbox = self.inbox

        def handler(sample: zenoh.Sample) -> None:
            msg = inbox.on_sample(
                str(sample.key_expr),
                sample.payload.to_bytes(),
                sample.kind == zenoh.SampleKind.PUT,
            )
            if msg is not None and on_accept is not None:
                on_accept(msg)

        try:
            self._keep.append(
                session.declare_subscriber(key, handler, allowed_origin=zenoh.Locality.REMOTE)
            )
        except zenoh.ZError as e:
            raise BusError(f"subscribing to {key!r} failed: {e}") from None

    def _publisher(self, session: zenoh.Session, key: str, express: bool) -> Any:
        import zenoh

        try:
            pub = session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.DROP,
                express=express,
                allowed_destination=zenoh.Locality.REMOTE,
            )
        except zenoh.ZError as e:
            raise BusError(f"declaring publisher {key!r} failed: {e}") from None
        self._keep.append(pub)
        return pub

    # ----------------------------------------------------------------------- reads

    def alive(self) -> frozenset[str]:
        """Members (other than this process) whose liveliness token is present."""
        return self.inbox.alive()

    def take_membership_events(self) -> list[MembershipEvent]:
        """Join/leave events since the last call (bounded to the last 256)."""
        return self.inbox.take_membership_events()

    def counters(self) -> BusCounters:
        """A snapshot of all counters."""
        return self.inbox.counters(self._pub.published)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Block until ``predicate()`` (re-checked on every accepted or dropped sample and
        membership change) or ``timeout_s`` real seconds; returns the predicate's value."""
        return self.inbox.wait_for(predicate, timeout_s)


class AgentBus(_BusBase):
    """One agent's view of the swarm bus.

    ``with AgentBus(cfg, swarm="alpha", agent_id="f1", members=["lead", "f1", "f2"]) as bus:``
    declares ``swarm/alpha/f1/alive``, publishes under ``swarm/alpha/f1/...``, keeps the latest
    state of every other member, and queues commands sent to ``swarm/alpha/f1/cmd`` by a member
    or an operator.
    """

    def __init__(
        self,
        config: BusConfig,
        *,
        swarm: str,
        agent_id: str,
        members: Iterable[str],
        operators: Iterable[str] = ("operator",),
        clock: Clock = time.monotonic,
        wall_clock: Clock = time.time,
        restart_silence_s: float | None = None,
        command_queue_len: int = 16,
        state_sources: Iterable[str] | None = None,
    ) -> None:
        member_list = list(members)
        super().__init__(
            config,
            swarm=swarm,
            self_id=agent_id,
            members=member_list,
            operators=operators,
            clock=clock,
            wall_clock=wall_clock,
            restart_silence_s=restart_silence_s,
        )
        if self.self_id not in self.inbox.members:
            raise ConfigError(f"agent {agent_id!r} is not in the swarm's members {member_list}")
        self.agent_id = self.self_id
        self.state_sources = None if state_sources is None else tuple(state_sources)
        """Whose states to receive (None: every member's); each must be a member."""
        for s in self.state_sources or ():
            if s not in self.inbox.members:
                raise ConfigError(f"state source {s!r} is not in the swarm's members")
        self._commands: deque[Message[Command]] = deque()
        self._command_queue_len = command_queue_len
        self._cmd_lock = threading.Lock()
        self._state_pub: Any = None
        self._telemetry_pub: Any = None
        self._gain_pub: Any = None

    def __enter__(self) -> AgentBus:
        self.open()
        return self

    def _declare(self, session: zenoh.Session) -> None:
        k, me = self.keys, self.self_id
        self._state_pub = self._publisher(session, k.key(me, Channel.STATE), express=True)
        self._telemetry_pub = self._publisher(session, k.key(me, Channel.TELEMETRY), False)
        self._gain_pub = self._publisher(session, k.key(me, Channel.GAIN), False)
        if self.state_sources is None:
            self._subscribe(session, k.all_of(Channel.STATE), None)
        else:
            for src in self.state_sources:
                self._subscribe(session, k.key(src, Channel.STATE), None)
        self._subscribe(session, k.key(me, Channel.CMD), self._on_command)
        self._declare_common(session)

    def _on_command(self, msg: Message[Body]) -> None:
        with self._cmd_lock:
            if len(self._commands) >= self._command_queue_len:
                self._commands.popleft()
                self.inbox.drop(DropReason.QUEUE_OVERFLOW)
            self._commands.append(cast("Message[Command]", msg))

    # ----------------------------------------------------------------------- publish

    def _publish(self, publisher: Any, body: Body, kind: Kind) -> int:
        if publisher is None or not self.is_open:
            raise BusError(f"bus of {self.self_id!r} is not open")
        data = self._pub.payload(body, kind)
        _put(publisher, data, _KIND_NAME[kind])
        self._pub.count(kind)
        return int.from_bytes(data[8:16], "little")

    def publish_state(self, state: State) -> int:
        """Publish own consensus state; returns its sequence number.  Raises
        :class:`~swarm_service.bus.codec.PayloadError` for a non-finite or oversize state."""
        return self._publish(self._state_pub, state, Kind.STATE)

    def publish_telemetry(self, fields: Mapping[str, JsonValue]) -> int:
        """Publish monitoring telemetry (a JSON object, finite numbers, ≤ 64 KiB)."""
        return self._publish(self._telemetry_pub, Telemetry(fields), Kind.TELEMETRY)

    def publish_gain_event(self, event: GainEvent) -> int:
        """Publish an accepted/rejected gain-update event."""
        return self._publish(self._gain_pub, event, Kind.GAIN)

    # ----------------------------------------------------------------------- read

    def latest(self, sender: str) -> tuple[Message[State], float] | None:
        """Latest accepted state of ``sender`` and its age on the bus clock [s], or ``None``.
        O(1), lock-free."""
        return cast("tuple[Message[State], float] | None", self.inbox.latest(sender, Kind.STATE))

    def neighbours(self) -> frozenset[str]:
        """Every member but this agent."""
        return self.inbox.members - {self.self_id}

    def take_commands(self) -> list[Message[Command]]:
        """Commands received since the last call, oldest first."""
        with self._cmd_lock:
            out = list(self._commands)
            self._commands.clear()
        return out


class SwarmWatcher(_BusBase):
    """The monitor's view: every member's state, telemetry and gain events, liveliness, and a
    way to send commands as an operator.

    Telemetry and gain events are queued in arrival order (bounded; overflow drops the oldest
    and is counted) for :meth:`drain`; the latest state and telemetry per agent are kept.
    """

    def __init__(
        self,
        config: BusConfig,
        *,
        swarm: str,
        members: Iterable[str],
        watcher_id: str = "operator",
        clock: Clock = time.monotonic,
        wall_clock: Clock = time.time,
        restart_silence_s: float | None = None,
        queue_len: int = 4096,
    ) -> None:
        super().__init__(
            config,
            swarm=swarm,
            self_id=watcher_id,
            members=members,
            operators=(watcher_id,),
            clock=clock,
            wall_clock=wall_clock,
            restart_silence_s=restart_silence_s,
        )
        self._queue: deque[Message[Body]] = deque()
        self._queue_len = queue_len
        self._queue_lock = threading.Lock()
        self._cmd_pubs: dict[str, Any] = {}

    def __enter__(self) -> SwarmWatcher:
        self.open()
        return self

    def _declare(self, session: zenoh.Session) -> None:
        k = self.keys
        self._subscribe(session, k.all_of(Channel.STATE), None)
        self._subscribe(session, k.all_of(Channel.TELEMETRY), self._enqueue)
        self._subscribe(session, k.all_of(Channel.GAIN), self._enqueue)
        self._declare_common(session)

    def _enqueue(self, msg: Message[Body]) -> None:
        with self._queue_lock:
            if len(self._queue) >= self._queue_len:
                self._queue.popleft()
                self.inbox.drop(DropReason.QUEUE_OVERFLOW)
            self._queue.append(msg)

    def close(self) -> None:
        self._cmd_pubs.clear()
        super().close()

    def drain(self) -> list[Message[Body]]:
        """Telemetry and gain events received since the last call, in arrival order."""
        with self._queue_lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def latest_state(self, agent: str) -> tuple[Message[State], float] | None:
        """Latest state of ``agent`` and its age [s]."""
        return cast("tuple[Message[State], float] | None", self.inbox.latest(agent, Kind.STATE))

    def latest_telemetry(self, agent: str) -> tuple[Message[Telemetry], float] | None:
        """Latest telemetry of ``agent`` and its age [s]."""
        return cast(
            "tuple[Message[Telemetry], float] | None", self.inbox.latest(agent, Kind.TELEMETRY)
        )

    def _cmd_pub(self, target: str) -> Any:
        if self._session is None:
            raise BusError("watcher is not open")
        validate_name("agent", target)
        if target not in self.inbox.members:
            raise ConfigError(f"command target {target!r} is not a member of the swarm")
        pub = self._cmd_pubs.get(target)
        if pub is None:
            pub = self._publisher(self._session, self.keys.key(target, Channel.CMD), False)
            self._cmd_pubs[target] = pub
        return pub

    def command_listened(self, target: str) -> bool:
        """Whether ``target``'s bus subscribes to its ``cmd`` key right now (no wait)."""
        return bool(self._cmd_pub(target).matching_status.matching)

    def send_command(self, target: str, command: Command, timeout_s: float = 2.0) -> bool:
        """Send ``command`` to ``target``'s ``cmd`` key as this operator.  Waits up to
        ``timeout_s`` for a matching subscriber (the target's bus) first; returns whether one
        was present when the command went out.  A reliable link then delivers it."""
        pub = self._cmd_pub(target)
        deadline = time.monotonic() + timeout_s
        matched = bool(pub.matching_status.matching)
        while not matched and time.monotonic() < deadline:
            # zenoh has no blocking wait on matching status in Python; poll it briefly.
            time.sleep(0.01)
            matched = bool(pub.matching_status.matching)
        data = self._pub.payload(command, Kind.COMMAND)
        _put(pub, data, "cmd")
        self._pub.count(Kind.COMMAND)
        return matched
