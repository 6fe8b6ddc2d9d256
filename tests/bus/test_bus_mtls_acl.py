"""Issue #14, item 3, with real zenoh on loopback: the shipped mTLS router config
(``deploy/zenoh/router-mtls.json5``, its paths pointed at certificates this test makes) runs
as a router; agents and the operator are its mTLS clients, each with a certificate whose
common name is its id.  A member's certificate (f2's) may publish under its own keys only: not
the leader's state, not a command "from the operator".  The same ACL in the agent's own
``BusConfig`` (peer mode, ``[zenoh] acl = true``, ``tls_mtls = true``) holds in a peer
mesh."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

from swarm_service.bus import (
    AgentBus,
    BusConfig,
    Command,
    CommandName,
    Mode,
    Role,
    State,
    SwarmWatcher,
    TlsConfig,
    agent_acl,
    encode,
    parse_endpoint,
)
from swarm_service.bus.router import RouterNode, load_router_config
from swarm_service.bus.session import to_zenoh_config

from .conftest import free_port  # type: ignore[import-not-found]

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None,
    reason="makes its throwaway CA and certificates with the openssl CLI, which is missing; the "
           "ACL builder's cert_common_names output is still checked by test_deploy_configs.py")
DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
MEMBERS = ("leader", "f1", "f2")
TIMEOUT_S = 10.0


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A throwaway CA and one certificate per node, CN = its name (as deploy/README.md)."""
    d = tmp_path_factory.mktemp("pki")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out",
             "ca.pem", "-days", "1", "-subj", "/CN=swarm-test-ca", cwd=d)
    for name in ("ground", *MEMBERS, "operator"):
        (d / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out",
                 f"{name}.csr", "-subj", f"/CN={name}", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.pem", "-days", "1", "-extfile",
                 f"{name}.ext", cwd=d)
    return d


def _tls(pki: Path, name: str) -> TlsConfig:
    return TlsConfig(pki / "ca.pem", pki / f"{name}.pem", pki / f"{name}.key", mtls=True)


def _forge_and_check(f1: AgentBus, leader: AgentBus, f2_cfg: BusConfig,
                     op: SwarmWatcher | None) -> None:
    """Positive controls first (the leader's own state, the operator's command reach f1),
    then f2 -- a member with a valid certificate -- forges the leader's state and a land
    command as the operator, and publishes its own state last: f1 gets only the latter."""
    import zenoh

    true = State(Role.LEADER, (2.0, 0.0), 0, 2.0, 0.0)
    deadline = time.monotonic() + TIMEOUT_S
    while f1.latest("leader") is None:
        assert time.monotonic() < deadline, "the leader's own state never reached f1"
        leader.publish_state(true)
        f1.wait_for(lambda: f1.latest("leader") is not None, 0.05)
    if op is not None:
        assert op.send_command("f1", Command(CommandName.LAND, {"why": "control"}), TIMEOUT_S)
        assert f1.wait_for(lambda: f1.counters().accepted["cmd"] == 1, TIMEOUT_S)
        assert [c.sender for c in f1.take_commands()] == ["operator"]

    f2 = zenoh.open(to_zenoh_config(f2_cfg))
    try:
        forged_state = f2.declare_publisher("swarm/demo/leader/state")
        forged_cmd = f2.declare_publisher("swarm/demo/f1/cmd")
        own = f2.declare_publisher("swarm/demo/f2/state")
        seq = 2**64 - 100
        deadline = time.monotonic() + TIMEOUT_S
        while f1.latest("f2") is None:  # until f2's link to f1 demonstrably carries data
            assert time.monotonic() < deadline, "f2's own state never reached f1"
            seq += 1
            forged_state.put(encode(State(Role.LEADER, (50.0, 0.0), 0, 50.0, 0.0),
                                    sender="leader", seq=seq, sent_at_s=time.time()))
            forged_cmd.put(encode(Command(CommandName.LAND, {"why": "forged"}),
                                  sender="operator", seq=seq, sent_at_s=time.time()))
            own.put(encode(State(Role.FOLLOWER, (2.0, 0.0), 1, 3.0, 0.0), sender="f2",
                           seq=seq, sent_at_s=time.time()))
            f1.wait_for(lambda: f1.latest("f2") is not None, 0.05)
        last = seq
        for _ in range(10):  # more forgeries once the link is known to carry data
            seq += 1
            forged_state.put(encode(State(Role.LEADER, (50.0, 0.0), 0, 50.0, 0.0),
                                    sender="leader", seq=seq, sent_at_s=time.time()))
            forged_cmd.put(encode(Command(CommandName.LAND), sender="operator", seq=seq,
                                  sent_at_s=time.time()))
        seq += 1
        own.put(encode(State(Role.FOLLOWER, (2.0, 0.0), 1, 3.0, 0.0), sender="f2", seq=seq,
                       sent_at_s=time.time()))
        assert f1.wait_for(lambda: f1.latest("f2")[0].seq == seq, TIMEOUT_S)  # type: ignore[index]
        got = f1.latest("leader")
        assert got is not None and got[0].body.altitude_m == 2.0, "a forged leader state got in"
        assert f1.take_commands() == [], "a command forged as the operator got in"
        assert f1.counters().dropped_total == 0  # denied by zenoh, never reached the bus
        assert last < seq
    finally:
        f2.close()


