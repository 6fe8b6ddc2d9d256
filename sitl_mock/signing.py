"""MAVLink 2 signing of one simulated vehicle, as ArduPilot does it where a client can tell.

* One 32-byte key for every link of the vehicle, from a key file (32 raw bytes or 64 hex
  digits, not readable by group/others) -- never from the command line, never a parameter
  (the MAVLink spec forbids exposing the key through parameters or logs).
* Incoming: only correctly signed MAVLink 2 frames are accepted.  Order matters: the
  signature is compared *first*; only a genuine frame may then be checked against, and
  update, the timestamp of its stream ``(link_id, sysid, compid)`` (strictly increasing; a
  stream seen for the first time may be at most one minute behind our timestamp).  The
  stream table is shared by all links of the vehicle, like ArduPilot's ``signing_streams``.
  (pymavlink 2.4.x updates the stream before comparing the signature, so a single forged
  frame with a far-future timestamp would lock the genuine sender out; hence our own check
  and no key on the pymavlink parser.)
* Outgoing: every frame is MAVLink 2 and signed with the link's id (TCP 0, UDP 1, as
  ArduPilot uses the channel number) and a timestamp that is strictly increasing, never
  behind the wall clock and never behind the newest genuine incoming timestamp.
* With a state directory the timestamp is saved every ``SAVE_PERIOD_S`` and at close, and a
  restart starts one minute past the saved value (ArduPilot's ``load_signing_key``), so no
  timestamp is reused after a crash either.
* SETUP_SIGNING is never acted on (the spec accepts it only over a secure channel, and the
  mock has none): it is counted, its key bytes are never logged, and nothing is forwarded.

This module does not import ``swarm_service``: the agent's signing is tested against an
independent implementation.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import stat
import struct
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as apm

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1_420_070_400
UNITS_PER_S = 100_000
"""Signing timestamps count 10 µs units since 2015-01-01T00:00:00Z."""
NEW_STREAM_MAX_AGE = 60 * UNITS_PER_S
RESTART_AHEAD = 60 * UNITS_PER_S
SAVE_PERIOD_S = 10.0
SIGNATURE_LEN = 13
MAX_TIMESTAMP = (1 << 48) - 1
IFLAG_SIGNED = 0x01
MAGIC_V2 = 0xFD


class SigningSetupError(ValueError):
    """A key or timestamp file the mock cannot use (the server turns it into ConfigError)."""


def load_key_file(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte key in ``path``: 32 raw bytes, or 64 hex digits (whitespace ignored).

    Refused when group or others may access the file (``chmod 600`` it), like ssh.
    """
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as e:
        raise SigningSetupError(f"signing key file {str(p)!r}: cannot read: {e.strerror}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningSetupError(
            f"signing key file {str(p)!r} is accessible by group/others "
            f"(mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it"
        )
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        with contextlib.suppress(UnicodeDecodeError, ValueError):
            return bytes.fromhex(text.decode("ascii"))
    raise SigningSetupError(
        f"signing key file {str(p)!r}: expected {KEY_LEN} raw bytes or {2 * KEY_LEN} hex "
        f"digits, found {len(data)} bytes"
    )


def timestamp_from_unix(unix_s: float) -> int:
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * UNITS_PER_S))


def signature(key: bytes, frame_without_signature: bytes) -> bytes:
    """SHA-256(key ‖ header ‖ payload ‖ CRC ‖ link id ‖ timestamp), first 6 bytes."""
    return hashlib.sha256(key + frame_without_signature).digest()[:6]


