"""Model-based fuzz of the bus receive rules: random streams of samples (garbage keys,
corrupted envelopes, wrong versions, NaN/inf, oversize vectors, replayed and out-of-order
sequence numbers, another agent's id, unknown senders) and liveliness events are fed to
:class:`Inbox` and to a small reference model of the rules in ``bus.py``'s docstring.  The
per-reason drop counters, the accepted counts and the latest-value table must agree exactly,
and ``internal_error`` (a swallowed bug) must stay 0.

tests/bus covers each rule once by hand and fuzzes the codec with random / mutated bytes;
this adds arbitrary interleavings with an exact oracle."""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_service.bus.bus import (
    MAX_CHALLENGERS,
    SEQ_HISTORY,
    STREAM_GAP,
    TAKEOVER_SAMPLES,
    DropReason,
    Inbox,
)
from swarm_service.bus.codec import (
    MAGIC,
    Command,
    CommandName,
    GainEvent,
    Kind,
    Role,
    State,
    Telemetry,
    encode,
)
from swarm_service.bus.keys import SwarmKeys

SWARM = "alpha"
SELF = "f1"
MEMBERS = ("lead", "f1", "f2")
OPERATORS = ("operator",)
KEYS = SwarmKeys(SWARM)
_HEADER = struct.Struct("<4sBBBBQdI")
_CHANNEL_KIND = {"state": Kind.STATE, "telemetry": Kind.TELEMETRY, "gain": Kind.GAIN,
                 "cmd": Kind.COMMAND}
_KIND_NAME = {Kind.STATE: "state", Kind.TELEMETRY: "telemetry", Kind.GAIN: "gain",
              Kind.COMMAND: "cmd"}
_VALID_NAME = set(MEMBERS) | set(OPERATORS) | {"mallory"}

#: corruption -> the codec reason it must produce (None: the payload is well formed)
CORRUPTIONS: dict[str, str | None] = {
    "none": None,
    "version": "bad_version",
    "unknown_kind": "wrong_kind",
    "other_kind": "wrong_kind",
    "flags": "malformed",
    "truncated": "malformed",
    "garbage": "malformed",
    "bad_sender": "malformed",
    "nan": "non_finite",
    "inf_time": "non_finite",
    "too_large": "too_large",
}


def _body(kind: Kind, z: float) -> State | Telemetry | GainEvent | Command:
    if kind is Kind.STATE:
        return State(Role.FOLLOWER, (z, 0.5), 1, 2.0, 0.0)
    if kind is Kind.TELEMETRY:
        return Telemetry({"altitude_m": z, "ticks": 3})
    if kind is Kind.GAIN:
        return GainEvent(True, "accepted", (1.0, z), (1.1, z), (3.0,), (4.0,), 0.001)
    return Command(CommandName.LAND)


def _payload(kind: Kind, sender: str, seq: int, corruption: str, z: float) -> bytes:
    if corruption == "other_kind":
        kind = Kind.TELEMETRY if kind is not Kind.TELEMETRY else Kind.STATE
    good = bytearray(encode(_body(kind, z), sender=sender, seq=seq, sent_at_s=5.0))
    if corruption == "version":
        good[4] = 2
    elif corruption == "unknown_kind":
        good[5] = 9
    elif corruption == "flags":
        good[7] = 1
    elif corruption == "truncated":
        return bytes(good[: max(0, len(good) - 3)])
    elif corruption == "garbage":
        return b"XX" + bytes(good[2:])  # bad magic
    elif corruption == "bad_sender":
        name = sender.encode()
        return bytes(good).replace(name, b"/" * len(name), 1)
    elif corruption == "inf_time":
        struct.pack_into("<d", good, 16, math.inf)
    elif corruption == "nan":
        body_start = _HEADER.size + len(sender)
        if kind is Kind.STATE:
            struct.pack_into("<d", good, body_start + 4, math.nan)  # altitude_m
        else:
            body = b'{"x":NaN}'
            return _HEADER.pack(MAGIC, 1, kind, len(sender), 0, seq, 5.0,
                                len(body)) + sender.encode() + body
    elif corruption == "too_large":
        if kind is Kind.STATE:
            body = struct.pack("<BBHdd", 1, 200, 1, 1.0, 0.0) + b"\x00" * 1600
        else:
            body = json.dumps({"accepted": True, "reason": "x", "k_old": [1.0] * 1100,
                               "k_new": None, "theta": [], "p_diag": [],
                               "compute_time_s": None}).encode()
            if kind is not Kind.GAIN:  # only gain events bound their vectors
                body = b"\x00" * 70_000
        return _HEADER.pack(MAGIC, 1, kind, len(sender), 0, seq, 5.0,
                            len(body)) + sender.encode() + body
    return bytes(good)


@dataclass
class Slot:
    """One (sender, kind) of the reference model: every accepted number since the last
    reset/takeover, the stale floor and the challenger streams (oldest-touched first)."""

    accepted: list[int]
    at: float
    floor: int = -1
    total: int = 1
    challengers: list[list[int]] = field(default_factory=list)  # [last, n, since]


