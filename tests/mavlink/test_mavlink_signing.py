"""Signing: key files, timestamp persistence, and verification order (signature first)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink.errors import SigningError
from swarm_service.mavlink.framing import FrameScanner, RawFrame
from swarm_service.mavlink.signing import (
    NEW_STREAM_MAX_AGE,
    RESERVE_AHEAD,
    OutgoingTimestamps,
    SignatureVerifier,
    SigningKey,
    TimestampStore,
    load_key,
    timestamp_from_unix,
)

KEY = SigningKey(bytes(range(32)))
OTHER = SigningKey(bytes(range(1, 33)))
NOW = timestamp_from_unix(1_750_000_000.0)


def _signed(key: SigningKey | None, timestamp: int, sysid: int = 1, link_id: int = 0) -> RawFrame:
    mav = dialect.MAVLink(None, sysid, 1)
    if key is not None:
        mav.signing.secret_key = key.secret
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp
    raw = dialect.MAVLink_heartbeat_message(2, 3, 1, 4, 3, 3).pack(mav)
    scanner = FrameScanner()
    scanner.feed(raw)
    (frame,) = list(scanner.frames())
    return frame


def _verifier() -> SignatureVerifier:
    return SignatureVerifier(KEY, now_timestamp=lambda: NOW)


def test_genuine_signed_frame_is_accepted_and_sets_the_stream_timestamp() -> None:
    v = _verifier()
    assert v(_signed(KEY, NOW + 5))
    assert v.streams[(0, 1, 1)] == NOW + 5
    assert v.counters.accepted == 1


def test_forged_far_future_frame_does_not_lock_out_the_next_genuine_frame() -> None:
    v = _verifier()
    assert v(_signed(KEY, NOW))
    forged = _signed(OTHER, NOW + 10**12)  # wrong key, far-future timestamp
    assert not v(forged)
    assert v.streams[(0, 1, 1)] == NOW  # untouched
    assert v(_signed(KEY, NOW + 1))
    assert v.counters.bad_signature == 1


def test_forged_frame_on_a_new_stream_does_not_create_that_stream() -> None:
    v = _verifier()
    assert not v(_signed(OTHER, NOW + 10**12, sysid=2))
    assert (0, 2, 1) not in v.streams
    assert v(_signed(KEY, NOW, sysid=2))


def test_replayed_and_repeated_timestamps_are_rejected() -> None:
    v = _verifier()
    frame = _signed(KEY, NOW + 100)
    assert v(frame)
    assert not v(frame)
    assert not v(_signed(KEY, NOW + 99))
    assert v.counters.replayed == 2


def test_new_stream_older_than_one_minute_is_rejected() -> None:
    v = _verifier()
    assert not v(_signed(KEY, NOW - NEW_STREAM_MAX_AGE - 1))
    assert v.counters.stale_new_stream == 1
    assert v(_signed(KEY, NOW - NEW_STREAM_MAX_AGE + 100))


def test_unsigned_frames_are_rejected_unless_allowed() -> None:
    assert not _verifier()(_signed(None, 0))
    lenient = SignatureVerifier(KEY, now_timestamp=lambda: NOW, accept_unsigned=lambda f: True)
    assert lenient(_signed(None, 0))


def test_streams_are_separate_per_link_id() -> None:
    v = _verifier()
    assert v(_signed(KEY, NOW + 10, link_id=0))
    assert v(_signed(KEY, NOW + 5, link_id=1))


def test_key_file_raw_or_hex_is_loaded_and_bad_files_are_named(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY.secret)
    raw.chmod(0o600)
    assert load_key(raw) == KEY
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.secret.hex() + "\n")
    hexed.chmod(0o600)
    assert load_key(hexed) == KEY
    short = tmp_path / "short.key"
    short.write_bytes(b"x" * 31)
    short.chmod(0o600)
    with pytest.raises(SigningError, match=r"short\.key"):
        load_key(short)
    with pytest.raises(SigningError, match="cannot read"):
        load_key(tmp_path / "missing.key")
    raw.chmod(0o644)
    with pytest.raises(SigningError, match="chmod 600"):
        load_key(raw)
    assert load_key(raw, require_private=False) == KEY


def test_key_never_appears_in_repr() -> None:
    assert KEY.secret.hex() not in repr(KEY)
    assert repr(KEY.secret) not in repr(KEY)


def test_timestamp_store_round_trips_atomically_and_rejects_corruption(tmp_path: Path) -> None:
    store = TimestampStore(tmp_path / "state" / "sigts")
    assert store.load() == 0
    store.save(NOW)
    assert store.load() == NOW
    assert [p.name for p in store.path.parent.iterdir()] == ["sigts"]  # no temp files left
    store.path.write_text("12x\n")
    with pytest.raises(SigningError, match="48-bit"):
        store.load()
    with pytest.raises(SigningError):
        store.save(-1)


def test_outgoing_timestamps_increase_follow_the_wall_clock_and_the_floor(tmp_path: Path) -> None:
    wall = [NOW]
    out = OutgoingTimestamps(None, lambda: wall[0])
    a, b = out.next(), out.next()
    assert (a, b) == (NOW, NOW + 1)  # same wall clock: still strictly increasing
    wall[0] += 500
    assert out.next() == NOW + 500  # an idle link catches up with the wall clock
    assert out.next(floor=NOW + 10**6) == NOW + 10**6  # newest genuine incoming timestamp
    wall[0] -= 10**6  # the clock steps back: timestamps do not
    assert out.next() == NOW + 10**6 + 1


def test_store_holds_a_reservation_above_every_timestamp_sent_so_a_crash_reuses_none(
    tmp_path: Path,
) -> None:
    store = TimestampStore(tmp_path / "sigts")
    wall = [NOW]
    out = OutgoingTimestamps(store, lambda: wall[0])
    sent = [out.next() for _ in range(100)]
    assert store.load() == NOW + RESERVE_AHEAD and out.saves == 1  # one write, not 100
    wall[0] += RESERVE_AHEAD  # 30 s later the reservation is renewed before it is reached
    sent.append(out.next())
    assert out.saves == 2 and store.load() > max(sent)
    # crash (no close), reboot with the clock an hour behind: continues above everything
    rebooted = OutgoingTimestamps(store, lambda: NOW - 3600 * 100_000)
    assert rebooted.next() > max(sent)


def test_clean_close_stores_the_last_timestamp_and_restart_continues_just_above(
    tmp_path: Path,
) -> None:
    store = TimestampStore(tmp_path / "sigts")
    out = OutgoingTimestamps(store, lambda: NOW)
    last = [out.next() for _ in range(3)][-1]
    out.close()
    assert store.load() == last
    assert OutgoingTimestamps(store, lambda: NOW - 10**6).next() == last + 1


def test_failed_timestamp_writes_are_counted_and_do_not_stop_the_link(tmp_path: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    out = OutgoingTimestamps(TimestampStore(state / "sigts"), lambda: NOW)
    state.rmdir()
    state.write_text("x")  # the state directory is gone (replaced by a file): writes fail
    assert out.next() == NOW and out.next() == NOW + 1
    assert out.save_errors == 2 and out.saves == 0
