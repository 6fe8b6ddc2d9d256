"""Parse pymavlink-style connection strings into a typed :class:`Endpoint`.

Accepted forms (the ones ``mavutil.mavlink_connection`` accepts and we support)::

    tcp:HOST:PORT          connect to a TCP server (ArduPilot SITL: tcp:127.0.0.1:5760)
    tcpin:HOST:PORT        listen for one TCP client
    udpin:HOST:PORT        bind and listen; replies go to the last sender
    udp:HOST:PORT          same as udpin (pymavlink's meaning)
    udpout:HOST:PORT       send to HOST:PORT, read replies on the same socket
    udpbcast:HOST:PORT     broadcast to HOST:PORT until a peer answers, then unicast to it
    serial:DEVICE[:BAUD]   serial port, e.g. serial:/dev/ttyACM0:921600
    DEVICE[,BAUD]          bare device path, e.g. /dev/ttyUSB0,57600 or COM3

IPv6 hosts are written in brackets (``tcp:[::1]:5760``).  Pure: no sockets, no pymavlink.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

from swarm_service.mavlink.errors import EndpointError

DEFAULT_SERIAL_BAUD = 115200
_BAUD_MAX = 20_000_000  # larger than any UART we know of; catches typos like 5760000000


class EndpointKind(enum.Enum):
    """Transport of an endpoint."""

    TCP = "tcp"
    TCPIN = "tcpin"
    UDPIN = "udpin"
    UDPOUT = "udpout"
    UDPBCAST = "udpbcast"
    SERIAL = "serial"


_NET_SCHEMES: dict[str, EndpointKind] = {
    "tcp": EndpointKind.TCP,
    "tcpin": EndpointKind.TCPIN,
    "udpin": EndpointKind.UDPIN,
    "udp": EndpointKind.UDPIN,
    "udpout": EndpointKind.UDPOUT,
    "udpbcast": EndpointKind.UDPBCAST,
}
_WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})
_HOSTNAME = re.compile(r"^[A-Za-z0-9_]([A-Za-z0-9_.-]{0,252})$")
_WINDOWS_COM = re.compile(r"^COM[0-9]{1,3}$", re.IGNORECASE)


@dataclass(frozen=True)
class Endpoint:
    """A parsed MAVLink endpoint.

    ``host``/``port`` are set for network kinds, ``device``/``baud`` for serial.
    ``str(endpoint)`` gives the canonical connection string, which parses back to an equal
    value.
    """

    kind: EndpointKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def is_network(self) -> bool:
        return self.kind is not EndpointKind.SERIAL

    @property
    def is_stream(self) -> bool:
        """True when bytes arrive as a stream (TCP, serial) rather than datagrams."""
        return self.kind in (EndpointKind.TCP, EndpointKind.TCPIN, EndpointKind.SERIAL)

    def __str__(self) -> str:
        if self.kind is EndpointKind.SERIAL:
            return f"serial:{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind.value}:{host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse a connection string; raises :class:`EndpointError` naming the bad part."""
    if not isinstance(text, str):
        raise EndpointError(f"connection string must be a str, got {type(text).__name__}")
    s = text.strip()
    if not s:
        raise EndpointError("connection string is empty")
    scheme, sep, rest = s.partition(":")
    lowered = scheme.lower()
    if sep and lowered in _NET_SCHEMES:
        return _parse_network(text, _NET_SCHEMES[lowered], rest)
    if sep and lowered == "serial":
        return _parse_serial_scheme(text, rest)
    if s.startswith("/") or _WINDOWS_COM.match(s.split(",")[0]):
        return _parse_bare_device(text, s)
    raise EndpointError(
        f"{text!r}: unknown scheme {scheme!r}; expected one of tcp, tcpin, udpin, udp, udpout, "
        "udpbcast, serial, or a device path such as /dev/ttyUSB0[,BAUD]"
    )


def _parse_network(text: str, kind: EndpointKind, rest: str) -> Endpoint:
    if rest.startswith("["):
        close = rest.find("]")
        if close < 0:
            raise EndpointError(f"{text!r}: IPv6 host is missing its closing ']'")
        host = rest[1:close]
        after = rest[close + 1 :]
        if not after.startswith(":"):
            raise EndpointError(f"{text!r}: expected ':PORT' after the IPv6 host")
        port_text = after[1:]
        if not host or ":" not in host:
            raise EndpointError(f"{text!r}: {host!r} in brackets is not an IPv6 address")
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise EndpointError(f"{text!r}: missing ':PORT' (expected {kind.value}:HOST:PORT)")
        if ":" in host:
            raise EndpointError(f"{text!r}: IPv6 host {host!r} must be written in brackets")
        if host and not _HOSTNAME.match(host):
            raise EndpointError(f"{text!r}: host {host!r} is not a valid host name or address")
    port = _parse_int(text, "port", port_text, 1, 65535)
    if not host:
        if kind in (EndpointKind.UDPIN, EndpointKind.TCPIN):
            host = "0.0.0.0"
        else:
            raise EndpointError(f"{text!r}: host is empty; {kind.value} needs a peer address")
    if kind in (EndpointKind.TCP, EndpointKind.UDPOUT) and host in _WILDCARD_HOSTS:
        raise EndpointError(
            f"{text!r}: host {host!r} is a wildcard address; {kind.value} needs a peer "
            f"address (did you mean udpin/tcpin?)"
        )
    return Endpoint(kind=kind, host=host, port=port)


def _parse_serial_scheme(text: str, rest: str) -> Endpoint:
    device, baud_text = rest, ""
    # serial:/dev/ttyACM0:921600 ; also tolerate serial:/dev/ttyACM0,921600
    for sep in (",", ":"):
        head, found, tail = device.rpartition(sep)
        if found and tail.isdigit():
            device, baud_text = head, tail
            break
    else:
        head, found, tail = device.rpartition(":")
        if found and head:
            _parse_int(text, "baud rate", tail, 1, _BAUD_MAX)  # raises: tail is not digits
    return _serial(text, device, baud_text)


def _parse_bare_device(text: str, s: str) -> Endpoint:
    device, sep, baud_text = s.partition(",")
    if sep and not baud_text:
        raise EndpointError(f"{text!r}: baud rate after ',' is empty")
    return _serial(text, device, baud_text)


def _serial(text: str, device: str, baud_text: str) -> Endpoint:
    if not device:
        raise EndpointError(f"{text!r}: serial device is empty")
    if not (device.startswith("/") or _WINDOWS_COM.match(device)):
        raise EndpointError(f"{text!r}: serial device {device!r} must be an absolute path or COMn")
    if any(c.isspace() for c in device) or "," in device:
        raise EndpointError(f"{text!r}: serial device {device!r} contains a space or ','")
    baud = (
        DEFAULT_SERIAL_BAUD
        if not baud_text
        else _parse_int(text, "baud rate", baud_text, 1, _BAUD_MAX)
    )
    return Endpoint(kind=EndpointKind.SERIAL, device=device, baud=baud)


def _parse_int(text: str, what: str, value: str, lo: int, hi: int) -> int:
    if not value.isdigit() or not value.isascii():
        raise EndpointError(f"{text!r}: {what} {value!r} is not a decimal integer")
    n = int(value)
    if not lo <= n <= hi:
        raise EndpointError(f"{text!r}: {what} {n} is outside {lo}..{hi}")
    return n
