"""deploy/: the zenoh json5 files load in zenoh and carry the ACL our code builds; the
[zenoh] config keys for TLS, mTLS, user/password and ACL reach the agent's BusConfig; bad
combinations are config errors that name the keys; the systemd units verify."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from swarm_service import config
from swarm_service.bus import Mode, agent_acl, parse_endpoint
from swarm_service.bus.router import load_router_config, parse_alive_key, router_config_entries
from swarm_service.bus.settings import OPERATOR, bus_config_for
from swarm_service.errors import ConfigError

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
ZENOH_FILES = sorted((DEPLOY / "zenoh").glob("*.json5"))


def _toml(zenoh: str, agents: str = "") -> dict:
    import tomllib

    text = f"""version = 1
[swarm]
name = "demo"
[zenoh]
{zenoh}
[[agents]]
id = "leader"
role = "leader"
mavlink = "tcp:127.0.0.1:5760"
sysid = 1
[[agents]]
id = "f1"
role = "follower"
mavlink = "tcp:127.0.0.1:5770"
sysid = 2
neighbours = ["leader"]
{agents}"""
    return tomllib.loads(text)


def test_every_deploy_zenoh_file_loads_in_zenoh_with_multicast_off_and_its_mode() -> None:
    import zenoh

    assert len(ZENOH_FILES) == 9
    for f in ZENOH_FILES:
        zc = zenoh.Config.from_file(str(f))
        mode = json.loads(zc.get_json("mode"))
        assert f.name.startswith(mode), f.name
        assert json.loads(zc.get_json("scouting/multicast/enabled")) is False, f.name
        assert json.loads(zc.get_json("transport/link/tx/lease")) == 1000, f.name
        if "mtls" in f.name:
            assert json.loads(zc.get_json("transport/link/tls/enable_mtls")) is True
        if "usrpwd" in f.name:
            auth = json.loads(zc.get_json("transport/auth/usrpwd"))
            assert auth["user"] or auth["dictionary_file"], f.name


ACL_FILES = {  # file -> (usernames, cert_common_names): how its ACL names the agents
    "router-usrpwd-acl.json5": (True, False),
    "peer-usrpwd-acl.json5": (True, False),
    "router-mtls.json5": (False, True),
    "peer-mtls.json5": (False, True),
}


def test_every_router_and_peer_config_with_authentication_carries_an_acl() -> None:
    import zenoh

    for f in ZENOH_FILES:
        acl = json.loads(zenoh.Config.from_file(str(f)).get_json("access_control"))
        authenticated = "usrpwd" in f.name or "mtls" in f.name
        if authenticated and not f.name.startswith("client"):  # clients: the router enforces
            assert acl["enabled"] is True and acl["default_permission"] == "deny", f.name
            assert f.name in ACL_FILES
        else:
            assert acl["enabled"] is False, f.name


def test_acl_in_the_deploy_files_is_the_one_agent_acl_builds_for_the_example_swarm() -> None:
    """Byte for byte: the files' blocks are regenerated from the builder
    (``swarm router --print-acl deploy/swarm.toml [--acl-subjects cert] --json5``)."""
    import zenoh

    from swarm_service.ops.router import acl_call, acl_json5

    cfg = config.load(DEPLOY / "swarm.toml")
    ids, ops = [a.id for a in cfg.agents], list(cfg.zenoh.acl_operators)
    for name, (users, certs) in ACL_FILES.items():
        f = DEPLOY / "zenoh" / name
        want = agent_acl(cfg.name, ids, ops, usernames=users, cert_common_names=certs)
        ours = zenoh.Config()  # through zenoh too, so both sides get its defaults filled in
        ours.insert_json5("access_control", json.dumps(want))
        got = json.loads(zenoh.Config.from_file(str(f)).get_json("access_control"))
        assert got == json.loads(ours.get_json("access_control")), name
        assert acl_json5(want, acl_call(cfg.name, ids, ops, users, certs)) in f.read_text(), name
        kinds = {k for s in got["subjects"] for k, v in s.items() if k != "id" and v}
        assert kinds == ({"usernames"} if users else {"cert_common_names"}), name


def test_the_fleet_config_is_a_client_of_the_ground_router_with_per_agent_passwords() -> None:
    cfg = config.load(DEPLOY / "swarm-fleet.toml")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ("tcp/192.168.50.1:7447",)
    assert not cfg.zenoh.multicast_scouting and cfg.zenoh.lease_s == 1.0
    assert cfg.zenoh.path(cfg.zenoh.user_password_file, "f1") == "/etc/swarm/zenoh/f1.password"
    assert [a.id for a in cfg.agents] == ["leader", "f1", "f2"]  # the ACL files' ids


def test_router_config_forces_router_mode_and_replaces_listen_endpoints() -> None:
    zc = load_router_config(DEPLOY / "zenoh" / "router.json5",
                            [parse_endpoint("tcp/127.0.0.1:17447")], 2.0)  # fmt: skip
    assert json.loads(zc.get_json("mode")) == "router"
    assert json.loads(zc.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17447"]
    assert json.loads(zc.get_json("transport/link/tx/lease")) == 2000
    plain = router_config_entries(from_file=False, listen=(), lease_s=None)
    assert plain == {"mode": "router", "listen/endpoints": ["tcp/0.0.0.0:7447"],
                     "scouting/multicast/enabled": False}  # fmt: skip
    with pytest.raises(ConfigError, match="fixed port"):
        router_config_entries(from_file=False, listen=[parse_endpoint("tcp/0.0.0.0:0")],
                              lease_s=None)  # fmt: skip
    with pytest.raises(ConfigError, match="does not exist"):
        load_router_config(DEPLOY / "zenoh" / "nope.json5")


def test_router_refuses_an_acl_file_with_multicast_scouting_on(tmp_path: Path) -> None:
    text = (DEPLOY / "zenoh" / "router-usrpwd-acl.json5").read_text()
    f = tmp_path / "bad.json5"
    f.write_text(text.replace("multicast: { enabled: false }", "multicast: { enabled: true }"))
    with pytest.raises(ConfigError, match="multicast"):
        load_router_config(f)


def test_alive_keys_are_parsed_and_anything_else_is_not() -> None:
    assert parse_alive_key("swarm/demo/f1/alive") == ("demo", "f1")
    for bad in ("swarm/demo/f1/state", "swarm/demo/alive", "other/demo/f1/alive",
                "swarm/demo/f 1/alive", "swarm//f1/alive"):
        assert parse_alive_key(bad) is None, bad


@pytest.mark.parametrize(
    ("zenoh", "match"),
    [
        ('acl = true\nmulticast_scouting = true\nuser_password_file = "p"', "multicast"),
        ('acl = true\nmode = "client"\nconnect = ["tcp/10.0.0.1:7447"]\n'
         'user_password_file = "p"', "router"),
        ("acl = true", "authenticated"),
        ('acl = true\ntls_root_ca = "ca"\ntls_cert = "c"\ntls_key = "k"', "tls_mtls"),
        ('user_password_dictionary = "d"', "user_password_file"),
        ('tls_cert = "c"\ntls_root_ca = "ca"', "go together"),
        ('tls_mtls = true\ntls_root_ca = "ca"', "mutual TLS"),
        ('tls_cert = "c"\ntls_key = "k"', "tls_root_ca"),
        ("tls_mtls = 1", "zenoh.tls_mtls"),
        ('acl_operators = ["bad name"]', "zenoh.acl_operators"),
    ],
)
def test_bad_zenoh_security_settings_are_config_errors_naming_the_keys(zenoh: str,
                                                                       match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        config.parse(_toml(zenoh))


def test_agent_bus_config_carries_usrpwd_mtls_and_the_acl(tmp_path: Path) -> None:
    zenoh = f"""acl = true
