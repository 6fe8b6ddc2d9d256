"""AgentBus and SwarmWatcher over real zenoh sessions on loopback (multicast off, explicit
tcp/127.0.0.1 endpoints on free ports).  Every wait is on an event with a timeout."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import textwrap
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from swarm_service.bus import (
    AgentBus,
    BusConfig,
    Command,
    CommandName,
    GainEvent,
    Role,
    State,
    SwarmWatcher,
    Telemetry,
    encode,
)
from swarm_service.bus.codec import MAGIC, Kind

SWARM = "alpha"
MEMBERS = ("lead", "f1", "f2")
TIMEOUT_S = 10.0
_HEADER = struct.Struct("<4sBBBBQdI")


def _bus(cfg: BusConfig, agent: str, clock: Callable[[], float] | None = None) -> AgentBus:
    if clock is None:
        return AgentBus(cfg, swarm=SWARM, agent_id=agent, members=MEMBERS)
    return AgentBus(cfg, swarm=SWARM, agent_id=agent, members=MEMBERS, clock=clock)


def _state(z0: float, role: Role = Role.LEADER) -> State:
    return State(role, (z0, 0.1), 0 if role is Role.LEADER else 1, z0, 0.1)


def _publish_until_seen(pub: AgentBus, sub: AgentBus, state: State) -> int:
    """Publish ``state`` until ``sub`` holds a sample of it (the first ones may precede
    discovery); returns the sequence number ``sub`` holds."""
    seen = threading.Event()
    for _ in range(200):
        seq = pub.publish_state(state)
        if sub.wait_for(lambda s=seq: _latest_seq(sub, pub.agent_id) == s, 0.05):
            seen.set()
            break
    assert seen.is_set(), f"{sub.agent_id} never received {pub.agent_id}'s state"
    return seq


def _latest_seq(bus: AgentBus, sender: str) -> int | None:
    entry = bus.latest(sender)
    return None if entry is None else entry[0].seq


def test_state_round_trip_keeps_the_latest_value_per_sender(peer_config, clock) -> None:
    with _bus(peer_config(hub=True), "f1", clock) as f1, _bus(peer_config(), "lead") as lead:
        _publish_until_seen(lead, f1, _state(0.0))
        seqs = [lead.publish_state(_state(float(i))) for i in range(1, 6)]
        assert seqs == sorted(seqs) and len(set(seqs)) == 5
        assert f1.wait_for(lambda: _latest_seq(f1, "lead") == seqs[-1], TIMEOUT_S)
        clock.advance(0.3)
        entry = f1.latest("lead")
        assert entry is not None
        msg, age_s = entry
        assert msg.sender == "lead" and msg.body.zeta == (5.0, 0.1)
        assert msg.body.role is Role.LEADER
        assert math.isclose(age_s, 0.3)
        assert f1.latest("f2") is None  # never heard of: no entry, no crash
        assert lead.latest("f1") is None  # f1 published nothing
        c = f1.counters()
        assert c.dropped_total == 0
        assert lead.counters().published["state"] >= c.accepted["state"] >= 6


def _raw_state(sender: bytes, seq: int, *, version: int = 1, floats: tuple[float, ...] = (),
               q: int = 2) -> bytes:  # fmt: skip
    vals = floats or (1.0, 0.0) + (0.5,) * q
    body = struct.pack(f"<BBHdd{q}d", 1, q, 1, *vals)
    head = _HEADER.pack(MAGIC, version, Kind.STATE, len(sender), 0, seq, 1.0, len(body))
    return head + sender + body


def test_hostile_payloads_are_dropped_and_counted_by_reason(peer_config, raw_session) -> None:
    f2_key, tel = "swarm/alpha/f2/state", encode(Telemetry({"a": 1}), sender="f2", seq=1,
                                                 sent_at_s=1.0)  # fmt: skip
    hostile = [
        (f2_key, b"", "malformed"),
        (f2_key, b"garbage" * 10, "malformed"),
        (f2_key, _raw_state(b"f2", 5)[:-3], "malformed"),
        (f2_key, _raw_state(b"f2", 5, version=9), "bad_version"),
        (f2_key, tel, "wrong_kind"),
        (f2_key, _raw_state(b"f2", 5, floats=(math.nan, 0.0, 1.0, 1.0)), "non_finite"),
        (f2_key, _raw_state(b"f2", 5, floats=(1.0, 0.0, math.inf, 1.0)), "non_finite"),
        (f2_key, _raw_state(b"f2", 5, q=200), "too_large"),
        (f2_key, b"\x00" * 70_000, "too_large"),
        (f2_key, _raw_state(b"mallory", 5), "unknown_sender"),
        ("swarm/alpha/mallory/state", _raw_state(b"mallory", 5), "unknown_sender"),
        (f2_key, _raw_state(b"lead", 5), "sender_mismatch"),
        ("swarm/alpha/f1/state", _raw_state(b"f1", 5), "own_id"),
    ]
    expected: dict[str, int] = {}
    for _, _, reason in hostile:
        expected[reason] = expected.get(reason, 0) + 1
    with _bus(peer_config(hub=True), "f1") as f1:
        for key, payload, _ in hostile:
            raw_session(key, payload)
        f1.wait_for(lambda: f1.counters().dropped_total >= len(hostile), TIMEOUT_S)
        dropped = {k: v for k, v in f1.counters().dropped.items() if v}
        assert dropped == expected
        assert f1.latest("f2") is None and f1.counters().accepted["state"] == 0


def test_replayed_and_out_of_order_sequence_numbers_are_dropped(peer_config, raw_session) -> None:
    with _bus(peer_config(hub=True), "f1") as f1:
        key = "swarm/alpha/f2/state"
        for seq in (100, 100, 99, 101, 50, 102):
            raw_session(key, _raw_state(b"f2", seq))
        assert f1.wait_for(lambda: f1.counters().accepted["state"] == 3, TIMEOUT_S)
        assert f1.wait_for(lambda: f1.counters().dropped_total == 3, TIMEOUT_S)
        c = f1.counters()
        assert (c.dropped["duplicate"], c.dropped["out_of_order"]) == (1, 2)
        assert _latest_seq(f1, "f2") == 102


def test_liveliness_shows_join_and_leave_when_a_session_closes(peer_config) -> None:
    with _bus(peer_config(hub=True), "f1") as f1:
        with _bus(peer_config(), "lead"), _bus(peer_config(), "f2") as f2:
            assert f1.wait_for(lambda: f1.alive() == {"lead", "f2"}, TIMEOUT_S)
            assert f2.wait_for(lambda: f2.alive() == {"lead", "f1"}, TIMEOUT_S)
        assert f1.wait_for(lambda: f1.alive() == frozenset(), TIMEOUT_S)
        events = [(e.agent, e.joined) for e in f1.take_membership_events()]
        assert sorted(events) == [("f2", False), ("f2", True), ("lead", False), ("lead", True)]
        assert events.index(("lead", True)) < events.index(("lead", False))
        c = f1.counters()
        assert (c.joins, c.leaves) == (2, 2)


def test_restarted_sender_with_lower_sequence_is_accepted_after_it_redeclares(
    peer_config,
) -> None:
    lead_cfg = peer_config()
    with _bus(peer_config(hub=True), "f1") as f1:
        with _bus(lead_cfg, "lead") as lead:
            first = _publish_until_seen(lead, f1, _state(1.0))
        assert f1.wait_for(lambda: "lead" not in f1.alive(), TIMEOUT_S)
        # The restarted process's wall clock went back an hour: its sequence starts lower.
        restarted = AgentBus(peer_config(), swarm=SWARM, agent_id="lead", members=MEMBERS,
                             wall_clock=lambda: 1_700_000_000.0)  # fmt: skip
        with restarted:
            second = _publish_until_seen(restarted, f1, _state(2.0))
        assert second < first
        assert f1.counters().sequence_resets == 1


def test_commands_reach_their_target_and_the_watcher_sees_everything(peer_config) -> None:
    with (
        _bus(peer_config(hub=True), "f1") as f1,
        _bus(peer_config(), "lead") as lead,
        SwarmWatcher(peer_config(), swarm=SWARM, members=MEMBERS) as watcher,
    ):
        assert watcher.wait_for(lambda: watcher.alive() == {"f1", "lead"}, TIMEOUT_S)
        assert watcher.send_command("f1", Command(CommandName.LAND, {"why": "test"}), TIMEOUT_S)
        assert f1.wait_for(lambda: f1.counters().accepted["cmd"] == 1, TIMEOUT_S)
        (cmd,) = f1.take_commands()
        assert (cmd.sender, cmd.body.name, dict(cmd.body.args)) == (
            "operator", CommandName.LAND, {"why": "test"},
        )  # fmt: skip
        assert lead.take_commands() == []

        event = GainEvent(True, "accepted", (1.0, 2.0, 3.0, 4.0), (1.1, 2.1, 3.1, 4.1),
                          tuple(range(10)), (1.0, 2.0, 3.0, 4.0), 0.002)  # fmt: skip
        # Telemetry first until the watcher has matched, then one gain event.
        for _ in range(200):
            lead.publish_telemetry({"altitude_m": 2.0, "misses": 0})
            if watcher.wait_for(lambda: watcher.latest_telemetry("lead") is not None, 0.05):
                break
        lead.publish_gain_event(event)
        assert watcher.wait_for(lambda: watcher.counters().accepted["gain"] == 1, TIMEOUT_S)
        drained = watcher.drain()
        gains = [m for m in drained if m.kind is Kind.GAIN]
        assert [m.body for m in gains] == [event]
        assert all(m.sender == "lead" for m in drained)
        _publish_until_seen(lead, f1, _state(3.0))
        assert watcher.wait_for(lambda: watcher.latest_state("lead") is not None, TIMEOUT_S)
        tel = watcher.latest_telemetry("lead")
        assert tel is not None and tel[0].body.fields["altitude_m"] == 2.0


def test_closing_a_bus_leaves_no_thread_that_keeps_the_process_alive(hub_port: int) -> None:
    script = textwrap.dedent(f"""
        from swarm_service.bus import AgentBus, BusConfig, parse_endpoint, Role, State
        cfg = BusConfig(listen=(parse_endpoint("tcp/127.0.0.1:{hub_port}"),))
        with AgentBus(cfg, swarm="alpha", agent_id="f1", members=["f1", "lead"]) as bus:
            bus.publish_state(State(Role.FOLLOWER, (1.0, 0.0), None, 1.0, 0.0))
            bus.publish_telemetry({{"x": 1}})
        print("closed")
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=15, cwd=Path(__file__).resolve().parents[2])  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "closed"


def test_publishing_on_a_closed_bus_raises_a_typed_error(peer_config) -> None:
    from swarm_service.bus import BusError

    bus = _bus(peer_config(hub=True), "f1")
    with pytest.raises(BusError):
        bus.publish_state(_state(1.0))
    with bus:
        bus.publish_state(_state(1.0))
    with pytest.raises(BusError):
        bus.publish_state(_state(1.0))
