"""Zenoh security with real sessions on loopback: user/password authentication keeps an
unauthenticated peer out, and the per-agent ACL stops an authenticated agent from publishing
under another agent's key prefix."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from swarm_service.bus import (
    AgentBus,
    BusConfig,
    Role,
    State,
    UserPasswordAuth,
    agent_acl,
    encode,
)
from swarm_service.bus.session import to_zenoh_config

from .conftest import free_port, loopback  # type: ignore[import-not-found]

MEMBERS = ("lead", "f1", "f2")
PASSWORDS = {"lead": "pw-lead-7f3", "f1": "pw-f1-91a", "f2": "pw-f2-c02"}
TIMEOUT_S = 10.0


def _secrets(tmp_path: Path) -> dict[str, Path]:
    out = {}
    for user, pw in PASSWORDS.items():
        p = tmp_path / f"{user}.password"
        p.write_text(pw + "\n")
        os.chmod(p, 0o600)
        out[user] = p
    dictionary = tmp_path / "users.dict"
    dictionary.write_text("".join(f"{u}:{pw}\n" for u, pw in PASSWORDS.items()))
    os.chmod(dictionary, 0o600)
    out["dictionary"] = dictionary
    return out


def _state() -> State:
    return State(Role.FOLLOWER, (1.0, 0.0), 1, 1.0, 0.0)


@pytest.mark.slow
def test_unauthenticated_peer_cannot_exchange_data_with_authenticated_ones(
    tmp_path: Path,
) -> None:
    s = _secrets(tmp_path)
    hub_port = free_port()

    def cfg(user: str | None, hub: bool = False) -> BusConfig:
        auth = None if user is None else UserPasswordAuth(user, s[user], s["dictionary"])
        if hub:
            return BusConfig(listen=(loopback(hub_port),), auth=auth, lease_s=1.0)
        return BusConfig(listen=(loopback(free_port()),), connect=(loopback(hub_port),),
                         auth=auth, lease_s=1.0)  # fmt: skip

    with (
        AgentBus(cfg("f1", hub=True), swarm="alpha", agent_id="f1", members=MEMBERS) as f1,
        AgentBus(cfg("lead"), swarm="alpha", agent_id="lead", members=MEMBERS) as lead,
        AgentBus(cfg(None), swarm="alpha", agent_id="f2", members=MEMBERS) as f2,
    ):
        # Positive control: the authenticated pair meets and exchanges state.
        assert f1.wait_for(lambda: "lead" in f1.alive(), TIMEOUT_S)
        deadline = time.monotonic() + TIMEOUT_S
        while f1.latest("lead") is None and time.monotonic() < deadline:
            lead.publish_state(_state())
            f1.wait_for(lambda: f1.latest("lead") is not None, 0.05)
        assert f1.latest("lead") is not None
        # The unauthenticated peer publishes for a bounded window; nothing of it gets through,
        # in either direction.
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            f2.publish_state(_state())
            lead.publish_state(_state())
            f2.wait_for(lambda: bool(f2.alive()), 0.05)
        assert "f2" not in f1.alive() and "f2" not in lead.alive()
        assert f2.alive() == frozenset()
        assert f1.latest("f2") is None and f2.latest("lead") is None and f2.latest("f1") is None
        assert f1.counters().dropped_total == 0  # refused at the link, not as payloads


@pytest.mark.slow
def test_acl_stops_an_authenticated_agent_publishing_another_agents_state(
    tmp_path: Path,
) -> None:
    import zenoh

    s = _secrets(tmp_path)
    hub_port = free_port()
    hub = BusConfig(
        listen=(loopback(hub_port),),
        auth=UserPasswordAuth("f1", s["f1"], s["dictionary"]),
        access_control=agent_acl("alpha", MEMBERS, ["operator"]),
    )
    with AgentBus(hub, swarm="alpha", agent_id="f1", members=MEMBERS) as f1:
        # "lead" authenticates correctly, then forges a payload that is valid in every byte
        # for f2 (sender id f2 on f2's key): only the ACL can tell it apart.
        lead_cfg = BusConfig(listen=(), connect=(loopback(hub_port),),
                             auth=UserPasswordAuth("lead", s["lead"]))  # fmt: skip
        session = zenoh.open(to_zenoh_config(lead_cfg))
        try:
            own = session.declare_publisher("swarm/alpha/lead/state")
            forged = session.declare_publisher("swarm/alpha/f2/state")
            deadline = time.monotonic() + TIMEOUT_S
            seq = 1
            while f1.latest("lead") is None and time.monotonic() < deadline:
                forged.put(encode(_state(), sender="f2", seq=seq, sent_at_s=1.0))
                own.put(encode(_state(), sender="lead", seq=seq, sent_at_s=1.0))
                seq += 1
                f1.wait_for(lambda: f1.latest("lead") is not None, 0.05)
            assert f1.latest("lead") is not None  # positive control: its own key passes
            for _ in range(20):  # more forgeries after the link is known to carry data
                seq += 1
                forged.put(encode(_state(), sender="f2", seq=seq, sent_at_s=1.0))
                own.put(encode(_state(), sender="lead", seq=seq, sent_at_s=1.0))
            last = seq
            assert f1.wait_for(lambda: f1.latest("lead")[0].seq == last, TIMEOUT_S)  # type: ignore[index]
            assert f1.latest("f2") is None
            assert f1.counters().dropped_total == 0  # denied by zenoh, never reached us
        finally:
            session.close()