user_password_file = "{tmp_path}/{{id}}.password"
user_password_dictionary = "{tmp_path}/users.txt"
tls_root_ca = "{tmp_path}/ca.pem"
tls_cert = "{tmp_path}/{{id}}.pem"
tls_key = "{tmp_path}/{{id}}.key"
tls_mtls = true
tls_verify_name = false
lease_s = 1.0
reconnect_max_s = 1.0"""
    cfg = config.parse(_toml(zenoh, 'zenoh_listen = ["tls/0.0.0.0:7447"]'))
    bus = bus_config_for(cfg, "f1")
    assert bus.mode is Mode.PEER and [str(e) for e in bus.listen] == ["tls/0.0.0.0:7447"]
    assert bus.auth.user == "f1"
    assert bus.auth.password_file == tmp_path / "f1.password"
    assert bus.auth.dictionary_file == tmp_path / "users.txt"
    assert bus.tls.certificate_path == tmp_path / "f1.pem"
    assert bus.tls.private_key_path == tmp_path / "f1.key"
    assert bus.tls.mtls and not bus.tls.verify_name_on_connect
    # passwords and mTLS both on: a link must show both the user name and the certificate
    assert bus.access_control == agent_acl("demo", ["leader", "f1"], ["operator"],
                                           usernames=True, cert_common_names=True)
    assert bus.lease_s == 1.0 and not bus.multicast_scouting
    from swarm_service.bus.session import config_entries

    (tmp_path / "f1.password").write_text("pw\n")
    (tmp_path / "f1.password").chmod(0o600)
    (tmp_path / "users.txt").write_text("leader:a\nf1:pw\n")
    (tmp_path / "users.txt").chmod(0o600)
    for name in ("ca.pem", "f1.pem", "f1.key"):
        (tmp_path / name).write_text("-")
    entries = config_entries(bus)
    assert entries["connect/retry"] == {"period_init_ms": 1000, "period_max_ms": 1000,
                                        "period_increase_factor": 2}  # fmt: skip
    assert entries["transport/auth/usrpwd/user"] == "f1"
    assert entries["transport/auth/usrpwd/password"] == "pw"
    assert entries["transport/link/tls/connect_certificate"] == str(tmp_path / "f1.pem")
    assert entries["transport/link/tls/enable_mtls"] is True
    assert entries["access_control"]["default_permission"] == "deny"


def test_agent_bus_config_in_client_mode_without_security_is_plain(tmp_path: Path) -> None:
    cfg = config.parse(_toml('mode = "client"\nconnect = ["tcp/10.77.0.1:7447"]'))
    bus = bus_config_for(cfg, "leader")
    assert bus.mode is Mode.CLIENT and [str(e) for e in bus.connect] == ["tcp/10.77.0.1:7447"]
    assert bus.auth is None and bus.tls is None and bus.access_control is None
    assert bus.effective_listen() == ()


def test_the_operator_joins_as_operator_through_every_listener_with_the_swarms_tls(
        tmp_path: Path) -> None:
    """``swarm monitor`` / ``swarm land``: the same function, identity ``operator``."""
    zenoh = f"""mode = "client"
