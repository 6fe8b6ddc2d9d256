"""Connection strings parse into typed endpoints; bad ones name the bad part."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm_service.errors import SwarmError
from swarm_service.mavlink.endpoints import (
    DEFAULT_SERIAL_BAUD,
    Endpoint,
    EndpointKind,
    parse_endpoint,
)
from swarm_service.mavlink.errors import EndpointError


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("tcp:127.0.0.1:5760", Endpoint(EndpointKind.TCP, host="127.0.0.1", port=5760)),
        ("tcp:localhost:5770", Endpoint(EndpointKind.TCP, host="localhost", port=5770)),
        ("tcpin:0.0.0.0:5760", Endpoint(EndpointKind.TCPIN, host="0.0.0.0", port=5760)),
        ("udpin:0.0.0.0:14550", Endpoint(EndpointKind.UDPIN, host="0.0.0.0", port=14550)),
        ("udp:127.0.0.1:14550", Endpoint(EndpointKind.UDPIN, host="127.0.0.1", port=14550)),
        ("udpin::14550", Endpoint(EndpointKind.UDPIN, host="0.0.0.0", port=14550)),
        ("udpout:10.0.0.2:14550", Endpoint(EndpointKind.UDPOUT, host="10.0.0.2", port=14550)),
        (
            "udpbcast:192.168.1.255:14550",
            Endpoint(EndpointKind.UDPBCAST, host="192.168.1.255", port=14550),
        ),
        ("tcp:[::1]:5760", Endpoint(EndpointKind.TCP, host="::1", port=5760)),
        ("  TCP:127.0.0.1:5760 ", Endpoint(EndpointKind.TCP, host="127.0.0.1", port=5760)),
        (
            "/dev/ttyUSB0",
            Endpoint(EndpointKind.SERIAL, device="/dev/ttyUSB0", baud=DEFAULT_SERIAL_BAUD),
        ),
        ("/dev/ttyUSB0,57600", Endpoint(EndpointKind.SERIAL, device="/dev/ttyUSB0", baud=57600)),
        (
            "serial:/dev/ttyACM0:921600",
            Endpoint(EndpointKind.SERIAL, device="/dev/ttyACM0", baud=921600),
        ),
        (
            "serial:/dev/ttyACM0",
            Endpoint(EndpointKind.SERIAL, device="/dev/ttyACM0", baud=DEFAULT_SERIAL_BAUD),
        ),
        ("COM3,57600", Endpoint(EndpointKind.SERIAL, device="COM3", baud=57600)),
    ],
)
def test_valid_connection_strings_parse_to_typed_endpoints(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ("", "empty"),
        ("tcp:127.0.0.1", "PORT"),
        ("tcp:127.0.0.1:abc", "'abc'"),
        ("tcp:127.0.0.1:0", "port 0"),
        ("tcp:127.0.0.1:70000", "port 70000"),
        ("tcp::5760", "host is empty"),
        ("tcp:0.0.0.0:5760", "wildcard"),
        ("udpout:0.0.0.0:14550", "wildcard"),
        ("tcp:::1:5760", "brackets"),
        ("tcp:[::1:5760", "']'"),
        ("tcp:bad host:5760", "'bad host'"),
        ("xyz:1.2.3.4:5", "unknown scheme 'xyz'"),
        ("serial:/dev/ttyACM0:fast", "'fast'"),
        ("serial:ttyACM0", "absolute path"),
        ("/dev/ttyUSB0,", "empty"),
        ("/dev/ttyUSB0,0", "baud rate 0"),
        ("/dev/ttyUSB0,9x", "'9x'"),
        ("5760", "unknown scheme"),
    ],
)
def test_bad_connection_strings_raise_endpoint_error_naming_the_part(text: str, names: str) -> None:
    with pytest.raises(EndpointError) as info:
        parse_endpoint(text)
    assert names in str(info.value)
    assert isinstance(info.value, SwarmError)
    assert isinstance(info.value, ValueError)


_hosts = st.sampled_from(["127.0.0.1", "10.1.2.3", "localhost", "sitl-1.local", "::1"])
_ports = st.integers(min_value=1, max_value=65535)
_kinds = st.sampled_from(
    [EndpointKind.TCP, EndpointKind.TCPIN, EndpointKind.UDPIN, EndpointKind.UDPOUT]
)


@given(_kinds, _hosts, _ports)
def test_canonical_string_parses_back_to_the_same_endpoint(
    kind: EndpointKind, host: str, port: int
) -> None:
    endpoint = Endpoint(kind, host=host, port=port)
    assert parse_endpoint(str(endpoint)) == endpoint


@given(st.text(max_size=40))
def test_arbitrary_text_either_parses_or_raises_endpoint_error(text: str) -> None:
    try:
        endpoint = parse_endpoint(text)
    except EndpointError:
        return
    assert isinstance(endpoint, Endpoint)
    assert parse_endpoint(str(endpoint)) == endpoint