@dataclass
class Model:
    """The receive rules of bus.py, written out plainly."""

    silence_s: float | None
    now: float = 100.0
    slots: dict[tuple[str, Kind], Slot] = field(default_factory=dict)
    armed: set[tuple[str, Kind]] = field(default_factory=set)
    latest_state: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    accepted: dict[str, int] = field(default_factory=dict)
    resets: int = 0
    takeovers: int = 0

    def drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def sequence(self, slot: tuple[str, Kind], seq: int) -> str | None:
        armed = slot in self.armed
        self.armed.discard(slot)
        sl = self.slots.get(slot)
        if sl is None:
            self.slots[slot] = Slot([seq], self.now)
            return None
        high = sl.accepted[-1]
        if seq > high:
            if len(sl.accepted) >= SEQ_HISTORY:
                sl.floor = sl.accepted[-SEQ_HISTORY]
            sl.accepted.append(seq)
            sl.at, sl.total = self.now, sl.total + 1
            return None

        def restart() -> None:
            sl.accepted, sl.floor, sl.at = [seq], seq - 1, self.now
            sl.total += 1
            sl.challengers.clear()

        if armed or (self.silence_s is not None and self.now - sl.at >= self.silence_s):
            restart()
            self.resets += 1
            return None
        if seq == high:
            return "duplicate"
        if seq <= sl.floor or seq in sl.accepted[-SEQ_HISTORY:]:
            return "out_of_order"
        fits = sorted((c for c in sl.challengers if c[0] < seq <= c[0] + STREAM_GAP),
                      key=lambda c: (c[0], c[1]))
        if fits:
            ch = fits[-1]
            sl.challengers = [c for c in sl.challengers if c is not ch]
        else:
            if len(sl.challengers) == MAX_CHALLENGERS:
                del sl.challengers[0]
            ch = [seq, 0, sl.total]
        sl.challengers.append(ch)
        ch[0], ch[1] = seq, ch[1] + 1
        if ch[1] >= TAKEOVER_SAMPLES and ch[1] > 2 * (sl.total - ch[2]):
            restart()
            self.takeovers += 1
            return None
        return "out_of_order"

    def sample(self, key_agent: str, channel: str, sender: str, seq: int,
               corruption: str, is_put: bool) -> None:
        kind = _CHANNEL_KIND.get(channel)
        if kind is None or key_agent not in _VALID_NAME:
            return self.drop("bad_key")
        if not is_put:
            return self.drop("not_put")
        reason = CORRUPTIONS[corruption]
        if reason is not None:
            return self.drop(reason)
        if kind is Kind.COMMAND:
            if key_agent != SELF:
                return self.drop("bad_key")
            allowed = sender in MEMBERS or sender in OPERATORS
        else:
            allowed = sender in MEMBERS
        if not allowed:
            return self.drop("unknown_sender")
        if sender == SELF:
            return self.drop("own_id")
        if kind is not Kind.COMMAND and key_agent != sender:
            return self.drop("sender_mismatch")
        why = self.sequence((sender, kind), seq)
        if why is not None:
            return self.drop(why)
        if kind is Kind.STATE:
            self.latest_state[sender] = seq
        self.accepted[_KIND_NAME[kind]] = self.accepted.get(_KIND_NAME[kind], 0) + 1
        return None

    def alive(self, agent: str) -> None:
        if agent in MEMBERS or agent in OPERATORS:
            self.armed.update((agent, k) for k in Kind)
        else:
            self.drop("unknown_sender")


