"""Inbox rules without zenoh: every drop reason, sequence rules and the restart rules, on a fake
clock."""

from __future__ import annotations

import threading

from swarm_service.bus.bus import DropReason, Inbox
from swarm_service.bus.codec import Command, CommandName, Kind, Role, State, Telemetry, encode
from swarm_service.bus.keys import Channel, SwarmKeys

K = SwarmKeys("alpha")


class Clock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def _inbox(clock: Clock, restart_silence_s: float | None = None) -> Inbox:
    return Inbox(
        K,
        self_id="f1",
        members=frozenset({"lead", "f1", "f2"}),
        operators=frozenset({"operator"}),
        clock=clock,
        restart_silence_s=restart_silence_s,
    )


def _state(z: float = 1.0) -> State:
    return State(Role.LEADER, (z, 0.0), 0, 2.0, 0.0)


def _put(inbox: Inbox, agent: str, seq: int, *, sender: str | None = None, z: float = 1.0) -> bool:
    data = encode(_state(z), sender=sender or agent, seq=seq, sent_at_s=1.0)
    return inbox.on_sample(K.key(agent, Channel.STATE), data) is not None  # type: ignore[arg-type]


def _dropped(inbox: Inbox) -> dict[str, int]:
    return {k: v for k, v in inbox.counters({}).dropped.items() if v}


def test_latest_value_replaces_older_and_reports_age() -> None:
    clock = Clock()
    inbox = _inbox(clock)
    assert _put(inbox, "lead", 10, z=1.0)
    clock.t += 0.5
    assert _put(inbox, "lead", 11, z=2.0)
    clock.t += 0.25
    entry = inbox.latest("lead", Kind.STATE)
    assert entry is not None
    msg, age = entry
    assert msg.seq == 11 and msg.body.zeta == (2.0, 0.0)  # type: ignore[union-attr]
    assert age == 0.25
    assert inbox.counters({}).accepted["state"] == 2


def test_duplicate_and_lower_sequence_numbers_are_dropped() -> None:
    inbox = _inbox(Clock())
    assert _put(inbox, "lead", 100)
    assert not _put(inbox, "lead", 100)
    assert not _put(inbox, "lead", 99)
    assert _put(inbox, "lead", 101)
    assert _dropped(inbox) == {"duplicate": 1, "out_of_order": 1}


def test_sequence_reset_is_accepted_once_after_liveliness_is_redeclared() -> None:
    inbox = _inbox(Clock())
    assert _put(inbox, "lead", 1000)
    inbox.on_liveliness(K.alive("lead"), False)
    inbox.on_liveliness(K.alive("lead"), True)
    assert _put(inbox, "lead", 5)  # restarted sender
    assert not _put(inbox, "lead", 3)  # only one reset per re-declaration
    assert inbox.counters({}).sequence_resets == 1
    assert _dropped(inbox) == {"out_of_order": 1}


def test_silence_rule_accepts_a_reset_only_after_the_configured_silence() -> None:
    clock = Clock()
    inbox = _inbox(clock, restart_silence_s=2.0)
    assert _put(inbox, "lead", 1000)
    clock.t += 1.9
    assert not _put(inbox, "lead", 5)
    clock.t += 0.1
    assert _put(inbox, "lead", 5)
    assert inbox.counters({}).sequence_resets == 1


def test_unknown_mismatched_and_own_ids_are_dropped_by_reason() -> None:
    inbox = _inbox(Clock())
    assert not _put(inbox, "intruder", 1)
    assert not _put(inbox, "f2", 1, sender="lead")  # lead's payload on f2's key
    assert not _put(inbox, "lead", 1, sender="intruder")
    assert not _put(inbox, "f1", 1)  # someone on the network claims to be us
    assert _dropped(inbox) == {"unknown_sender": 2, "sender_mismatch": 1, "own_id": 1}


def test_bad_keys_deletes_and_kind_mismatch_are_dropped() -> None:
    inbox = _inbox(Clock())
    data = encode(_state(), sender="lead", seq=1, sent_at_s=1.0)
    assert inbox.on_sample("swarm/beta/lead/state", data) is None
    assert inbox.on_sample("swarm/alpha/lead/other", data) is None
    assert inbox.on_sample("swarm/alpha/lead/state/x", data) is None
    assert inbox.on_sample(K.key("lead", Channel.STATE), data, is_put=False) is None  # type: ignore[arg-type]
    tel = encode(Telemetry({"a": 1}), sender="lead", seq=2, sent_at_s=1.0)
    assert inbox.on_sample(K.key("lead", Channel.STATE), tel) is None  # type: ignore[arg-type]
    assert _dropped(inbox) == {"bad_key": 3, "not_put": 1, "wrong_kind": 1}


def test_commands_come_from_members_or_operators_to_this_agent_only() -> None:
    inbox = _inbox(Clock())
    land = Command(CommandName.LAND)
    ok = encode(land, sender="operator", seq=1, sent_at_s=1.0)
    assert inbox.on_sample(K.key("f1", Channel.CMD), ok) is not None
    other = encode(land, sender="operator", seq=2, sent_at_s=1.0)
    assert inbox.on_sample(K.key("f2", Channel.CMD), other) is None
    stranger = encode(land, sender="hacker", seq=3, sent_at_s=1.0)
    assert inbox.on_sample(K.key("f1", Channel.CMD), stranger) is None
    assert _dropped(inbox) == {"bad_key": 1, "unknown_sender": 1}


