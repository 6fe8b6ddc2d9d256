"""Clock offsets between hosts (issue #8 item 4): a state's age is measured on the receiver's
monotonic clock from the moment it arrived, never from the sender's wall-clock timestamp, so
a sender whose clock is 30 s ahead or behind is neither always stale nor never stale; and
its sequence numbers (started at its wall clock) still order and restart correctly."""

from __future__ import annotations

import time

import pytest

from swarm_service.bus import AgentBus, Kind, Role, State, SwarmKeys, encode
from swarm_service.bus.bus import Inbox

from .conftest import FakeClock  # type: ignore[import-not-found]

STALE_S = 0.5  # [timing].neighbour_stale_s default
KEYS = SwarmKeys("alpha")


def _state(alt: float = 1.0) -> State:
    return State(Role.LEADER, (alt, 0.0), 0, alt, 0.0)


def _inbox(clock: FakeClock) -> Inbox:
    return Inbox(KEYS, self_id="f1", members=frozenset({"lead", "f1"}),
                 operators=frozenset(), clock=clock)  # fmt: skip


@pytest.mark.parametrize("offset_s", [-30.0, +30.0])
def test_staleness_follows_the_receive_clock_whatever_the_senders_clock(offset_s: float) -> None:
    clock = FakeClock()
    inbox = _inbox(clock)
    sender_wall = time.time() + offset_s
    seq = int(sender_wall * 1e6)  # as a publisher numbers its samples
    key = KEYS.key("lead", "state")
    assert inbox.on_sample(key, encode(_state(), sender="lead", seq=seq, sent_at_s=sender_wall))
    got = inbox.latest("lead", Kind.STATE)
    assert got is not None and got[1] == 0.0  # fresh on arrival, not 30 s old or -30 s young
    clock.advance(0.4)
    assert inbox.latest("lead", Kind.STATE)[1] == pytest.approx(0.4)  # type: ignore[index]
    clock.advance(0.2)
    assert inbox.latest("lead", Kind.STATE)[1] > STALE_S  # type: ignore[index]
    # the next sample is fresh again, though its timestamp says it is 30 s off
    assert inbox.on_sample(key, encode(_state(1.1), sender="lead", seq=seq + 1,
                                       sent_at_s=sender_wall + 0.6))  # fmt: skip
    assert inbox.latest("lead", Kind.STATE)[1] == 0.0  # type: ignore[index]


def test_a_sender_restarting_with_its_clock_30_s_behind_is_accepted_after_its_token() -> None:
    clock = FakeClock()
    inbox = _inbox(clock)
    key = KEYS.key("lead", "state")
    wall = time.time() + 30.0  # clock ahead, then corrected by NTP while the process restarts
    seq = int(wall * 1e6)
    assert inbox.on_sample(key, encode(_state(), sender="lead", seq=seq, sent_at_s=wall))
    restarted = seq - 30_000_000  # the new process numbers from the corrected clock: lower
    stale = encode(_state(), sender="lead", seq=restarted, sent_at_s=wall - 30.0)
    assert inbox.on_sample(key, stale) is None  # without a new token it is a replay
    inbox.on_liveliness(KEYS.alive("lead"), alive=False)
    inbox.on_liveliness(KEYS.alive("lead"), alive=True)
    assert inbox.on_sample(key, encode(_state(2.0), sender="lead", seq=restarted + 1,
                                       sent_at_s=wall - 30.0))  # fmt: skip
    assert inbox.latest("lead", Kind.STATE)[0].body.altitude_m == 2.0  # type: ignore[index]


@pytest.mark.parametrize("offset_s", [-30.0, +30.0])
def test_real_sessions_see_fresh_states_from_a_sender_with_an_offset_clock(
    offset_s: float, peer_config, clock: FakeClock
) -> None:  # type: ignore[no-untyped-def]
    with (
        AgentBus(peer_config(hub=True), swarm="alpha", agent_id="f1", members=["lead", "f1"],
                 clock=clock) as f1,
        AgentBus(peer_config(), swarm="alpha", agent_id="lead", members=["lead", "f1"],
                 wall_clock=lambda: time.time() + offset_s) as lead,
    ):  # fmt: skip
        deadline = time.monotonic() + 10.0
        while f1.latest("lead") is None and time.monotonic() < deadline:
            lead.publish_state(_state())
            f1.wait_for(lambda: f1.latest("lead") is not None, 0.05)
        msg, age = f1.latest("lead")  # type: ignore[misc]
        assert abs(msg.sent_at_s - time.time() - offset_s) < 5.0  # the offset is really there
        assert age == 0.0  # receiver's clock has not moved since arrival
        clock.advance(STALE_S + 0.1)
        assert f1.latest("lead")[1] > STALE_S  # type: ignore[index]