sample_events = st.tuples(
    st.just("sample"),
    st.sampled_from([*MEMBERS, "mallory", "operator", "bad name", "*", "lead/x"]),  # key agent
    st.sampled_from(["state", "state", "telemetry", "gain", "cmd", "alive", "bogus"]),
    st.sampled_from([*MEMBERS, "operator", "mallory"]),                           # sender
    st.one_of(st.integers(0, 12), st.integers(0, 300),                           # seq
              st.sampled_from([2**64 - 1, 2**63])),
    st.sampled_from(sorted(CORRUPTIONS) + ["none"] * 6),
    st.sampled_from([True] * 5 + [False]),                                       # is_put
)
events = st.lists(st.one_of(
    sample_events,
    st.tuples(st.just("alive"), st.sampled_from([*MEMBERS, "operator", "mallory"])),
    st.tuples(st.just("advance"), st.sampled_from([0.1, 1.0, 5.0])),
), max_size=120)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events, st.sampled_from([None, 2.0]), st.floats(-1e6, 1e6))
def test_inbox_agrees_with_the_reference_rules_on_any_stream(
    evs: list[tuple[object, ...]], silence_s: float | None, z: float
) -> None:
    clock = [100.0]
    inbox = Inbox(KEYS, self_id=SELF, members=frozenset(MEMBERS),
                  operators=frozenset(OPERATORS), clock=lambda: clock[0],
                  restart_silence_s=silence_s)
    model = Model(silence_s)
    for ev in evs:
        if ev[0] == "advance":
            clock[0] += float(ev[1])  # type: ignore[arg-type]
            model.now = clock[0]
        elif ev[0] == "alive":
            agent = str(ev[1])
            inbox.on_liveliness(KEYS.alive(agent), True)
            model.alive(agent)
        else:
            _, key_agent, channel, sender, seq, corruption, is_put = ev
            assert isinstance(key_agent, str) and isinstance(channel, str)
            assert isinstance(sender, str) and isinstance(seq, int)
            assert isinstance(corruption, str) and isinstance(is_put, bool)
            kind = _CHANNEL_KIND.get(channel, Kind.STATE)
            payload = _payload(kind, sender, seq, corruption, z)
            key = f"swarm/{SWARM}/{key_agent}/{channel}"
            got = inbox.on_sample(key, payload, is_put)
            model.sample(key_agent, channel, sender, seq, corruption, is_put)
            if got is not None:  # what was accepted is typed and finite
                assert got.sender == sender and got.seq == seq
                if isinstance(got.body, State):
                    assert all(math.isfinite(v) for v in got.body.zeta)
    c = inbox.counters({})
    assert c.dropped["internal_error"] == 0
    assert {k: v for k, v in c.dropped.items() if v} == model.dropped
    assert {k: v for k, v in c.accepted.items() if v} == model.accepted
    assert c.sequence_resets == model.resets
    assert c.sequence_takeovers == model.takeovers
    for sender in MEMBERS:
        entry = inbox.latest(sender, Kind.STATE)
        assert (entry[0].seq if entry else None) == model.latest_state.get(sender)
    assert set(c.dropped) == {r.value for r in DropReason}


seq_events = st.lists(st.one_of(
    st.tuples(st.just("sample"), st.sampled_from(["lead", "f2"]),
              st.sampled_from(["state", "telemetry"]),
              st.one_of(st.integers(0, 200), st.integers(10**6, 10**6 + 200),
                        st.sampled_from([2**64 - 1, 2**64 - 2, 2**63]))),
    st.tuples(st.just("run"), st.sampled_from(["lead", "f2"]), st.integers(0, 10**6),
              st.integers(1, 5), st.integers(1, 70)),
    st.tuples(st.just("alive"), st.sampled_from(["lead", "f2"])),
    st.tuples(st.just("advance"), st.sampled_from([0.1, 1.0, 5.0])),
), max_size=80)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq_events, st.sampled_from([None, 2.0]))
def test_sequence_rules_agree_with_the_reference_on_forged_replayed_and_restarted_streams(
    evs: list[tuple[object, ...]], silence_s: float | None
) -> None:
    """Valid samples only, so that every one reaches the sequence rules: forged extremes,
    runs of consecutive numbers (a sender's stream, a replay of one), restarts."""
    clock = [100.0]
    inbox = Inbox(KEYS, self_id=SELF, members=frozenset(MEMBERS),
                  operators=frozenset(OPERATORS), clock=lambda: clock[0],
                  restart_silence_s=silence_s)
    model = Model(silence_s)
    accepted = {Kind.STATE: 0, Kind.TELEMETRY: 0}

    def put(agent: str, channel: str, seq: int) -> None:
        kind = _CHANNEL_KIND[channel]
        got = inbox.on_sample(f"swarm/{SWARM}/{agent}/{channel}",
                              _payload(kind, agent, seq, "none", 1.0))
        model.sample(agent, channel, agent, seq, "none", True)
        assert (got is not None) == (model.accepted.get(_KIND_NAME[kind], 0) > accepted[kind])
        accepted[kind] = model.accepted.get(_KIND_NAME[kind], 0)

    for ev in evs:
        if ev[0] == "advance":
            clock[0] += float(ev[1])  # type: ignore[arg-type]
            model.now = clock[0]
        elif ev[0] == "alive":
            inbox.on_liveliness(KEYS.alive(str(ev[1])), True)
            model.alive(str(ev[1]))
        elif ev[0] == "run":
            _, agent, start, step, n = ev
            assert isinstance(start, int) and isinstance(step, int) and isinstance(n, int)
            for i in range(n):
                put(str(agent), "state", start + i * step)
        else:
            assert isinstance(ev[3], int)
            put(str(ev[1]), str(ev[2]), ev[3])
    c = inbox.counters({})
    assert c.dropped["internal_error"] == 0
    assert {k: v for k, v in c.dropped.items() if v} == model.dropped
    assert {k: v for k, v in c.accepted.items() if v} == model.accepted
    assert (c.sequence_resets, c.sequence_takeovers) == (model.resets, model.takeovers)
    for sender in ("lead", "f2"):
        entry = inbox.latest(sender, Kind.STATE)
        assert (entry[0].seq if entry else None) == model.latest_state.get(sender)
