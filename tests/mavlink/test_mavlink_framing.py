"""Frame scanning survives garbage, torn and CRC-valid-but-random frames without raising."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink.framing import FrameDecoder, FrameScanner
from swarm_service.mavlink.telemetry import CommandAck, Heartbeat, LocalPosition

MAV = dialect.MAVLink(None, 1, 1)
HB = dialect.MAVLink_heartbeat_message(2, 3, 1, 4, 3, 3).pack(MAV)
POS = dialect.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.0, 0.0, -0.5).pack(MAV)


def _telemetry(decoder: FrameDecoder, data: bytes) -> list[object]:
    return [t for _, t in decoder.feed(data)]


def test_frames_after_line_noise_and_a_fake_frame_start_are_not_lost() -> None:
    d = FrameDecoder()
    fake_start = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0])  # looks like a HEARTBEAT header
    out = _telemetry(d, b"\x00\x55garbage" + HB + b"\xfd\xfe\xfd" + fake_start + POS + HB)
    assert [type(t) for t in out] == [Heartbeat, LocalPosition, Heartbeat]
    assert d.counters.crc_errors >= 1
    assert d.counters.bytes_discarded > 0


def test_a_frame_split_across_reads_is_reassembled() -> None:
    d = FrameDecoder()
    for i in range(len(POS) - 1):
        assert _telemetry(d, POS[i : i + 1]) == []
    out = _telemetry(d, POS[-1:])
    assert len(out) == 1 and isinstance(out[0], LocalPosition)


def test_corrupted_crc_is_counted_and_the_next_frame_decodes() -> None:
    d = FrameDecoder()
    bad = bytearray(POS)
    bad[-1] ^= 0xFF
    out = _telemetry(d, bytes(bad) + HB)
    assert [type(t) for t in out] == [Heartbeat]
    assert d.counters.crc_errors == 1


def test_mavlink1_frames_decode_too() -> None:
    d = FrameDecoder()
    v1 = dialect.MAVLink_heartbeat_message(2, 3, 1, 4, 3, 3).pack(MAV, force_mavlink1=True)
    assert v1[0] == 0xFE
    out = _telemetry(d, v1)
    assert len(out) == 1 and isinstance(out[0], Heartbeat)


def test_mavlink1_frame_without_extension_fields_decodes() -> None:
    # ArduPilot's C library sends COMMAND_ACK in MAVLink 1 as 3 bytes: no extensions
    payload = struct.pack("<HB", 400, 4)
    header = struct.pack("<BBBBBB", 0xFE, len(payload), 0, 1, 1, 77)
    extra = dialect.mavlink_map[77].crc_extra
    crc = dialect.x25crc(header[1:] + payload + bytes((extra,))).crc
    out = _telemetry(FrameDecoder(), header + payload + struct.pack("<H", crc))
    assert len(out) == 1
    ack = out[0]
    assert isinstance(ack, CommandAck) and (ack.command, ack.result) == (400, 4)


def test_finite_but_impossible_local_position_is_dropped_as_implausible() -> None:
    d = FrameDecoder()
    far = dialect.MAVLink_local_position_ned_message(0, 0, 0, -3.0e38, 0, 0, 0).pack(MAV)
    fast = dialect.MAVLink_local_position_ned_message(0, 0, 0, -2.0, 0, 0, 400.0).pack(MAV)
    ok = dialect.MAVLink_local_position_ned_message(0, 9.0e4, 0, -2.0, 0, 0, -250.0).pack(MAV)
    out = _telemetry(d, far + fast + ok)
    assert len(out) == 1 and out[0].north_m == pytest.approx(9.0e4)
    assert (d.counters.rejected_implausible, d.counters.rejected_nonfinite) == (2, 0)


def test_nan_payload_with_valid_crc_is_counted_as_rejected() -> None:
    d = FrameDecoder()
    nan = dialect.MAVLink_local_position_ned_message(0, float("nan"), 0, 0, 0, 0, 0).pack(MAV)
    assert _telemetry(d, nan + HB) == [Heartbeat(1, 1, 2, 3, 1, 4, 3)]
    assert d.counters.rejected_nonfinite == 1


def test_receive_buffer_is_bounded_and_overflow_is_counted() -> None:
    scanner = FrameScanner(max_buffer=1000)
    scanner.feed(b"\x00" * 4500 + HB)
    assert scanner.counters.overflow_bytes == 4500 + len(HB) - 1000
    assert [f.msgid for f in scanner.frames()] == [0]  # the newest bytes are kept


def _valid_crc_frame(msgid: int, payload: bytes, seq: int) -> bytes:
    """A MAVLink 2 frame with a correct CRC (CRC_EXTRA included) but arbitrary payload."""
    msgtype = dialect.mavlink_map[msgid]
    payload = payload[: msgtype.unpacker.size] or b"\x00"
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 1, 1, msgid & 0xFFFF, msgid >> 16
    )
    crc = dialect.x25crc(header[1:] + payload + bytes((msgtype.crc_extra,))).crc
    return header + payload + struct.pack("<H", crc)


_MSGIDS = sorted(dialect.mavlink_map)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(_MSGIDS), st.binary(max_size=255)), max_size=8))
def test_valid_crc_frames_with_random_payloads_never_raise(
    frames: list[tuple[int, bytes]],
) -> None:
    d = FrameDecoder()
    data = b"".join(_valid_crc_frame(m, p, i) for i, (m, p) in enumerate(frames)) + HB
    out = d.feed(data)
    assert out, "the trailing genuine HEARTBEAT must come through"
    assert isinstance(out[-1][1], Heartbeat)
    c = d.counters
    assert (c.frames_ok + c.decode_errors + c.rejected_nonfinite + c.rejected_implausible
            == len(frames) + 1)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048), st.integers(min_value=1, max_value=64))
def test_random_bytes_in_random_chunks_never_raise(blob: bytes, chunk: int) -> None:
    d = FrameDecoder()
    for i in range(0, len(blob), chunk):
        d.feed(blob[i : i + chunk])
    assert d.counters.bytes_received == len(blob)


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=1, max_value=40))
def test_truncated_and_concatenated_genuine_frames_keep_later_frames(seed: int, cut: int) -> None:
    rng = random.Random(seed)
    good = [HB, POS] * 3
    torn = b"".join(f[: rng.randrange(1, len(f))] for f in good)
    d = FrameDecoder()
    out = _telemetry(d, torn[: cut * 10] + b"\x00" * 300 + HB + POS)
    assert [type(t) for t in out][-2:] == [Heartbeat, LocalPosition]
