"""The agent's MAVLink receive path under hostile input (issue #6 item 3, "bad input, never a
crash"): field-aware payloads with NaN/inf for every decoded message id (MAVLink 1 and 2),
and a real UDP socket pair carrying random bytes, torn and concatenated frames and CRC-valid
frames with random payloads into a :class:`VehicleLink`.

Already covered elsewhere and not repeated here: random bytes and random-payload MAVLink 2
frames into the bare ``FrameDecoder`` (tests/mavlink/test_mavlink_framing.py) and garbage
through a TCP proxy from sitl_mock (tests/mavlink/test_mavlink_sitl.py).
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink import telemetry as tm
from swarm_service.mavlink.framing import FrameDecoder
from swarm_service.mavlink.link import VehicleLink

from .conftest import (  # type: ignore[import-not-found]
    DECODED_FLOATS,
    DECODED_IDS,
    crc_frame,
    has_nonfinite_decoded_float,
    pack,
    random_message,
)

SYSID = 7


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def _finite_position(p: tm.LocalPosition) -> bool:
    return all(math.isfinite(v) for v in (p.north_m, p.east_m, p.altitude_m, p.v_north_mps,
                                          p.v_east_mps, p.climb_rate_mps, p.time_boot_s))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(DECODED_IDS), st.integers(0, 2**32 - 1), st.booleans())
def test_decoded_messages_with_random_fields_are_typed_or_dropped_as_non_finite(
    msgid: int, seed: int, v1: bool
) -> None:
    """Oracle: a decoded message is dropped (``rejected_nonfinite``) exactly when a float the
    decoder reads is NaN/inf; else a LOCAL_POSITION_NED beyond 100 km or 300 m/s is dropped
    as ``rejected_implausible``; otherwise it comes out typed with the wire values converted."""
    msg = random_message(msgid, random.Random(seed), nasty_p=0.15)
    d = FrameDecoder()
    out = d.feed(pack(msg, sysid=SYSID, compid=1, v1=v1))
    bad = has_nonfinite_decoded_float(msg)
    odd = not bad and msgid == tm.MSG_ID_LOCAL_POSITION_NED and (
        max(abs(_f32(getattr(msg, f))) for f in ("x", "y", "z")) > tm.MAX_LOCAL_POSITION_M
        or max(abs(_f32(getattr(msg, f))) for f in ("vx", "vy", "vz")) > tm.MAX_LOCAL_SPEED_MPS)
    c = d.counters
    assert (c.rejected_nonfinite, c.rejected_implausible, c.frames_ok, c.crc_errors,
            c.decode_errors) == ((1, 0, 0, 0, 0) if bad else (0, 1, 0, 0, 0) if odd
                                 else (0, 0, 1, 0, 0))
    if bad or odd:
        assert out == []
        return
    ((frame, t),) = out
    assert frame.version == (1 if v1 else 2) and frame.msgid == msgid
    assert t is not None and (t.sysid, t.compid) == (SYSID, 1)
    if isinstance(t, tm.LocalPosition):
        assert _finite_position(t)
        assert (t.altitude_m, t.climb_rate_mps) == (-_f32(msg.z), -_f32(msg.vz))
    for name in DECODED_FLOATS.get(msgid, ()):
        assert math.isfinite(float(getattr(msg, name)))


# ------------------------------------------------------------------ a real UDP socket pair


class UdpAutopilot:
    """The far end of a ``udpout`` VehicleLink: a bound UDP socket that sends hostile
    datagrams to the link and a genuine LOCAL_POSITION_NED "sentinel" after them."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.link = VehicleLink(f"udpout:127.0.0.1:{self.port}", sysid=SYSID)
        self.link.connect(2.0)
        assert self.link.send_heartbeat()  # tells us the link's address
        _, self.link_addr = self.sock.recvfrom(4096)
        self.seq = 0
        self.sentinel_alt = 0.0

    def close(self) -> None:
        self.link.close()
        self.sock.close()

    def send(self, data: bytes) -> None:
        for i in range(0, len(data), 8192):  # one datagram per ≤ 8 KiB
            self.sock.sendto(data[i : i + 8192], self.link_addr)

    def sentinel(self) -> bytes:
        self.seq += 1
        msg = dialect.MAVLink_local_position_ned_message(self.seq, 1.0, -2.0, -self.sentinel_alt,
                                                         0.25, 0.0, -0.5)
        return pack(msg, sysid=SYSID, compid=1, seq=self.seq)

    def drain_until_sentinel(self, timeout_s: float = 3.0) -> list[tm.Telemetry]:
        """Drain the link until the sentinel came through; resend it meanwhile (a fake header
        in the garbage may hold bytes back until more arrive, as on a live link)."""
        got: list[tm.Telemetry] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(self.sentinel())
            for _ in range(5):
                got += self.link.poll(0.02)
                if any(isinstance(t, tm.LocalPosition) and t.altitude_m == self.sentinel_alt
                       for t in got):
                    return got
        raise AssertionError(f"sentinel never decoded; counters {self.link.counters()}")


