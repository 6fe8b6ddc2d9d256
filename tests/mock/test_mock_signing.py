"""sitl_mock with MAVLink 2 signing: real TCP to an in-process server (and one subprocess).

Frames are built with pymavlink's own encoder (so what we call "genuine" is what pymavlink,
MAVProxy and ArduPilot produce) and replies are checked with an independent verifier.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.signing import (
    NEW_STREAM_MAX_AGE,
    RESTART_AHEAD,
    UNITS_PER_S,
    SigningSetupError,
    VehicleSigning,
    load_key_file,
    sign_frame,
    timestamp_from_unix,
)
from swarm_service.mavlink.framing import FrameScanner
from swarm_service.mavlink.signing import SignatureVerifier, SigningKey

KEY = bytes(range(100, 132))
OTHER = bytes(range(1, 33))
PROTOCOL_VERSION = apm.MAV_CMD_REQUEST_PROTOCOL_VERSION  # harmless: always UNSUPPORTED


def key_file(tmp_path: Path, key: bytes = KEY, mode: int = 0o600, name: str = "k") -> Path:
    p = tmp_path / name
    p.write_bytes(key)
    p.chmod(mode)
    return p


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def now_ts() -> int:
    return timestamp_from_unix(time.time())


class RawClient:
    """One TCP connection; every frame is packed with the key, link id and timestamp given."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sysid, self.compid = sysid, compid
        self.scanner = FrameScanner()
        self.seq = 0

    def close(self) -> None:
        self.sock.close()

    def pack(
        self,
        msg: Any,
        key: bytes | None,
        timestamp: int = 0,
        link_id: int = 0,
        compid: int | None = None,
    ) -> bytes:
        mav = apm.MAVLink(None, self.sysid, self.compid if compid is None else compid)
        mav.seq = self.seq
        self.seq = (self.seq + 1) % 256
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = link_id
            mav.signing.timestamp = timestamp
        return bytes(msg.pack(mav))

    def command(self, cmd: int, key: bytes | None, timestamp: int = 0, **kw: Any) -> bytes:
        return self.pack(apm.MAVLink_command_long_message(1, 1, cmd, 0, 0, 0, 0, 0, 0, 0, 0),
                         key, timestamp, **kw)

    def send(self, *frames: bytes) -> None:
        self.sock.sendall(b"".join(frames))

    def frames_until_ack(self, cmd: int, timeout: float = 5.0) -> list[Any]:
        """Every frame up to and including the COMMAND_ACK for ``cmd`` (raises on timeout)."""
        end = time.monotonic() + timeout
        got: list[Any] = []
        decoder = apm.MAVLink(None, 0, 0)
        while time.monotonic() < end:
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                break
            self.scanner.feed(data)
            for f in self.scanner.frames():
                m = decoder.decode(bytearray(f.data))
                got.append((f, m))
                if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    return got
        raise AssertionError(f"no COMMAND_ACK for {cmd} within {timeout} s")


def acked(frames: list[Any]) -> list[int]:
    return [m.command for _f, m in frames if m.get_type() == "COMMAND_ACK"]


@pytest.fixture
def raw(server: Any) -> Any:
    clients: list[RawClient] = []

    def make(srv: Any, **kw: Any) -> RawClient:
        c = RawClient(srv.cfg.base_port, **kw)
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.close()


def test_signed_commands_are_acted_on_and_every_reply_is_signed_with_the_key(
    server: Any, raw: Any, tmp_path: Path
) -> None:
    srv = server(signing_key_file=key_file(tmp_path))
    c = raw(srv)
    t = now_ts()
    c.send(c.command(PROTOCOL_VERSION, KEY, t))
    frames = c.frames_until_ack(PROTOCOL_VERSION)
    assert acked(frames) == [PROTOCOL_VERSION]
    verifier = SignatureVerifier(SigningKey(KEY))
    assert frames and all(f.version == 2 and f.signed and verifier(f) for f, _m in frames)
    assert {f.link_id for f, _m in frames} == {0}  # TCP is channel 0
    (st,) = srv.signing_stats()
    assert st["accepted"] == 1 and st["unsigned"] == st["bad_signature"] == 0


