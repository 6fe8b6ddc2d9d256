"""Robust MAVLink frame scanning and decoding for ``drain()``.

pymavlink's own parser, on a CRC failure, discards the whole candidate frame (so a stray
``0xFD`` in line noise can swallow the genuine frames behind it) and, with a signing key set,
updates the stream timestamp before checking the signature.  We therefore split the frames out
ourselves: find a start byte, check the header against the dialect (known message id, payload
no longer than that message, no unknown incompat flags), check CRC with CRC_EXTRA, and on any
failure skip one byte and rescan.  Only CRC-valid frames reach (optional) signature
verification and then pymavlink's ``decode``.  Nothing here raises on bad input: every
rejection is counted in :class:`FrameCounters`.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink.errors import TelemetryImplausible, TelemetryRejected
from swarm_service.mavlink.telemetry import Telemetry, decode

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_BUFFER = 64 * 1024


@dataclass
class FrameCounters:
    """What the scanner and decoder saw; monotonically increasing."""

    bytes_received: int = 0
    frames_ok: int = 0
    bytes_discarded: int = 0
    """Bytes skipped while looking for a frame start (line noise, torn frames)."""
    crc_errors: int = 0
    unknown_msgid: int = 0
    """Candidate headers with a message id the dialect does not know (skipped)."""
    bad_header: int = 0
    """Known id but impossible length or unknown incompat flags (skipped)."""
    decode_errors: int = 0
    """CRC-valid frames pymavlink could not unpack."""
    rejected_nonfinite: int = 0
    """Decoded telemetry dropped for NaN/inf values or untrustworthy fields."""
    rejected_implausible: int = 0
    """Decoded LOCAL_POSITION_NED dropped for a finite but impossible position or speed."""
    signature_rejected: int = 0
    """Frames dropped by signing: unsigned, bad signature, replayed or stale timestamp."""
    overflow_bytes: int = 0
    """Bytes dropped because the receive buffer exceeded its bound."""

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class RawFrame:
    """One CRC-valid frame, bytes exactly as received."""

    data: bytes
    version: int
    msgid: int
    sysid: int
    compid: int
    seq: int
    signed: bool

    @property
    def link_id(self) -> int | None:
        """Signing link id (MAVLink 2 signed frames only)."""
        return self.data[-SIGNATURE_LEN] if self.signed else None

    @property
    def signing_timestamp(self) -> int | None:
        """Signing timestamp [10 µs since 2015-01-01 UTC] (signed frames only)."""
        if not self.signed:
            return None
        ts: int = int.from_bytes(self.data[-12:-6], "little")
        return ts


def _crc_ok(buf: bytes | bytearray, start: int, header_len: int, plen: int, extra: int) -> bool:
    body = bytes(buf[start + 1 : start + header_len + plen]) + bytes((extra,))
    expected = dialect.x25crc(body).crc
    got = buf[start + header_len + plen] | (buf[start + header_len + plen + 1] << 8)
    return bool(expected == got)


class FrameScanner:
    """Splits a byte stream (or datagrams) into CRC-valid :class:`RawFrame` values."""

    def __init__(self, counters: FrameCounters | None = None, max_buffer: int = MAX_BUFFER):
        self.counters = counters if counters is not None else FrameCounters()
        self._buf = bytearray()
        self._max_buffer = max_buffer

    def feed(self, data: bytes) -> None:
        self.counters.bytes_received += len(data)
        self._buf.extend(data)
        excess = len(self._buf) - self._max_buffer
        if excess > 0:
            del self._buf[:excess]
            self.counters.overflow_bytes += excess

    def reset(self) -> None:
        """Forget buffered bytes (after a reconnect, a torn frame must not join new bytes)."""
        self._buf.clear()

    def frames(self) -> Iterator[RawFrame]:
        """Yield every complete, valid frame buffered so far; keeps an incomplete tail."""
        buf = self._buf
        i = 0
        c = self.counters
        try:
            while True:
                start = _next_magic(buf, i)
                if start < 0:
                    c.bytes_discarded += len(buf) - i
                    i = len(buf)
                    return
                c.bytes_discarded += start - i
                i = start
                avail = len(buf) - i
                v2 = buf[i] == MAGIC_V2
                header_len = HEADER_LEN_V2 if v2 else HEADER_LEN_V1
                if avail < header_len:
                    return
                plen = buf[i + 1]
                if v2:
                    incompat = buf[i + 2]
                    msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                    sysid, compid, seq = buf[i + 5], buf[i + 6], buf[i + 4]
                else:
                    incompat = 0
                    msgid = buf[i + 5]
                    sysid, compid, seq = buf[i + 3], buf[i + 4], buf[i + 2]
                msgtype = dialect.mavlink_map.get(msgid)
                if msgtype is None:
                    c.unknown_msgid += 1
                    c.bytes_discarded += 1
                    i += 1
                    continue
                full_len = msgtype.unpacker.size
                # Extensions are never sent in MAVLink 1 and MAVLink 2 trims trailing zeros, so
                # a payload may be shorter than the full struct but never longer.
                if (incompat & ~IFLAG_SIGNED) or plen > full_len:
                    c.bad_header += 1
                    c.bytes_discarded += 1
                    i += 1
                    continue
                signed = bool(incompat & IFLAG_SIGNED)
                total = header_len + plen + 2 + (SIGNATURE_LEN if signed else 0)
                if avail < total:
                    return
                if not _crc_ok(buf, i, header_len, plen, msgtype.crc_extra):
                    c.crc_errors += 1
                    c.bytes_discarded += 1
                    i += 1
                    continue
                data = bytes(buf[i : i + total])
                i += total
                yield RawFrame(data, 2 if v2 else 1, msgid, sysid, compid, seq, signed)
        finally:
            del buf[:i]


def _next_magic(buf: bytearray, start: int) -> int:
    a = buf.find(MAGIC_V2, start)
    b = buf.find(MAGIC_V1, start)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


FrameFilter = Callable[[RawFrame], bool]


class FrameDecoder:
    """Bytes in, typed telemetry out; never raises on bad input, counts what it drops.

    ``accept`` (e.g. a :class:`~swarm_service.mavlink.signing.SignatureVerifier`) sees each
    CRC-valid frame before pymavlink decodes it; frames it refuses are counted in
    ``signature_rejected``.  ``on_message`` receives every decoded pymavlink message (also
    the ones that are not telemetry) for callers that need raw access.
    """

    def __init__(self, accept: FrameFilter | None = None) -> None:
        self.counters = FrameCounters()
        self.scanner = FrameScanner(self.counters)
        self.accept = accept
        # Decoder only: no signing key is ever set here, so pymavlink's own (timestamp-first)
        # signature check never runs.
        self._mav = dialect.MAVLink(None, 0, 0)

    def feed(self, data: bytes) -> list[tuple[RawFrame, Telemetry | None]]:
        """Feed bytes; return each accepted frame with its telemetry (``None`` if not ours)."""
        self.scanner.feed(data)
        out: list[tuple[RawFrame, Telemetry | None]] = []
        for frame in self.scanner.frames():
            if self.accept is not None and not self.accept(frame):
                self.counters.signature_rejected += 1
                continue
            try:
                msg = self._mav.decode(bytearray(frame.data))
            except (dialect.MAVError, struct.error, ValueError, TypeError, IndexError):
                self.counters.decode_errors += 1
                continue
            try:
                telemetry = decode(msg)
            except TelemetryImplausible:
                self.counters.rejected_implausible += 1
                continue
            except TelemetryRejected:
                self.counters.rejected_nonfinite += 1
                continue
            self.counters.frames_ok += 1
            out.append((frame, telemetry))
        return out

    def reset(self) -> None:
        self.scanner.reset()
