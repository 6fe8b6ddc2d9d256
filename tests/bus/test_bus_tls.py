"""TLS and mutual TLS links with real sessions on loopback; certificates are made by the
openssl CLI in a temporary directory (a throwaway CA, one certificate per agent)."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

from swarm_service.bus import AgentBus, BusConfig, Role, State, TlsConfig, parse_endpoint

from .conftest import free_port  # type: ignore[import-not-found]

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
MEMBERS = ("lead", "f1")


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out",
             "ca.pem", "-days", "1", "-subj", "/CN=swarm-test-ca", cwd=d)  # fmt: skip
    for name in MEMBERS:
        (d / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out",
                 f"{name}.csr", "-subj", f"/CN={name}", cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.pem", "-days", "1", "-extfile",
                 f"{name}.ext", cwd=d)  # fmt: skip
    return d


def _exchanges(listener: TlsConfig, connector: TlsConfig, window_s: float) -> bool:
    port = free_port()
    rx = BusConfig(listen=(parse_endpoint(f"tls/127.0.0.1:{port}"),), tls=listener)
    tx = BusConfig(listen=(), connect=(parse_endpoint(f"tls/127.0.0.1:{port}"),), tls=connector)
    with (
        AgentBus(rx, swarm="alpha", agent_id="f1", members=MEMBERS) as f1,
        AgentBus(tx, swarm="alpha", agent_id="lead", members=MEMBERS) as lead,
    ):
        deadline = time.monotonic() + window_s
        while f1.latest("lead") is None and time.monotonic() < deadline:
            lead.publish_state(State(Role.LEADER, (1.0, 0.0), 0, 1.0, 0.0))
            f1.wait_for(lambda: f1.latest("lead") is not None, 0.05)
        return f1.latest("lead") is not None


def _tls(d: Path, name: str | None, mtls: bool = False) -> TlsConfig:
    if name is None:
        return TlsConfig(d / "ca.pem", mtls=mtls)
    return TlsConfig(d / "ca.pem", d / f"{name}.pem", d / f"{name}.key", mtls=mtls)


def test_tls_link_carries_state(pki: Path) -> None:
    assert _exchanges(_tls(pki, "f1"), _tls(pki, None), 10.0)


@pytest.mark.slow
def test_mtls_admits_a_certified_peer_and_refuses_one_without_a_certificate(pki: Path) -> None:
    assert _exchanges(_tls(pki, "f1", mtls=True), _tls(pki, "lead", mtls=True), 10.0)
    assert not _exchanges(_tls(pki, "f1", mtls=True), _tls(pki, None), 3.0)