def test_unsigned_wrong_key_and_replayed_frames_are_dropped_and_counted(
    server: Any, raw: Any, tmp_path: Path
) -> None:
    srv = server(signing_key_file=key_file(tmp_path))
    c = raw(srv)
    t = now_ts()
    genuine = c.command(PROTOCOL_VERSION, KEY, t)
    c.send(genuine)
    c.frames_until_ack(PROTOCOL_VERSION)
    arm = apm.MAV_CMD_COMPONENT_ARM_DISARM
    c.send(
        c.command(arm, None),  # unsigned
        c.command(arm, OTHER, t + 10),  # signed with the wrong key
        genuine,  # the same bytes again: a replay
        c.command(arm, KEY, t - 5),  # genuine signature, timestamp going backwards
        c.command(apm.MAV_CMD_GET_HOME_POSITION, KEY, t + 20),  # marker: acted on
    )
    # one TCP stream, handled in order: an ack for any of the rejected ones would come first
    frames = c.frames_until_ack(apm.MAV_CMD_GET_HOME_POSITION)
    assert acked(frames) == [apm.MAV_CMD_GET_HOME_POSITION]
    assert not srv.instances[0].vehicle.armed
    (st,) = srv.signing_stats()
    assert (st["unsigned"], st["bad_signature"], st["replayed"]) == (1, 1, 2)
    assert st["accepted"] == 2


def test_forged_far_future_frame_does_not_lock_out_the_next_genuine_frame(
    server: Any, raw: Any, tmp_path: Path
) -> None:
    """Regression: pymavlink 2.4.x stores a frame's timestamp before comparing signatures."""
    srv = server(signing_key_file=key_file(tmp_path))
    c = raw(srv)
    t = now_ts()
    first = c.command(PROTOCOL_VERSION, KEY, t)
    forged = c.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, OTHER, t + 10**12)  # same stream
    second = c.command(apm.MAV_CMD_GET_HOME_POSITION, KEY, t + 1)

    # pymavlink's own check (what a key on the parser would do) locks the sender out:
    pym = apm.MAVLink(None, 1, 1)
    pym.signing.secret_key = KEY
    pym.signing.timestamp = t
    pym.decode(bytearray(first))
    with pytest.raises(apm.MAVError, match="signature"):
        pym.decode(bytearray(forged))
    with pytest.raises(apm.MAVError, match="signature"):
        pym.decode(bytearray(second))  # genuine, yet rejected: the bug we must not have

    c.send(first)
    c.frames_until_ack(PROTOCOL_VERSION)
    c.send(forged, second)
    frames = c.frames_until_ack(apm.MAV_CMD_GET_HOME_POSITION)
    assert acked(frames) == [apm.MAV_CMD_GET_HOME_POSITION]
    (st,) = srv.signing_stats()
    assert st["bad_signature"] == 1 and st["accepted"] == 2


def test_a_new_stream_more_than_a_minute_old_is_rejected(
    server: Any, raw: Any, tmp_path: Path
) -> None:
    srv = server(signing_key_file=key_file(tmp_path))
    c = raw(srv)
    t = now_ts()
    c.send(
        c.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, KEY, t - NEW_STREAM_MAX_AGE - UNITS_PER_S),
        c.command(PROTOCOL_VERSION, KEY, t - NEW_STREAM_MAX_AGE + 5 * UNITS_PER_S, compid=191),
    )
    frames = c.frames_until_ack(PROTOCOL_VERSION)
    assert acked(frames) == [PROTOCOL_VERSION]
    (st,) = srv.signing_stats()
    assert st["stale_new_stream"] == 1 and st["accepted"] == 1


def test_setup_signing_is_ignored_counted_and_does_not_change_the_key(
    server: Any, raw: Any, tmp_path: Path
) -> None:
    srv = server(signing_key_file=key_file(tmp_path))
    c = raw(srv)
    t = now_ts()
    setup = apm.MAVLink_setup_signing_message(1, 1, list(OTHER), t)
    c.send(
        c.pack(setup, KEY, t),  # genuinely signed, still not acted on (no secure channel)
        c.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, OTHER, t + 1),  # the "new" key: refused
        c.command(PROTOCOL_VERSION, KEY, t + 2),  # the configured key still works
    )
    frames = c.frames_until_ack(PROTOCOL_VERSION)
    assert acked(frames) == [PROTOCOL_VERSION]
    (st,) = srv.signing_stats()
    assert st["setup_signing_ignored"] == 1 and st["bad_signature"] == 1


def test_unsigned_mock_ignores_setup_signing_too(server: Any, raw: Any) -> None:
    srv = server()
    c = raw(srv)
    c.send(
        c.pack(apm.MAVLink_setup_signing_message(1, 1, list(OTHER), now_ts()), None),
        c.command(PROTOCOL_VERSION, None),
    )
    frames = c.frames_until_ack(PROTOCOL_VERSION)
    assert all(not f.signed for f, _m in frames)  # still unsigned: no key was installed
    assert srv.instances[0].endpoint.setup_signing_ignored == 1
    assert srv.signing_stats() is None


