"""Signed ``VehicleLink`` end to end: real TCP to an in-process ``sitl_mock`` server with
signing (an independent implementation), and to a scripted TCP autopilot for forged
telemetry."""

from __future__ import annotations

import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as dialect

from sitl_mock.server import Server, ServerConfig
from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.errors import CommandTimeout, LinkTimeout
from swarm_service.mavlink.link import VehicleLink
from swarm_service.mavlink.signing import (
    SigningConfig,
    SigningKey,
    TimestampStore,
    load_key,
    wall_clock_timestamp,
)
from swarm_service.mavlink.telemetry import Heartbeat

KEY = bytes(range(40, 72))
OTHER = bytes(range(200, 232))
MINUTE = 60 * 100_000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _key_file(tmp_path: Path, key: bytes, name: str) -> Path:
    p = tmp_path / name
    p.write_bytes(key)
    p.chmod(0o600)
    return p


@contextmanager
def mock(tmp_path: Path, key: bytes | None) -> Iterator[Server]:
    cfg = ServerConfig(
        base_port=_free_port(),
        speedup=5.0,
        ready_delay_s=1.0,
        signing_key_file=None if key is None else _key_file(tmp_path, key, f"mock-{key[0]}.key"),
    )
    srv = Server(cfg)
    srv.open()
    stop = threading.Event()
    th = threading.Thread(target=srv.run, args=(stop.is_set,), daemon=True)
    th.start()
    try:
        yield srv
    finally:
        stop.set()
        th.join(10)
        srv.close()


def _link(srv: Server, signing: SigningConfig | None, **kw: object) -> VehicleLink:
    link = VehicleLink(f"tcp:127.0.0.1:{srv.cfg.base_port}", sysid=1, signing=signing, **kw)  # type: ignore[arg-type]
    link.connect(5.0)
    return link


def _probe(link: VehicleLink) -> bool:
    """One command round trip: True if the mock acted on it (any COMMAND_ACK)."""
    try:
        link.command_long(cmds.message_interval(30, 4.0), timeout_s=0.6, retries=1)
    except CommandTimeout:
        return False
    return True


@pytest.mark.slow
def test_signed_link_and_signed_mock_fly_arm_takeoff_and_setpoints(tmp_path: Path) -> None:
    signing = SigningConfig(SigningKey(KEY), timestamp_store=TimestampStore(tmp_path / "ts"))
    with mock(tmp_path, KEY) as srv, _link(srv, signing) as link:
        link.wait_heartbeat(1, 5.0)
        link.configure_streams()
        link.prepare_for_flight(1.0, 30.0)
        for _ in range(10):
            assert link.send_accel_setpoint(0.0, 0.0, 0.2)
            link.pause(0.05)
        link.pause(0.3)
        vehicle = srv.instances[0].vehicle
        assert vehicle.armed and vehicle.counters.targets_accepted >= 10
        c = link.counters()
        assert c["sig_accepted"] > 50 and c["frames_ok"] == c["sig_accepted"]
        assert c["sig_unsigned"] == c["sig_bad"] == c["sig_replayed"] == 0
        (st,) = srv.signing_stats() or [{}]
        assert st["accepted"] >= 20 and st["bad_signature"] == st["unsigned"] == 0
    assert TimestampStore(tmp_path / "ts").load() > 0  # persisted at close


def test_link_drops_unsigned_telemetry(tmp_path: Path) -> None:
    with mock(tmp_path, None) as srv, _link(srv, SigningConfig(SigningKey(KEY))) as link:
        with pytest.raises(LinkTimeout):
            link.wait_heartbeat(1, 1.5)
        c = link.counters()
        assert c["sig_unsigned"] > 0 and c["frames_ok"] == 0 and link.last_heartbeat is None


def test_link_and_mock_with_different_keys_reject_each_other(tmp_path: Path) -> None:
    with mock(tmp_path, OTHER) as srv, _link(srv, SigningConfig(SigningKey(KEY))) as link:
        with pytest.raises(LinkTimeout, match=r"bad signature [1-9].*same key"):
            link.wait_heartbeat(1, 1.5)
        assert link.counters()["sig_bad"] > 0 and link.counters()["frames_ok"] == 0
        assert not _probe(link)
        (st,) = srv.signing_stats() or [{}]
        assert st["bad_signature"] >= 1 and st["accepted"] == 0


class ScriptedAutopilot:
    """A TCP 'autopilot' that sends exactly the frames a test gives it."""

    def __init__(self) -> None:
        self.listen = socket.create_server(("127.0.0.1", 0))
        self.port = self.listen.getsockname()[1]
        self.conn: socket.socket | None = None

    def accept(self) -> None:
        self.listen.settimeout(5)
        self.conn, _ = self.listen.accept()

    def heartbeat(self, key: bytes, timestamp: int, custom_mode: int) -> bytes:
        mav = dialect.MAVLink(None, 1, 1)
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp
        return bytes(dialect.MAVLink_heartbeat_message(2, 3, 81, custom_mode, 3, 3).pack(mav))

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.listen.close()


