"""Byte transports for the endpoints of ``endpoints.py``: the thin I/O layer under the link.

Reads never block (``read_available``); waiting is explicit and bounded (``wait_readable``).
Writes never block either: bytes the kernel does not take at once are queued (bounded) and
flushed on the next write or read.  A closed or reset peer marks the transport disconnected
instead of raising from a read; ``reconnect`` re-opens what can be re-opened (TCP client).
"""

from __future__ import annotations

import collections
import contextlib
import select
import socket
from typing import Protocol

from swarm_service.mavlink.endpoints import Endpoint, EndpointKind
from swarm_service.mavlink.errors import LinkClosed, LinkError

MAX_TX_QUEUE_BYTES = 64 * 1024
_RECV_CHUNK = 65536


class Transport(Protocol):
    """What :class:`~swarm_service.mavlink.link.VehicleLink` needs from a byte transport."""

    @property
    def connected(self) -> bool: ...

    def read_available(self) -> bytes:
        """Every byte readable now, ``b""`` if none; never blocks, never raises on EOF."""
        ...

    def wait_readable(self, timeout_s: float) -> bool:
        """Block at most ``timeout_s`` until bytes may be read; True if so."""
        ...

    def write(self, data: bytes) -> bool:
        """Queue and try to send ``data``; False if dropped (disconnected or queue full)."""
        ...

    def reconnect(self, timeout_s: float) -> None:
        """Re-open the transport; raises :class:`LinkError` when it cannot."""
        ...

    def close(self) -> None: ...


class _TxQueue:
    """Bounded queue of outgoing frames; partial sends keep frame boundaries intact."""

    def __init__(self, limit: int = MAX_TX_QUEUE_BYTES) -> None:
        self._frames: collections.deque[memoryview] = collections.deque()
        self._bytes = 0
        self._limit = limit
        self.dropped_frames = 0

    def push(self, data: bytes) -> bool:
        if self._bytes + len(data) > self._limit:
            self.dropped_frames += 1
            return False
        self._frames.append(memoryview(data))
        self._bytes += len(data)
        return True

    def clear(self) -> None:
        self._frames.clear()
        self._bytes = 0

    def flush(self, sock: socket.socket) -> None:
        """Send what the kernel takes; raises OSError for real socket errors."""
        while self._frames:
            head = self._frames[0]
            try:
                n = sock.send(head)
            except (BlockingIOError, InterruptedError):
                return
            self._bytes -= n
            if n == len(head):
                self._frames.popleft()
            else:
                self._frames[0] = head[n:]
                return


