"""The MAVLink endpoint without sockets: every message it can send frames and parses back."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v10 import ardupilotmega as apm1
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.endpoint import SENDABLE, VehicleEndpoint, pack_message
from sitl_mock.params import ParamStore
from sitl_mock.vehicle import Mode, Vehicle


@pytest.fixture
def endpoint() -> VehicleEndpoint:
    store = ParamStore()
    store.set("SIM_ARM_DELAY", 0.0)
    v = Vehicle(store)
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(1.0)
    for _ in range(200):
        v.step(0.005)
    return VehicleEndpoint(v, 0, 0)


@pytest.mark.parametrize("msg_id", sorted(SENDABLE))
def test_every_sendable_message_round_trips_in_mavlink1_and_mavlink2(
    endpoint: VehicleEndpoint, msg_id: int
) -> None:
    link = endpoint.add_link("t", lambda b: None)
    msg = endpoint.build(msg_id)
    assert msg is not None and msg.get_msgId() == msg_id
    for v2, parsers in ((True, (apm,)), (False, (apm, apm1))):
        buf = pack_message(msg, link.mav, v2)
        assert buf is not None and buf[0] == (0xFD if v2 else 0xFE)
        for mod in parsers:
            p = mod.MAVLink(None)
            out = p.parse_buffer(buf)
            assert out is not None and out[0].get_type() == msg.get_type()


def test_v1_link_cuts_extension_fields_and_v2_keeps_them(endpoint: VehicleEndpoint) -> None:
    link = endpoint.add_link("t", lambda b: None)
    msg = apm.MAVLink_command_ack_message(400, 0, 55, 0, 255, 190)
    v1 = pack_message(msg, link.mav, False)
    v2 = pack_message(msg, link.mav, True)
    assert v1 is not None and v2 is not None
    assert v1[1] == 3  # command (2) + result (1): MAVLink 1 has no extensions
    assert apm.MAVLink(None).parse_buffer(v2)[0].progress == 55


def test_non_finite_command_parameters_fail_cleanly(endpoint: VehicleEndpoint) -> None:
    out: list[bytes] = []
    link = endpoint.add_link("t", out.append)
    tx = apm.MAVLink(None, 255, 190)
    bad = apm.MAVLink_command_long_message(1, 1, 176, 0, 1.0, float("inf"), 0, 0, 0, 0, 0)
    endpoint.receive(link, bytes(bad.pack(tx)))
    acks = [m for b in out for m in (apm.MAVLink(None).parse_buffer(b) or [])]
    assert acks[-1].get_type() == "COMMAND_ACK" and acks[-1].result == 4
    assert link.stats.handler_errors == 0


def test_a_handler_error_is_counted_and_the_link_keeps_working(endpoint: VehicleEndpoint) -> None:
    out: list[bytes] = []
    link = endpoint.add_link("t", out.append)
    tx = apm.MAVLink(None, 255, 190)

    def broken(link: object, msg: object) -> None:
        raise RuntimeError("handler bug")

    endpoint.dispatch["TIMESYNC"] = broken
    endpoint.receive(link, bytes(apm.MAVLink_timesync_message(0, 1).pack(tx)))
    assert link.stats.handler_errors == 1
    good = apm.MAVLink_command_long_message(1, 1, 176, 0, 1.0, 4.0, 0, 0, 0, 0, 0)
    endpoint.receive(link, bytes(good.pack(tx)))
    acks = [m for b in out for m in (apm.MAVLink(None).parse_buffer(b) or [])]
    assert acks[-1].get_type() == "COMMAND_ACK" and acks[-1].result == 0