def test_forged_far_future_telemetry_does_not_lock_out_the_genuine_autopilot() -> None:
    """Regression (agent side): a forged frame with a wrong key and a far-future timestamp,
    then genuine frames -- the genuine ones are accepted."""
    ap = ScriptedAutopilot()
    try:
        link = VehicleLink(f"tcp:127.0.0.1:{ap.port}", sysid=1,
                           signing=SigningConfig(SigningKey(KEY)))
        with link:
            link.connect(5.0)
            ap.accept()
            assert ap.conn is not None
            t = wall_clock_timestamp()
            first = ap.heartbeat(KEY, t, custom_mode=0)
            forged = ap.heartbeat(OTHER, t + 10**12, custom_mode=9)
            genuine = ap.heartbeat(KEY, t + 1, custom_mode=4)
            # pymavlink's own check, given the same bytes, would refuse the genuine frame:
            pym = dialect.MAVLink(None, 0, 0)
            pym.signing.secret_key = KEY
            pym.signing.timestamp = t
            pym.decode(bytearray(first))
            for frame in (forged, genuine):
                with pytest.raises(dialect.MAVError, match="signature"):
                    pym.decode(bytearray(frame))
            ap.conn.sendall(first + forged + genuine)
            got: list[Heartbeat] = []
            end = time.monotonic() + 5.0
            while len(got) < 2 and time.monotonic() < end:
                got += [m for m in link.poll(0.1) if isinstance(m, Heartbeat)]
            assert [h.custom_mode for h in got] == [0, 4]
            assert link.counters()["sig_bad"] == 1
            ap.conn.sendall(ap.heartbeat(KEY, t + 1, custom_mode=5))  # true replay: dropped
            radio = dialect.MAVLink(None, 51, 68)  # a SiK radio: cannot sign
            ap.conn.sendall(bytes(dialect.MAVLink_radio_status_message(
                200, 190, 90, 80, 70, 0, 0).pack(radio)))
            unsigned_hb = dialect.MAVLink_heartbeat_message(2, 3, 81, 6, 3, 3)
            ap.conn.sendall(bytes(unsigned_hb.pack(dialect.MAVLink(None, 1, 1))))
            ap.conn.sendall(ap.heartbeat(KEY, t + 2, custom_mode=3))  # marker: after the rest
            end = time.monotonic() + 5.0
            while time.monotonic() < end and not (
                link.last_heartbeat is not None and link.last_heartbeat.custom_mode == 3
            ):
                link.poll(0.1)
            assert link.last_heartbeat is not None and link.last_heartbeat.custom_mode == 3
            c = link.counters()
            assert c["sig_replayed"] == 1 and c["sig_unsigned"] == 1  # RADIO_STATUS passes
    finally:
        ap.close()


def _stats(srv: Server) -> dict[str, int]:
    return (srv.signing_stats() or [{}])[0]


def _first_frames_then_fly(link: VehicleLink, n: int) -> None:
    """Send ``n`` heartbeats before reading anything (as right after a restart), then
    wait for the autopilot's heartbeat."""
    for _ in range(n):
        assert link.send_heartbeat()
    link.wait_heartbeat(1, 5.0)
    link.pause(0.3)


def test_restart_after_a_crash_with_the_clock_behind_is_not_replay_locked(tmp_path: Path) -> None:
    """The agent restarts on a companion computer whose clock is two minutes behind (no RTC).

    Without the persisted timestamp its first frames are replays to the vehicle (the spec's
    follow-the-peer rule only rescues it once telemetry has been received); with the
    timestamp persisted before the crash, every frame is accepted from the first one on.
    """
    key = load_key(_key_file(tmp_path, KEY, "agent.key"))
    ts_file = tmp_path / "signing_timestamp"
    crash_copy = tmp_path / "at_crash"

    def clock_behind() -> int:
        return wall_clock_timestamp() - 2 * MINUTE

    with mock(tmp_path, KEY) as srv:
        with _link(srv, SigningConfig(key, timestamp_store=TimestampStore(ts_file))) as first:
            first.wait_heartbeat(1, 5.0)
            assert _probe(first)
            for _ in range(20):
                first.send_heartbeat()
            # what a crash (SIGKILL, power cut) leaves behind: the store as it is now,
            # without the final save at close
            shutil.copy(ts_file, crash_copy)
        shutil.copy(crash_copy, ts_file)
        assert TimestampStore(ts_file).load() > wall_clock_timestamp()  # reserved ahead

        before = _stats(srv)
        with _link(srv, SigningConfig(key), wall_timestamp=clock_behind) as forgetful:
            _first_frames_then_fly(forgetful, 3)
            assert _stats(srv)["replayed"] - before["replayed"] == 3
            assert _probe(forgetful)  # rescued by the mock's (genuine) timestamps

        before = _stats(srv)
        store = TimestampStore(ts_file)
        with _link(srv, SigningConfig(key, timestamp_store=store),
                   wall_timestamp=clock_behind) as restarted:
            _first_frames_then_fly(restarted, 3)
            assert _probe(restarted)
            assert restarted.counters()["sig_bad"] == 0
        after = _stats(srv)
        assert after["replayed"] == before["replayed"]
        assert after["accepted"] - before["accepted"] >= 4
        assert after["bad_signature"] == 0