connect = ["tls/10.77.0.1:7447"]
user_password_file = "{tmp_path}/{{id}}.password"
tls_root_ca = "{tmp_path}/ca.pem"
tls_cert = "{tmp_path}/{{id}}.pem"
tls_key = "{tmp_path}/{{id}}.key"
tls_mtls = true
lease_s = 2.0"""
    cfg = config.parse(_toml(zenoh, 'zenoh_listen = ["tls/10.77.0.2:7447"]'))
    bus = bus_config_for(cfg, OPERATOR)
    assert bus.mode is Mode.CLIENT and not bus.multicast_scouting and bus.lease_s == 2.0
    assert [str(e) for e in bus.connect] == ["tls/10.77.0.2:7447", "tls/10.77.0.1:7447"]
    assert bus.auth.user == "operator" and bus.auth.password_file == tmp_path / "operator.password"
    assert bus.tls.certificate_path == tmp_path / "operator.pem" and bus.tls.mtls
    assert bus.access_control is None
    explicit = bus_config_for(cfg, OPERATOR, password_file=str(tmp_path / "pw"),
                              connect=["tcp/127.0.0.1:7000"])
    assert [str(e) for e in explicit.connect] == ["tcp/127.0.0.1:7000"]
    assert explicit.auth.password_file == tmp_path / "pw"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze (package systemd) is not installed; the units' "
                           "keys are still checked by the tests above")
def test_systemd_units_verify(tmp_path: Path) -> None:
    """``systemd-analyze verify`` on copies whose ExecStart points at an existing binary (the
    real path, /opt/swarm/venv/bin/swarm, exists only on an installed host)."""
    fake = tmp_path / "swarm"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    units = []
    for name in ("swarm-agent@.service", "swarm-router.service"):
        text = (DEPLOY / "systemd" / name).read_text()
        assert "/opt/swarm/venv/bin/swarm" in text
        dst = tmp_path / name
        dst.write_text(text.replace("/opt/swarm/venv/bin/swarm", str(fake)))
        units.append(dst)
    inst = tmp_path / "swarm-agent@f1.service"
    os.symlink(units[0], inst)
    r = subprocess.run(["systemd-analyze", "verify", str(inst), str(units[1])],
                       capture_output=True, text=True, timeout=60)
    # Only complaints about our files count (the host's own units may be odd in containers).
    ours = [ln for ln in r.stderr.splitlines() if "swarm-" in ln]
    assert not ours, r.stderr
