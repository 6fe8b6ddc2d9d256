"""MAVLink 2 message signing: key loading, timestamp persistence, and a verifier that checks
the signature *before* it touches any stream timestamp.

pymavlink 2.4.x (``MAVLink.check_signature``) stores the frame's timestamp for its
(link_id, sysid, compid) stream first and compares the signature afterwards, so a single
forged frame carrying a far-future timestamp makes every later genuine frame look like a
replay.  :class:`SignatureVerifier` checks, in this order: signed at all → signature (SHA-256
over key + frame without the 6 signature bytes) → timestamp strictly increasing per stream,
and not older than one minute for a stream seen for the first time (MAVLink signing spec) →
only then records the timestamp.  The link never sets a key on pymavlink's decoder.

Keys come from a file (32 raw bytes, or 64 hex digits), never from the command line; the key
is never logged (``SigningKey.__repr__`` hides it).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import stat
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from swarm_service.durable import write_all_fd
from swarm_service.mavlink.errors import SigningError
from swarm_service.mavlink.framing import RawFrame

KEY_LEN = 32
#: Signing timestamps count 10 µs units since 2015-01-01T00:00:00Z.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
TIMESTAMP_UNITS_PER_S = 100_000
#: A new stream may start at most one minute behind our timestamp.
NEW_STREAM_MAX_AGE = 60 * TIMESTAMP_UNITS_PER_S
_MAX_TIMESTAMP = (1 << 48) - 1


def timestamp_from_unix(unix_s: float) -> int:
    """Signing timestamp for a UNIX time [s]."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def wall_clock_timestamp() -> int:
    """Signing timestamp now, from the system's wall clock."""
    return timestamp_from_unix(time.time())


@dataclass(frozen=True)
class SigningKey:
    """A 32-byte shared secret.  ``repr`` never shows it."""

    secret: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if len(self.secret) != KEY_LEN:
            raise SigningError(f"signing key must be {KEY_LEN} bytes, got {len(self.secret)}")


def load_key(path: str | os.PathLike[str], *, require_private: bool = True) -> SigningKey:
    """Read a key file: exactly 32 raw bytes, or 64 hex digits (surrounding whitespace ok).

    With ``require_private`` the file must not be readable by group or others (like ssh).
    """
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key file {str(p)!r}: cannot read: {exc.strerror}") from exc
    if require_private and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningError(
            f"signing key file {str(p)!r} is accessible by group/others "
            f"(mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it"
        )
    if len(data) == KEY_LEN:
        return SigningKey(data)
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return SigningKey(bytes.fromhex(text.decode("ascii")))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningError(
        f"signing key file {str(p)!r}: expected {KEY_LEN} raw bytes or {2 * KEY_LEN} hex "
        f"digits, found {len(data)} bytes"
    )


def signature_of(key: SigningKey, frame_without_signature: bytes) -> bytes:
    """The 6-byte MAVLink 2 signature: SHA-256(key ‖ header…timestamp)[:6]."""
    return hashlib.sha256(key.secret + frame_without_signature).digest()[:6]


@dataclass
class VerifierCounters:
    accepted: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale_new_stream: int = 0


class SignatureVerifier:
    """Frame filter for :class:`~swarm_service.mavlink.framing.FrameDecoder`.

    ``now_timestamp`` gives the local signing timestamp (wall clock); the verifier's
    ``timestamp`` is the max of that and every accepted frame's timestamp.
    ``accept_unsigned`` may let specific unsigned frames through (e.g. RADIO_STATUS from a
    local radio); by default every unsigned frame is rejected.
    """

    def __init__(
        self,
        key: SigningKey,
        *,
        now_timestamp: Callable[[], int] = wall_clock_timestamp,
        accept_unsigned: Callable[[RawFrame], bool] | None = None,
    ) -> None:
        self._key = key
        self._now = now_timestamp
        self._accept_unsigned = accept_unsigned
        self.timestamp = 0
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counters = VerifierCounters()

    def __call__(self, frame: RawFrame) -> bool:
        c = self.counters
        if not frame.signed:
            if self._accept_unsigned is not None and self._accept_unsigned(frame):
                c.accepted += 1
                return True
            c.unsigned += 1
            return False
        expected = signature_of(self._key, frame.data[:-6])
        if not hmac.compare_digest(expected, frame.data[-6:]):
            c.bad_signature += 1
            return False  # no state touched: a forged frame cannot move any timestamp
        ts = frame.signing_timestamp
        link_id = frame.link_id
        assert ts is not None and link_id is not None  # signed frames carry both
        self.timestamp = max(self.timestamp, self._now())
        stream = (link_id, frame.sysid, frame.compid)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                c.replayed += 1
                return False
        elif ts + NEW_STREAM_MAX_AGE < self.timestamp:
            c.stale_new_stream += 1
            return False
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        c.accepted += 1
        return True