def test_sign_frame_is_byte_identical_to_pymavlink_signing() -> None:
    msg = apm.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3)
    plain = apm.MAVLink(None, 7, 1)
    unsigned = bytes(msg.pack(plain))
    signer = apm.MAVLink(None, 7, 1)
    signer.signing.secret_key = KEY
    signer.signing.sign_outgoing = True
    signer.signing.link_id = 3
    signer.signing.timestamp = 123_456_789
    assert sign_frame(unsigned, msg.crc_extra, KEY, 3, 123_456_789) == bytes(msg.pack(signer))


def test_restart_continues_a_minute_past_the_saved_timestamp_even_with_the_clock_behind(
    tmp_path: Path,
) -> None:
    path = tmp_path / "instance0" / "signing_timestamp"
    wall = [1_750_000_000.0]
    a = VehicleSigning(KEY, wall_clock=lambda: wall[0], timestamp_path=path)
    frame = bytes(apm.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3).pack(apm.MAVLink(None, 1, 1)))
    sent = [a.sign(frame, 50, 0) for _ in range(5)]
    last = int.from_bytes(sent[-1][-12:-6], "little")
    a.save()
    assert int(path.read_text()) == last
    wall[0] -= 3600.0  # rebooted with the clock an hour behind (no RTC)
    b = VehicleSigning(KEY, wall_clock=lambda: wall[0], timestamp_path=path)
    first = int.from_bytes(b.sign(frame, 50, 0)[-12:-6], "little")
    assert first == last + RESTART_AHEAD + 1
    path.write_text("garbage\n")
    with pytest.raises(SigningSetupError, match="48-bit"):
        VehicleSigning(KEY, timestamp_path=path)


def test_key_files_raw_hex_and_refusals(tmp_path: Path) -> None:
    assert load_key_file(key_file(tmp_path)) == KEY
    hexed = tmp_path / "hex"
    hexed.write_text(KEY.hex() + "\n")
    hexed.chmod(0o600)
    assert load_key_file(hexed) == KEY
    with pytest.raises(SigningSetupError, match="chmod 600"):
        load_key_file(key_file(tmp_path, mode=0o640, name="shared"))
    with pytest.raises(SigningSetupError, match="32 raw bytes or 64 hex"):
        load_key_file(key_file(tmp_path, key=b"short", name="short"))
    with pytest.raises(SigningSetupError, match="cannot read"):
        load_key_file(tmp_path / "missing")


@pytest.mark.multiproc
@pytest.mark.slow
def test_cli_signed_agent_link_flies_rejections_are_counted_and_the_key_is_never_printed(
    mock_process: Callable[..., Any], tmp_path: Path
) -> None:
    from swarm_service.mavlink.link import VehicleLink
    from swarm_service.mavlink.signing import SigningConfig, TimestampStore, load_key
    port = free_port()
    shared = key_file(tmp_path, mode=0o644, name="shared")
    bad = mock_process("--signing-key-file", str(shared), "--base-port", str(port))
    assert bad.proc.wait(15) == 2
    assert "chmod 600" in bad.proc.stderr.read()

    kf = key_file(tmp_path)
    p = mock_process("--signing-key-file", str(kf), "--base-port", str(port),
                     "--speedup", "5", "--ready-delay", "1")
    p.wait_port(port)
    signing = SigningConfig(load_key(kf), timestamp_store=TimestampStore(tmp_path / "ts"))
    with VehicleLink(f"tcp:127.0.0.1:{port}", sysid=1, signing=signing) as link:
        link.connect(5.0)
        link.wait_heartbeat(1, 5.0)
        link.configure_streams()
        link.prepare_for_flight(1.0, 30.0)
        assert link.counters()["sig_bad"] == 0
    c = RawClient(port)
    try:
        c.send(c.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, None),
               c.command(PROTOCOL_VERSION, KEY, now_ts()))
        c.frames_until_ack(PROTOCOL_VERSION)
    finally:
        c.close()
    assert p.stop() == 0
    out, err = p.proc.communicate(timeout=5)
    assert "signing on" in out
    (line,) = [s for s in out.splitlines() if "I0 signing:" in s]
    assert "rejected unsigned 1," in line and "bad signature 0," in line
    for text in (out, err):
        assert KEY.hex() not in text and repr(KEY) not in text