def test_the_shipped_mtls_router_config_stops_a_member_forging_the_leader_or_the_operator(
    pki: Path, tmp_path: Path
) -> None:
    text = (DEPLOY / "zenoh" / "router-mtls.json5").read_text()
    router_file = tmp_path / "router-mtls.json5"
    router_file.write_text(text.replace("/etc/swarm/pki", str(pki)))
    port = free_port()
    ep = parse_endpoint(f"tls/127.0.0.1:{port}")

    def client(name: str) -> BusConfig:
        return BusConfig(mode=Mode.CLIENT, connect=(ep,), tls=_tls(pki, name))

    with (
        RouterNode(load_router_config(router_file, [ep]), swarm="demo"),
        AgentBus(client("f1"), swarm="demo", agent_id="f1", members=MEMBERS) as f1,
        AgentBus(client("leader"), swarm="demo", agent_id="leader", members=MEMBERS) as leader,
        SwarmWatcher(client("operator"), swarm="demo", members=MEMBERS) as op,
    ):
        _forge_and_check(f1, leader, client("f2"), op)


def test_the_agents_cert_acl_holds_in_a_peer_mesh(pki: Path) -> None:
    """f1 loads the ACL (as ``[zenoh] acl = true`` with ``tls_mtls``) and only connects out:
    its links are judged by the listeners' certificates."""
    acl = agent_acl("demo", MEMBERS, ["operator"], usernames=False, cert_common_names=True)
    pl, p2 = free_port(), free_port()
    lead_ep, f2_ep = parse_endpoint(f"tls/127.0.0.1:{pl}"), parse_endpoint(f"tls/127.0.0.1:{p2}")
    f1_cfg = BusConfig(listen=(), connect=(lead_ep, f2_ep), tls=_tls(pki, "f1"),
                       access_control=acl, gossip_scouting=False)
    lead_cfg = BusConfig(listen=(lead_ep,), tls=_tls(pki, "leader"), gossip_scouting=False)
    f2_cfg = BusConfig(listen=(f2_ep,), tls=_tls(pki, "f2"), gossip_scouting=False)
    with (
        AgentBus(lead_cfg, swarm="demo", agent_id="leader", members=MEMBERS) as leader,
        AgentBus(f1_cfg, swarm="demo", agent_id="f1", members=MEMBERS) as f1,
    ):
        _forge_and_check(f1, leader, f2_cfg, None)