class TimestampStore:
    """Persists the outgoing signing timestamp so a restart never reuses old timestamps.

    The file holds one decimal integer; it is replaced atomically (write every byte, fsync,
    read back, rename), so a full disk can never leave a torn, *smaller* number in place (a
    restart would reuse timestamps): a failed save raises ``OSError`` and leaves the previous
    file untouched.  A missing file reads as 0; a corrupt one raises :class:`SigningError`.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> int:
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise SigningError(f"signing timestamp file {str(self.path)!r}: {exc}") from exc
        if not text.isdigit() or int(text) > _MAX_TIMESTAMP:
            raise SigningError(
                f"signing timestamp file {str(self.path)!r}: not a 48-bit integer: {text[:20]!r}"
            )
        return int(text)

    def save(self, timestamp: int) -> None:
        if not 0 <= timestamp <= _MAX_TIMESTAMP:
            raise SigningError(f"signing timestamp {timestamp} is outside 0..2^48-1")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".sigts.", dir=self.path.parent)
        try:
            try:
                write_all_fd(fd, f"{timestamp}\n".encode("ascii"), tmp)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise


#: Unsigned frames accepted even with signing on, as ArduPilot and MAVProxy do: RADIO_STATUS
#: (109) and RADIO (166) come from telemetry radios, which cannot sign.  The link acts on
#: neither; accepting them only keeps them out of the rejection counters.
UNSIGNED_OK_MSGIDS = frozenset({109, 166})


def radio_status_only(frame: RawFrame) -> bool:
    """``accept_unsigned`` policy of a signed link: only the radios' own messages."""
    return frame.msgid in UNSIGNED_OK_MSGIDS


@dataclass(frozen=True)
class SigningConfig:
    """Signing for one link: key, our link id, and where the outgoing timestamp persists.

    ``require_signed_telemetry``: drop every unsigned incoming frame except RADIO_STATUS /
    RADIO (the default); False accepts every unsigned frame (debugging a set-up only).
    """

    key: SigningKey
    link_id: int = 0
    timestamp_store: TimestampStore | None = None
    require_signed_telemetry: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.link_id <= 255:
            raise SigningError(f"signing link_id must be 0..255, got {self.link_id}")


def initial_outgoing_timestamp(config: SigningConfig, now_timestamp: int) -> int:
    """First outgoing timestamp: after both the wall clock and the last persisted value."""
    stored = config.timestamp_store.load() if config.timestamp_store is not None else 0
    return max(now_timestamp, stored + 1)


#: How far ahead of the timestamp in use the store is written (30 s of signing time, the
#: period ArduPilot saves its own timestamp at).  See :class:`OutgoingTimestamps`.
RESERVE_AHEAD = 30 * TIMESTAMP_UNITS_PER_S


class OutgoingTimestamps:
    """Timestamps for our signed frames: strictly increasing, never behind the wall clock,
    and never reused after a restart, even one after a crash on a machine without an RTC.

    The store holds a *reservation*: a value above every timestamp sent so far.  Whenever
    the next timestamp would reach it, a new reservation ``ts + RESERVE_AHEAD`` is written
    first (so at most once per 30 s of signing time: the spec asks for at least once a
    minute).  A restart starts at ``max(wall clock, stored + 1)``; after a clean
    :meth:`close` the stored value is exactly the last timestamp used.  A failed write is
    counted in ``save_errors`` and never stops the link (the controller keeps flying); the
    next frame tries again.
    """

    def __init__(
        self,
        store: TimestampStore | None,
        now_timestamp: Callable[[], int] = wall_clock_timestamp,
        reserve_ahead: int = RESERVE_AHEAD,
    ) -> None:
        self._store = store
        self._now = now_timestamp
        self._reserve_ahead = reserve_ahead
        stored = store.load() if store is not None else 0  # a corrupt file raises here
        self._reserved = stored
        self.last = max(now_timestamp(), stored + 1) - 1
        """The last timestamp handed out (or the start point minus one)."""
        self.save_errors = 0
        self.saves = 0

    def next(self, floor: int = 0) -> int:
        """The timestamp for the next frame: above the last one, the wall clock and
        ``floor`` (the highest correctly signed timestamp received, per the spec)."""
        ts = max(self.last + 1, self._now(), floor)
        if ts > _MAX_TIMESTAMP:
            raise SigningError("signing timestamp exhausted (2^48 units)")
        if self._store is not None and ts >= self._reserved:
            self._save(min(ts + self._reserve_ahead, _MAX_TIMESTAMP))
        self.last = ts
        return ts

    def _save(self, value: int) -> None:
        assert self._store is not None
        try:
            self._store.save(value)
        except (OSError, SigningError):
            self.save_errors += 1
            return
        self._reserved = value
        self.saves += 1

    def close(self) -> None:
        """Persist exactly the last timestamp used (a clean stop needs no reservation)."""
        if self._store is not None:
            self._save(self.last)