def sign_frame(frame: bytes, crc_extra: int, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign an unsigned MAVLink 2 frame: set the signed flag, redo the CRC (it covers the
    flags), append link id, timestamp and signature."""
    if len(frame) < 12 or frame[0] != MAGIC_V2 or frame[2] & IFLAG_SIGNED:
        raise ValueError("sign_frame needs one unsigned MAVLink 2 frame")
    body = bytearray(frame[:-2])
    body[2] |= IFLAG_SIGNED
    crc = apm.x25crc(bytes(body[1:]) + bytes((crc_extra,))).crc
    body += struct.pack("<H", crc)
    body += bytes((link_id,)) + timestamp.to_bytes(6, "little")
    body += signature(key, bytes(body))
    return bytes(body)


@dataclass
class SigningStats:
    """What the verifier did with incoming frames (monotonic counters)."""

    accepted: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale_new_stream: int = 0
    signed_tx: int = 0
    timestamp_save_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def rejected(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.stale_new_stream


class VehicleSigning:
    """Signing state of one vehicle (shared by its links). ``wall_clock`` is UNIX seconds."""

    def __init__(
        self,
        key: bytes,
        *,
        wall_clock: Callable[[], float] = time.time,
        timestamp_path: Path | None = None,
    ) -> None:
        if len(key) != KEY_LEN:
            raise SigningSetupError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
        self._key = key
        self._wall = wall_clock
        self.timestamp_path = timestamp_path
        self.streams: dict[tuple[int, int, int], int] = {}
        self.stats = SigningStats()
        stored = self._load()
        self.timestamp = max(self.now(), stored + RESTART_AHEAD if stored else 0)
        """Our timestamp: the last one sent, or the newest genuine one received if higher."""
        self._last_save_s = -1e18
        self._saved = stored

    def __repr__(self) -> str:  # never show the key
        return f"VehicleSigning(timestamp={self.timestamp}, streams={len(self.streams)})"

    def now(self) -> int:
        return timestamp_from_unix(self._wall())

    # ------------------------------------------------------------------ incoming
    def check(self, frame: bytes) -> bool:
        """Accept a complete, CRC-valid frame?  Signature first, then the stream timestamp."""
        st = self.stats
        if len(frame) < 10 + SIGNATURE_LEN or frame[0] != MAGIC_V2 or not frame[2] & IFLAG_SIGNED:
            st.unsigned += 1
            return False
        if not hmac.compare_digest(signature(self._key, frame[:-6]), frame[-6:]):
            st.bad_signature += 1
            return False  # nothing touched: a forged frame moves no timestamp
        link_id = frame[-SIGNATURE_LEN]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        self.timestamp = max(self.timestamp, self.now())
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                st.replayed += 1
                return False
        elif ts + NEW_STREAM_MAX_AGE < self.timestamp:
            st.stale_new_stream += 1
            return False
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        st.accepted += 1
        return True

    # ------------------------------------------------------------------ outgoing
    def sign(self, frame: bytes, crc_extra: int, link_id: int) -> bytes:
        ts = min(max(self.timestamp + 1, self.now()), MAX_TIMESTAMP)
        self.timestamp = ts
        self.stats.signed_tx += 1
        return sign_frame(frame, crc_extra, self._key, link_id, ts)

    # ------------------------------------------------------------------ persistence
    def _load(self) -> int:
        if self.timestamp_path is None:
            return 0
        try:
            text = self.timestamp_path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as e:
            raise SigningSetupError(f"signing timestamp file {self.timestamp_path}: {e}") from None
        if not text.isdigit() or int(text) > MAX_TIMESTAMP:
            raise SigningSetupError(
                f"signing timestamp file {self.timestamp_path}: not a 48-bit integer"
            )
        return int(text)

    def save(self) -> None:
        """Write the timestamp (atomically); failures are counted, never raised."""
        path = self.timestamp_path
        if path is None or self.timestamp == self._saved:
            return
        value = self.timestamp
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".sigts.", dir=path.parent)
            try:
                with os.fdopen(fd, "w", encoding="ascii") as fh:
                    fh.write(f"{value}\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        except OSError:
            self.stats.timestamp_save_errors += 1
            return
        self._saved = value

    def save_if_due(self, now_s: float) -> None:
        """Save at most every ``SAVE_PERIOD_S`` of ``now_s`` (any monotonic seconds)."""
        if now_s - self._last_save_s >= SAVE_PERIOD_S:
            self._last_save_s = now_s
            self.save()