def test_liveliness_tracks_join_and_leave_of_members_only() -> None:
    clock = Clock()
    inbox = _inbox(clock)
    inbox.on_liveliness(K.alive("lead"), True)
    inbox.on_liveliness(K.alive("lead"), True)  # repeated PUT: no second join
    inbox.on_liveliness(K.alive("f1"), True)  # ourselves: not a neighbour
    inbox.on_liveliness(K.alive("operator"), True)  # operator: arms resets, not a member
    inbox.on_liveliness(K.alive("ghost"), True)
    clock.t += 1.0
    inbox.on_liveliness(K.alive("lead"), False)
    events = inbox.take_membership_events()
    assert [(e.agent, e.joined, e.at_s) for e in events] == [
        ("lead", True, 50.0),
        ("lead", False, 51.0),
    ]
    assert inbox.alive() == frozenset()
    assert _dropped(inbox) == {"unknown_sender": 1}


def test_concurrent_writers_keep_counts_exact() -> None:
    inbox = _inbox(Clock())
    n = 500

    def writer(agent: str) -> None:
        for seq in range(1, n + 1):
            _put(inbox, agent, seq)
            _put(inbox, agent, seq)  # each duplicated once

    threads = [threading.Thread(target=writer, args=(a,)) for a in ("lead", "f2")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    c = inbox.counters({})
    assert c.accepted["state"] == 2 * n
    assert c.dropped["duplicate"] == 2 * n


def test_every_drop_reason_starts_at_zero_in_the_snapshot() -> None:
    c = _inbox(Clock()).counters({"state": 3})
    assert set(c.dropped) == {r.value for r in DropReason}
    assert c.as_dict()["published.state"] == 3
    assert c.dropped_total == 0


# ------------------------------------------------------------------ takeover rule (issue #14)

TOP = 2**64 - 1


def _stream(inbox: Inbox, agent: str, seqs: range | list[int]) -> list[bool]:
    return [_put(inbox, agent, s) for s in seqs]


def test_a_forged_top_sequence_number_costs_the_sender_two_samples_not_its_place() -> None:
    inbox = _inbox(Clock())
    assert all(_stream(inbox, "lead", range(1000, 1010)))
    assert _put(inbox, "lead", TOP, z=40.0)  # a forger under lead's name: above the mark
    assert inbox.latest("lead", Kind.STATE)[0].seq == TOP  # type: ignore[index]
    # the genuine stream goes on: two samples held back, the third takes over
    assert _stream(inbox, "lead", range(1010, 1014)) == [False, False, True, True]
    assert inbox.latest("lead", Kind.STATE)[0].seq == 1013  # type: ignore[index]
    c = inbox.counters({})
    assert (c.sequence_takeovers, c.sequence_resets) == (1, 0)
    assert _dropped(inbox) == {"out_of_order": 2}


def test_a_few_crafted_numbers_of_any_size_cost_the_sender_a_few_samples() -> None:
    inbox = _inbox(Clock())
    assert all(_stream(inbox, "lead", range(5000, 5020)))
    for forged in (TOP, 2**63, 5020 + 10**6, 5022, TOP - 1, 2**64 - 2):
        _put(inbox, "lead", forged)
    # two samples held back, then the sender's own stream takes over (20 Hz: 0.15 s)
    assert _stream(inbox, "lead", range(5020, 5030)) == [False, False] + [True] * 8
    assert inbox.latest("lead", Kind.STATE)[0].seq == 5029  # type: ignore[index]


def test_replays_of_a_senders_own_samples_stay_rejected_and_never_take_over() -> None:
    inbox = _inbox(Clock())
    assert all(_stream(inbox, "lead", range(1, 101)))  # 100 accepted: 1..36 forgotten
    before = inbox.counters({}).accepted["state"]
    assert not any(_stream(inbox, "lead", range(10, 40)))  # an old recording, replayed
    assert not any(_stream(inbox, "lead", range(80, 100)))  # a recent one
    assert not _put(inbox, "lead", 100)
    c = inbox.counters({})
    assert c.accepted["state"] == before and c.sequence_takeovers == 0
    assert _dropped(inbox) == {"out_of_order": 50, "duplicate": 1}
    assert inbox.latest("lead", Kind.STATE)[0].seq == 100  # type: ignore[index]


def test_a_reordered_sample_is_still_out_of_order() -> None:
    inbox = _inbox(Clock())
    assert _stream(inbox, "lead", [10, 12, 11, 13]) == [True, True, False, True]
    assert inbox.counters({}).sequence_takeovers == 0


def test_two_processes_under_one_name_do_not_take_turns() -> None:
    """A second process under lead's name (started later: higher numbers) at the same rate:
    the lower stream never out-numbers the higher one, so nothing flaps."""
    inbox = _inbox(Clock())
    got = []
    for i in range(50):
        got.append((_put(inbox, "lead", 10**6 + i), _put(inbox, "lead", 2 * 10**6 + i)))
    assert got[0] == (True, True) and all(g == (False, True) for g in got[1:])
    assert inbox.counters({}).sequence_takeovers == 0
