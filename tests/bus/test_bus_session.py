"""Session config: endpoint parsing, BusConfig validation and the zenoh config it produces."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from swarm_service.bus.keys import InvalidNameError, SwarmKeys, validate_name
from swarm_service.bus.session import (
    BusConfig,
    Endpoint,
    Mode,
    Protocol,
    TlsConfig,
    UserPasswordAuth,
    agent_acl,
    config_entries,
    parse_endpoint,
    to_zenoh_config,
)
from swarm_service.errors import ConfigError


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("tcp/127.0.0.1:7447", Endpoint(Protocol.TCP, "127.0.0.1", 7447)),
        ("tls/router.example.org:7447", Endpoint(Protocol.TLS, "router.example.org", 7447)),
        ("udp/[::1]:7448", Endpoint(Protocol.UDP, "::1", 7448)),
        ("quic/localhost:0", Endpoint(Protocol.QUIC, "localhost", 0)),
    ],
)
def test_endpoints_parse_and_print_back(text: str, expected: Endpoint) -> None:
    ep = parse_endpoint(text)
    assert ep == expected
    assert str(ep) == text


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("127.0.0.1:7447", "expected <protocol>/<host>:<port>"),
        ("ws/127.0.0.1:7447", "protocol 'ws'"),
        ("tcp/127.0.0.1", "expected <host>:<port>"),
        ("tcp/127.0.0.1:99999", "port '99999'"),
        ("tcp/127.0.0.1:-1", "port '-1'"),
        ("tcp/[::1:7447", "IPv6"),
        ("tcp/[nope]:7447", "not an IPv6 address"),
        ("tcp/bad_host!:7447", "not a valid host"),
        ("tcp/127.0.0.1:7447?iface=lo", "unexpected"),
    ],
)
def test_bad_endpoints_are_refused_with_a_clear_error(text: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=None) as ei:
        parse_endpoint(text)
    assert fragment in str(ei.value)
    assert text in str(ei.value)


def test_default_peer_config_is_loopback_with_multicast_off() -> None:
    entries = config_entries(BusConfig(connect=(parse_endpoint("tcp/127.0.0.1:7447"),)))
    assert entries == {
        "mode": "peer",
        "connect/endpoints": ["tcp/127.0.0.1:7447"],
        "listen/endpoints": ["tcp/127.0.0.1:0"],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": True,
    }


def test_lease_and_keep_alive_map_to_zenoh_link_settings() -> None:
    entries = config_entries(BusConfig(lease_s=1.0, keep_alive_per_lease=4, listen=()))
    assert entries["transport/link/tx/lease"] == 1000
    assert entries["transport/link/tx/keep_alive"] == 4
    assert entries["listen/endpoints"] == []


def test_zenoh_accepts_every_key_we_produce(tmp_path: Path) -> None:
    ca, cert, key, pw, dic = (tmp_path / n for n in ("ca.pem", "c.pem", "k.pem", "pw", "dict"))
    for p in (ca, cert, key):
        p.write_text("-----BEGIN CERTIFICATE-----\n")
    pw.write_text("secret\n")
    dic.write_text("f1:secret\n")
    os.chmod(pw, 0o600)
    os.chmod(dic, 0o600)
    cfg = BusConfig(
        mode=Mode.ROUTER,
        listen=(parse_endpoint("tls/127.0.0.1:7447"),),
        lease_s=2.5,
        keep_alive_per_lease=5,
        tls=TlsConfig(ca, cert, key, mtls=True),
        auth=UserPasswordAuth("f1", pw, dic),
        access_control=agent_acl("alpha", ["lead", "f1"], ["operator"]),
    )
    entries = config_entries(cfg)
    assert entries["transport/auth/usrpwd/password"] == "secret"
    assert entries["transport/link/tls/enable_mtls"] is True
    assert entries["transport/link/tls/connect_certificate"] == str(cert.resolve())
    text = str(to_zenoh_config(cfg))  # zenoh raises on an unknown path or a mistyped value
    assert '"enable_mtls":true' in text and '"lease":2500' in text


def test_password_file_must_be_private_and_one_line(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("secret\n")
    os.chmod(pw, 0o644)
    cfg = BusConfig(auth=UserPasswordAuth("f1", pw))
    with pytest.raises(ConfigError, match="chmod 600"):
        config_entries(cfg)
    os.chmod(pw, 0o600)
    pw.write_text("two\nlines\n")
    with pytest.raises(ConfigError, match="exactly one"):
        config_entries(cfg)
    with pytest.raises(ConfigError, match="No such file"):
        config_entries(BusConfig(auth=UserPasswordAuth("f1", tmp_path / "missing")))


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"mode": Mode.CLIENT}, "client needs at least one connect"),
        ({"mode": Mode.ROUTER, "listen": ()}, "router needs at least one listen"),
        ({"connect": (parse_endpoint("tcp/127.0.0.1:0"),)}, "port 0"),
        ({"lease_s": 0.0}, "lease_s"),
        ({"keep_alive_per_lease": 0}, "keep_alive_per_lease"),
        ({"listen": (parse_endpoint("tls/127.0.0.1:7447"),)}, "no [tls] settings"),
        ({"tls": TlsConfig(Path("ca"), mtls=True)}, "mtls needs certificate_path"),
        ({"multicast_scouting": True, "access_control": {"enabled": True}}, "bypass the ACL"),
        ({"connect": ("tcp/127.0.0.1:7447",)}, "tuple of Endpoint"),
        ({"listen": [parse_endpoint("tcp/127.0.0.1:7447")]}, "bus listen must be a tuple"),
        ({"mode": "peer"}, "bus mode must be one of"),
        ({"lease_s": 4000.0}, "lease_s must be in [0.1, 3600] s, got 4000.0"),
        ({"reconnect_max_s": 0.0}, "reconnect_max_s must be in [0.1, 600] s"),
        ({"keep_alive_per_lease": 101}, "keep_alive_per_lease must be in [1, 100], got 101"),
        ({"connect": (parse_endpoint("quic/127.0.0.1:7447"),)}, "no [tls] settings"),
        ({"tls": TlsConfig(Path("ca"), certificate_path=Path("c"))}, "go together"),
        ({"listen": (parse_endpoint("tls/127.0.0.1:7447"),), "tls": TlsConfig(Path("ca"))},
         "listening on tls/quic needs certificate_path"),
        ({"auth": UserPasswordAuth("", Path("pw"))}, "auth user is empty"),
        ({"access_control": [("enabled", True)]}, "must be a mapping"),
        # the first bad field is named: mode before endpoints before timing before TLS
        ({"mode": Mode.CLIENT, "lease_s": 0.0}, "client needs at least one connect"),
        ({"lease_s": 0.0, "reconnect_max_s": 0.0}, "lease_s"),
    ],
)
def test_bad_bus_configs_name_the_problem(kwargs: dict[str, object], fragment: str) -> None:
    with pytest.raises(ConfigError) as ei:
        BusConfig(**kwargs)  # type: ignore[arg-type]
    assert fragment in str(ei.value)


@pytest.mark.parametrize("name", ["", "a/b", "*", "**", "$*", "a#b", "a?b", "x" * 33, "-x", "é"])
def test_unsafe_names_are_refused(name: str) -> None:
    with pytest.raises(InvalidNameError):
        validate_name("agent", name)
    with pytest.raises(InvalidNameError):
        SwarmKeys(name)


def test_keys_and_wildcards_have_the_documented_shape() -> None:
    k = SwarmKeys("alpha")
    assert k.key("f1", "state") == "swarm/alpha/f1/state"
    assert k.alive("f1") == "swarm/alpha/f1/alive"
    assert k.all_of("state") == "swarm/alpha/*/state"
    assert k.all_alive() == "swarm/alpha/*/alive"
    assert k.parse("swarm/alpha/f1/gain") == ("f1", "gain")
    assert k.parse("swarm/beta/f1/gain") is None
    assert k.parse("swarm/alpha/f*/gain") is None


def test_importing_the_package_does_not_import_zenoh() -> None:
    import subprocess
    import sys

    code = (
        "import sys, swarm_service, swarm_service.control, swarm_service.bus; "
        "assert 'zenoh' not in sys.modules, 'zenoh imported'"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_the_acl_names_agents_by_user_by_certificate_or_by_both_and_zenoh_takes_each() -> None:
    for users, certs, ident in ((True, False, "user"), (False, True, "cert"),
                                (True, True, "id")):
        acl = agent_acl("alpha", ["lead", "f1"], ["operator"], usernames=users,
                        cert_common_names=certs)
        f1 = next(s for s in acl["subjects"] if s["id"] == f"{ident}-f1")
        assert f1.get("usernames") == (["f1"] if users else None)
        assert f1.get("cert_common_names") == (["f1"] if certs else None)
        assert [p["id"] for p in acl["policies"] if p["subjects"] == [f1["id"]]] == ["policy-f1"]
        str(to_zenoh_config(BusConfig(access_control=acl)))  # zenoh parses it
    with pytest.raises(ConfigError, match="identity"):
        agent_acl("alpha", ["lead"], usernames=False, cert_common_names=False)
