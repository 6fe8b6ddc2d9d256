"""Transports over real loopback sockets: non-blocking reads, drops, reconnect, UDP peers."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink.endpoints import EndpointKind
from swarm_service.mavlink.errors import LinkError, LinkTimeout
from swarm_service.mavlink.link import VehicleLink
from swarm_service.mavlink.transport import (
    TcpClientTransport,
    TcpServerTransport,
    UdpTransport,
)

MAV = dialect.MAVLink(None, 1, 1)
HB = dialect.MAVLink_heartbeat_message(2, 3, 1, 4, 3, 3).pack(MAV)


def _read_until(transport: TcpClientTransport | UdpTransport, n: int, timeout_s: float) -> bytes:
    got = b""
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        transport.wait_readable(0.05)
        got += transport.read_available()
    return got


@pytest.fixture
def listener() -> Iterator[socket.socket]:
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(2.0)
    yield srv
    srv.close()


def test_tcp_client_reads_without_blocking_and_sees_the_peer_close(listener: socket.socket) -> None:
    port = listener.getsockname()[1]
    t = TcpClientTransport("127.0.0.1", port, 1.0)
    peer, _ = listener.accept()
    try:
        start = time.monotonic()
        assert t.read_available() == b""
        assert time.monotonic() - start < 0.05
        peer.sendall(HB)
        assert _read_until(t, len(HB), 2.0) == HB
        assert t.write(b"ping")
        assert peer.recv(16) == b"ping"
        peer.close()
        _read_until(t, 1, 0.5)
        assert not t.connected
        assert not t.write(b"lost")  # no exception: reported as not sent
        t.reconnect(1.0)
        again, _ = listener.accept()
        again.sendall(HB)
        assert _read_until(t, len(HB), 2.0) == HB
        again.close()
    finally:
        t.close()


def test_tcp_connect_to_a_closed_port_raises_link_error() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(LinkError, match=str(port)):
        TcpClientTransport("127.0.0.1", port, 0.5)


def test_link_connect_retries_until_timeout_then_raises_link_timeout() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    link = VehicleLink(f"tcp:127.0.0.1:{port}", sysid=1)
    start = time.monotonic()
    with pytest.raises(LinkTimeout), link:
        link.connect(0.6)
    assert 0.5 <= time.monotonic() - start < 2.0


def test_tcpin_accepts_a_client_and_exchanges_bytes() -> None:
    server = TcpServerTransport("127.0.0.1", 0)
    try:
        client = socket.create_connection(("127.0.0.1", server.bound_port), timeout=2.0)
        assert server.wait_readable(1.0)
        server.read_available()  # accepts
        assert server.connected
        client.sendall(HB)
        got = b""
        deadline = time.monotonic() + 2.0
        while len(got) < len(HB) and time.monotonic() < deadline:
            server.wait_readable(0.05)
            got += server.read_available()
        assert got == HB
        assert server.write(b"pong")
        assert client.recv(16) == b"pong"
        client.close()
    finally:
        server.close()


def test_udpin_replies_to_the_last_sender_and_udpout_reads_replies() -> None:
    udpin = UdpTransport(EndpointKind.UDPIN, "127.0.0.1", 0)
    port = udpin._sock.getsockname()[1]
    udpout = UdpTransport(EndpointKind.UDPOUT, "127.0.0.1", port)
    try:
        assert not udpin.write(b"nobody yet")  # no peer learned
        assert udpout.write(HB)
        assert _read_until(udpin, len(HB), 2.0) == HB
        assert udpin.write(b"reply")
        assert _read_until(udpout, 5, 2.0) == b"reply"
    finally:
        udpin.close()
        udpout.close()