class TcpClientTransport:
    """``tcp:HOST:PORT``: connects on construction and on :meth:`reconnect`."""

    def __init__(self, host: str, port: int, connect_timeout_s: float) -> None:
        self._addr = (host, port)
        self._sock: socket.socket | None = None
        self._tx = _TxQueue()
        self.reconnect(connect_timeout_s)

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def reconnect(self, timeout_s: float) -> None:
        self._drop()
        try:
            sock = socket.create_connection(self._addr, timeout=max(timeout_s, 0.001))
        except OSError as exc:
            raise LinkError(f"tcp:{self._addr[0]}:{self._addr[1]}: cannot connect: {exc}") from exc
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def read_available(self) -> bytes:
        sock = self._sock
        if sock is None:
            return b""
        chunks: list[bytes] = []
        while True:
            try:
                chunk = sock.recv(_RECV_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop()
                break
            if not chunk:
                self._drop()
                break
            chunks.append(chunk)
        self._flush()
        return b"".join(chunks)

    def wait_readable(self, timeout_s: float) -> bool:
        if self._sock is None:
            return False
        readable, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
        return bool(readable)

    def write(self, data: bytes) -> bool:
        if self._sock is None:
            return False
        if not self._tx.push(data):
            return False
        self._flush()
        return True

    def _flush(self) -> None:
        if self._sock is None:
            return
        try:
            self._tx.flush(self._sock)
        except OSError:
            self._drop()

    def _drop(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        self._sock = None
        self._tx.clear()

    def close(self) -> None:
        self._drop()


class TcpServerTransport:
    """``tcpin:HOST:PORT``: listens; the latest accepted client is the peer."""

    def __init__(self, host: str, port: int) -> None:
        try:
            self._listener = socket.create_server((host, port), reuse_port=False)
        except OSError as exc:
            raise LinkError(f"tcpin:{host}:{port}: cannot listen: {exc}") from exc
        self._listener.setblocking(False)
        self._client: socket.socket | None = None
        self._tx = _TxQueue()

    @property
    def connected(self) -> bool:
        return self._client is not None

    @property
    def bound_port(self) -> int:
        port: int = self._listener.getsockname()[1]
        return port

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        client.setblocking(False)
        self._drop_client()
        self._client = client

    def reconnect(self, timeout_s: float) -> None:
        self._drop_client()
        if self.wait_readable(timeout_s):
            self._accept()
        if self._client is None:
            raise LinkError("tcpin: no client connected")

    def read_available(self) -> bytes:
        self._accept()
        client = self._client
        if client is None:
            return b""
        chunks: list[bytes] = []
        while True:
            try:
                chunk = client.recv(_RECV_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop_client()
                break
            if not chunk:
                self._drop_client()
                break
            chunks.append(chunk)
        self._flush()
        return b"".join(chunks)

    def wait_readable(self, timeout_s: float) -> bool:
        socks = [self._listener] if self._client is None else [self._client, self._listener]
        readable, _, _ = select.select(socks, [], [], max(timeout_s, 0.0))
        return bool(readable)

    def write(self, data: bytes) -> bool:
        self._accept()
        if self._client is None or not self._tx.push(data):
            return False
        self._flush()
        return True

    def _flush(self) -> None:
        if self._client is None:
            return
        try:
            self._tx.flush(self._client)
        except OSError:
            self._drop_client()

    def _drop_client(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
        self._client = None
        self._tx.clear()

    def close(self) -> None:
        self._drop_client()
        with contextlib.suppress(OSError):
            self._listener.close()


class UdpTransport:
    """``udpin`` (bind, reply to last sender), ``udpout`` (fixed peer), ``udpbcast``."""

    def __init__(self, kind: EndpointKind, host: str, port: int) -> None:
        self._kind = kind
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._peer: tuple[str, int] | None = None
        try:
            if kind is EndpointKind.UDPIN:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((host, port))
            elif kind is EndpointKind.UDPOUT:
                self._peer = (host, port)
            else:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
                self._broadcast = (host, port)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"{kind.value}:{host}:{port}: cannot open: {exc}") from exc
        self._sock.setblocking(False)
        self._peer_learned = False

    @property
    def connected(self) -> bool:
        return True  # datagram sockets have no connection; link health uses message ages

    def reconnect(self, timeout_s: float) -> None:
        del timeout_s  # nothing to re-open for datagrams

    def read_available(self) -> bytes:
        chunks: list[bytes] = []
        while True:
            try:
                chunk, addr = self._sock.recvfrom(_RECV_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # e.g. ICMP port unreachable after a udpout send: keep going
            if self._kind is not EndpointKind.UDPOUT:
                self._peer = (addr[0], addr[1])
                self._peer_learned = True
            chunks.append(chunk)
        return b"".join(chunks)

    def wait_readable(self, timeout_s: float) -> bool:
        readable, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
        return bool(readable)

    def write(self, data: bytes) -> bool:
        target = self._peer
        if target is None and self._kind is EndpointKind.UDPBCAST:
            target = self._broadcast
        if target is None:
            return False  # udpin before anyone spoke to us
        try:
            self._sock.sendto(data, target)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return False
        return True

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()


class SerialTransport:
    """``serial:DEVICE:BAUD`` through pyserial (imported only when a serial link is opened)."""

    def __init__(self, device: str, baud: int) -> None:
        try:
            import serial  # type: ignore[import-untyped]
        except ImportError as exc:
            raise LinkError(f"{device}: serial links need the 'pyserial' package") from exc
        self._serial_mod = serial
        self._device, self._baud = device, baud
        self._port: serial.Serial | None = None
        self.reconnect(0.0)

    @property
    def connected(self) -> bool:
        return self._port is not None

    def reconnect(self, timeout_s: float) -> None:
        del timeout_s
        self.close()
        try:
            self._port = self._serial_mod.Serial(
                self._device, self._baud, timeout=0, write_timeout=0
            )
        except (OSError, ValueError, self._serial_mod.SerialException) as exc:
            raise LinkError(f"{self._device}: cannot open serial port: {exc}") from exc

    def read_available(self) -> bytes:
        if self._port is None:
            return b""
        try:
            waiting = self._port.in_waiting
            data: bytes = self._port.read(waiting) if waiting else b""
        except (OSError, self._serial_mod.SerialException):
            self.close()
            return b""
        return data

    def wait_readable(self, timeout_s: float) -> bool:
        if self._port is None:
            return False
        readable, _, _ = select.select([self._port.fileno()], [], [], max(timeout_s, 0.0))
        return bool(readable)

    def write(self, data: bytes) -> bool:
        if self._port is None:
            return False
        try:
            self._port.write(data)
        except (OSError, self._serial_mod.SerialException):
            return False
        return True

    def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(OSError):
                self._port.close()
        self._port = None


def open_transport(endpoint: Endpoint, connect_timeout_s: float) -> Transport:
    """Open the transport for ``endpoint``; raises :class:`LinkError` on failure."""
    if endpoint.kind is EndpointKind.TCP:
        return TcpClientTransport(endpoint.host, endpoint.port, connect_timeout_s)
    if endpoint.kind is EndpointKind.TCPIN:
        return TcpServerTransport(endpoint.host, endpoint.port)
    if endpoint.kind is EndpointKind.SERIAL:
        return SerialTransport(endpoint.device, endpoint.baud)
    if endpoint.kind in (EndpointKind.UDPIN, EndpointKind.UDPOUT, EndpointKind.UDPBCAST):
        return UdpTransport(endpoint.kind, endpoint.host, endpoint.port)
    raise LinkClosed(f"unsupported endpoint kind {endpoint.kind}")