@pytest.fixture(scope="module")
def udp_autopilot() -> Iterator[UdpAutopilot]:
    ap = UdpAutopilot()
    try:
        yield ap
    finally:
        ap.close()


_GOOD = [
    pack(dialect.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3), sysid=SYSID),
    pack(dialect.MAVLink_attitude_message(5, 0.1, -0.1, 1.0, 0.0, 0.0, 0.0), sysid=SYSID),
    pack(dialect.MAVLink_statustext_message(6, b"PreArm: fuzz", 0, 0), sysid=SYSID),
]


def _hostile_chunk(kind: int, rng: random.Random) -> tuple[bytes, int]:
    """One piece of hostile input and how many frames in it must be dropped as non-finite."""
    if kind == 0:  # random bytes with MAVLink start markers sprinkled in
        b = bytearray(rng.randbytes(rng.randrange(1, 300)))
        for _ in range(rng.randrange(4)):
            b[rng.randrange(len(b))] = rng.choice((0xFD, 0xFE))
        return bytes(b), 0
    if kind == 1:  # torn genuine frames, concatenated
        return b"".join(f[: rng.randrange(1, len(f))] for f in rng.choices(_GOOD, k=3)), 0
    if kind == 2:  # CRC-valid frames, random payload, decoded ids, v1 and v2, any sysid
        mid = rng.choice(DECODED_IDS)
        sysid = rng.choice((SYSID, rng.randrange(256)))
        return crc_frame(mid, rng.randbytes(rng.randrange(1, 256)), sysid=sysid,
                         compid=rng.randrange(256), seq=rng.randrange(256),
                         v1=rng.random() < 0.4), 0
    if kind == 3:  # field-aware decoded message, NaN/inf forced in a float the decoder reads
        mid = rng.choice(sorted(DECODED_FLOATS))
        msg = random_message(mid, rng, nasty_p=0.1,
                             **{rng.choice(DECODED_FLOATS[mid]): rng.choice(
                                 (math.nan, math.inf, -math.inf))})
        return pack(msg, sysid=SYSID, compid=1, v1=rng.random() < 0.4), 1
    if kind == 4:  # bad CRC on a decoded id
        return crc_frame(tm.MSG_ID_LOCAL_POSITION_NED, rng.randbytes(28), sysid=SYSID,
                         crc_ok=False), 0
    # genuine frames back to back
    return b"".join(rng.choices(_GOOD, k=rng.randrange(1, 4))), 0


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(st.integers(0, 5), min_size=1, max_size=12), st.integers(0, 2**32 - 1),
       st.booleans())
def test_vehicle_link_over_udp_survives_hostile_datagrams_and_keeps_decoding(
    udp_autopilot: UdpAutopilot, kinds: list[int], seed: int, one_datagram: bool
) -> None:
    rng = random.Random(seed)
    ap = udp_autopilot
    link = ap.link
    before = link.counters()
    dropped_before = link.rx_dropped()
    pieces = [_hostile_chunk(k, rng) for k in kinds]
    nan_frames = sum(n for _, n in pieces)
    if one_datagram:
        ap.send(b"".join(p for p, _ in pieces))
    else:
        for p, _ in pieces:
            ap.send(p)
    ap.sentinel_alt = rng.randrange(4, 400) / 8  # exact in float32
    got = ap.drain_until_sentinel()  # never raises out of drain/poll; the sentinel gets in
    after = link.counters()
    # NaN/inf never became the vehicle state, and the newest genuine position did
    assert all(_finite_position(t) for t in got if isinstance(t, tm.LocalPosition))
    pos = link.last_position
    assert pos is not None and _finite_position(pos) and pos.altitude_m == ap.sentinel_alt
    assert link.position_age_s() < 1.0
    assert after["rejected_nonfinite"] - before["rejected_nonfinite"] >= nan_frames
    if any(k in (0, 1, 3, 4) for k in kinds):  # something in there had to be refused
        assert (link.rx_dropped() > dropped_before
                or after["bytes_discarded"] > before["bytes_discarded"])
    for k, v in after.items():
        assert v >= before[k], k  # counters only grow
