"""Issue #14, item 1, over real zenoh sessions on loopback: a forger (its own zenoh session,
no ACL on the network) publishes states under the leader's name with seq = 2^64-1 and a few
other crafted numbers while the real leader keeps publishing.  The follower's bus must take
the real leader's samples again within one lease (here: within TAKEOVER_SAMPLES of them),
and a replayed genuine sample must still be rejected."""

from __future__ import annotations

import time
from collections.abc import Callable

from swarm_service.bus import AgentBus, BusConfig, Role, State, encode
from swarm_service.bus.bus import TAKEOVER_SAMPLES

SWARM = "alpha"
MEMBERS = ("lead", "f1")
TIMEOUT_S = 10.0
LEASE_S = 1.0  # peer_config's lease
STATE_HZ = 20.0  # the agent's state rate at the default period (0.05 s)


class Forger:
    """A plain zenoh session (the ``raw_session`` fixture) that publishes envelopes valid in
    every byte under another member's name."""

    def __init__(self, put: Callable[[str, bytes], None]) -> None:
        self._put = put

    def state(self, agent: str, seq: int, state: State) -> None:
        self._put(f"swarm/{SWARM}/{agent}/state",
                  encode(state, sender=agent, seq=seq, sent_at_s=time.time()))


def _seen(bus: AgentBus) -> int:
    c = bus.counters()
    return c.accepted["state"] + sum(c.dropped.values())


def _latest_seq(bus: AgentBus, sender: str) -> int | None:
    got = bus.latest(sender)
    return None if got is None else got[0].seq


def _publish_one(lead: AgentBus, f1: AgentBus, state: State) -> tuple[int, bool]:
    """Publish one state and wait until f1 has judged it; returns (seq, accepted)."""
    before = _seen(f1)
    seq = lead.publish_state(state)
    assert f1.wait_for(lambda: _seen(f1) > before, TIMEOUT_S), "sample never arrived"
    return seq, _latest_seq(f1, "lead") == seq


def test_forged_top_sequence_numbers_do_not_lock_the_real_leader_out(
    peer_config: Callable[..., BusConfig], raw_session: Callable[[str, bytes], None]
) -> None:
    true_state = State(Role.LEADER, (2.0, 0.0), 0, 2.0, 0.0)
    with (
        AgentBus(peer_config(hub=True), swarm=SWARM, agent_id="f1", members=MEMBERS) as f1,
        AgentBus(peer_config(), swarm=SWARM, agent_id="lead", members=MEMBERS) as lead,
    ):
        # the genuine stream flows
        deadline = time.monotonic() + TIMEOUT_S
        while _latest_seq(f1, "lead") is None:
            assert time.monotonic() < deadline, "f1 never received lead's state"
            lead.publish_state(true_state)
            f1.wait_for(lambda: _latest_seq(f1, "lead") is not None, 0.05)
        for _ in range(5):
            _, ok = _publish_one(lead, f1, true_state)
            assert ok
        genuine = f1.latest("lead")
        assert genuine is not None
        genuine_msg = genuine[0]
        high = genuine_msg.seq

        # the forger: the top number, then a few crafted ones (far ahead, between, just ahead)
        forger = Forger(raw_session)
        forged = [2**64 - 1, 2**63, high + 10**9, high + 2, 2**64 - 2]
        lie = State(Role.LEADER, (42.0, 0.0), 0, 2.0, 0.0)
        before = _seen(f1)
        for seq in forged:
            forger.state("lead", seq, lie)
        assert f1.wait_for(lambda: _seen(f1) >= before + len(forged), TIMEOUT_S)
        assert _latest_seq(f1, "lead") == 2**64 - 1  # it got in (what it says is the agent's)

        # the real leader goes on publishing: how many of its samples until one is taken?
        t0 = time.monotonic()
        held_back = 0
        for _ in range(int(10 * STATE_HZ * LEASE_S)):
            _, ok = _publish_one(lead, f1, true_state)
            if ok:
                break
            held_back += 1
        took_s = time.monotonic() - t0
        print(f"genuine leader samples held back after the forgery: {held_back} "
              f"({held_back / STATE_HZ:.2f} s of a {STATE_HZ:.0f} Hz stream; {took_s:.2f} s "
              "here, publishing one at a time and waiting for each)")
        assert _latest_seq(f1, "lead") != 2**64 - 1, "the real leader is locked out"
        assert held_back < TAKEOVER_SAMPLES <= STATE_HZ * LEASE_S
        assert f1.counters().sequence_takeovers == 1
        for _ in range(5):  # and it stays in
            _, ok = _publish_one(lead, f1, true_state)
            assert ok

        # a replayed genuine sample (bit-identical to one f1 accepted) is still rejected
        current = _latest_seq(f1, "lead")
        dropped = f1.counters().dropped["out_of_order"]
        raw_session("swarm/alpha/lead/state",
                    encode(genuine_msg.body, sender="lead", seq=genuine_msg.seq,
                           sent_at_s=genuine_msg.sent_at_s))
        assert f1.wait_for(lambda: f1.counters().dropped["out_of_order"] > dropped, TIMEOUT_S)
        assert _latest_seq(f1, "lead") == current
