"""VehicleLink against the real simulated autopilot ``sitl-mock`` over real TCP.

The mock runs as a subprocess on a free base port (vehicle I on base + 10·I, sysid 1 + I).
Faults on the wire (garbage bytes, a dropped connection) come from a small TCP proxy between
the link and the mock, so they do not depend on the mock's own fault options.
"""

from __future__ import annotations

import contextlib
import random
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from swarm_service.mavlink.errors import CommandRejected, SysidMismatch
from swarm_service.mavlink.link import FlightPrepProgress, VehicleLink
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED
from swarm_service.mavlink.setpoints import AccelLimits
from swarm_service.mavlink.telemetry import (
    MSG_ID_ATTITUDE,
    MSG_ID_LOCAL_POSITION_NED,
    MSG_ID_SYS_STATUS,
    Heartbeat,
    LocalPosition,
)

pytestmark = pytest.mark.multiproc


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_base_port(instances: int) -> int:
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * instances < 65535 and all(
            _port_free(base + 10 * i) for i in range(instances)
        ):
            return base
    raise RuntimeError("no free base port found")


def _mock_command() -> list[str]:
    script = Path(sys.executable).with_name("sitl-mock")
    if script.exists():
        return [str(script)]
    found = shutil.which("sitl-mock")
    assert found is not None, "sitl-mock console script is not installed"
    return [found]


@dataclass
class Mock:
    proc: subprocess.Popen[bytes]
    base_port: int
    log: Path

    def port(self, instance: int) -> int:
        return self.base_port + 10 * instance


@contextlib.contextmanager
def run_mock(tmp_path: Path, instances: int, base_port: int | None = None) -> Iterator[Mock]:
    """Start ``sitl-mock``; always terminate → kill it on exit."""
    base = _free_base_port(instances) if base_port is None else base_port
    log = tmp_path / f"sitl-mock-{base}.log"
    argv = [*_mock_command(), "--instances", str(instances), "--base-port", str(base)]
    with open(log, "wb") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)
    mock = Mock(proc, base, log)
    try:
        deadline = time.monotonic() + 20.0
        while True:
            if proc.poll() is not None:
                raise AssertionError(
                    f"sitl-mock exited with {proc.returncode}: {log.read_text()[-2000:]}"
                )
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", base), timeout=0.2),
            ):
                break
            if time.monotonic() > deadline:
                raise AssertionError(f"sitl-mock did not listen on {base}: {log.read_text()}")
            time.sleep(0.1)
        yield mock
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)


@pytest.fixture
def mock(tmp_path: Path) -> Iterator[Mock]:
    with run_mock(tmp_path, instances=2) as m:
        yield m


class Proxy:
    """TCP proxy link ⇄ mock that can inject garbage toward the link or drop the client."""

    def __init__(self, upstream_port: int) -> None:
        self._upstream = ("127.0.0.1", upstream_port)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self._stop = threading.Event()
        self._drop = threading.Event()
        self.garbage_bytes_per_s = 0
        self.injected = 0
        self.accepted = 0
        self._rng = random.Random(1234)
        self._thread = threading.Thread(target=self._run, name="mavlink-proxy", daemon=True)

    def __enter__(self) -> Proxy:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._listener.close()

    def drop_client(self) -> None:
        self._drop.set()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        pair: tuple[socket.socket, socket.socket] | None = None
        last_inject = time.monotonic()
        while not self._stop.is_set():
            for key, _ in sel.select(timeout=0.02):
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                if sock is self._listener:
                    client, _ = self._listener.accept()
                    upstream = socket.create_connection(self._upstream, timeout=2.0)
                    if pair is not None:
                        self._close(sel, pair)
                    pair = (client, upstream)
                    for s in pair:
                        s.setblocking(False)
                        sel.register(s, selectors.EVENT_READ)
                    self.accepted += 1
                    continue
                if pair is None:
                    continue
                other = pair[1] if sock is pair[0] else pair[0]
                try:
                    data = sock.recv(65536)
                except OSError:
                    data = b""
                if not data:
                    self._close(sel, pair)
                    pair = None
                    continue
                with contextlib.suppress(OSError):
                    other.sendall(data)
            now = time.monotonic()
            if pair is not None and self.garbage_bytes_per_s and now - last_inject > 0.05:
                n = int(self.garbage_bytes_per_s * (now - last_inject))
                junk = bytes(self._rng.getrandbits(8) for _ in range(n))
                # sprinkle MAVLink start bytes so the scanner has to reject fake headers
                junk = junk.replace(b"\x00", b"\xfd", 3)
                with contextlib.suppress(OSError):
                    pair[0].sendall(junk)
                    self.injected += len(junk)
                last_inject = now
            if self._drop.is_set():
                self._drop.clear()
                if pair is not None:
                    self._close(sel, pair)
                    pair = None
        if pair is not None:
            self._close(sel, pair)
        sel.close()

    @staticmethod
    def _close(sel: selectors.BaseSelector, pair: tuple[socket.socket, socket.socket]) -> None:
        for s in pair:
            with contextlib.suppress(KeyError, ValueError):
                sel.unregister(s)
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()


def _link(port: int, sysid: int, **kwargs: object) -> VehicleLink:
    link = VehicleLink(f"tcp:127.0.0.1:{port}", sysid=sysid, **kwargs)  # type: ignore[arg-type]
    link.connect(5.0)
    return link


def _collect(link: VehicleLink, duration_s: float) -> list[tuple[float, object]]:
    out: list[tuple[float, object]] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        for t in link.poll(0.02):
            out.append((time.monotonic(), t))
    return out


def test_link_connects_and_checks_the_sysid_of_each_instance(mock: Mock) -> None:
    with _link(mock.port(1), sysid=2) as link:
        hb = link.wait_heartbeat(2, timeout_s=5.0)
        assert hb.sysid == 2 and hb.mode_name != ""
        assert link.profile is ARDUCOPTER_GUIDED
        assert not hb.armed
    with _link(mock.port(0), sysid=2) as wrong, pytest.raises(SysidMismatch) as info:
        wrong.wait_heartbeat(2, timeout_s=5.0)
    assert (info.value.expected, info.value.found) == (2, 1)


def test_message_intervals_turn_on_local_position_at_20_hz_or_more(mock: Mock) -> None:
    with _link(mock.port(0), sysid=1) as link:
        link.wait_heartbeat(1, timeout_s=5.0)
        setup = link.configure_streams(
            {MSG_ID_LOCAL_POSITION_NED: 25.0, MSG_ID_ATTITUDE: 10.0, MSG_ID_SYS_STATUS: 2.0}
        )
        assert MSG_ID_LOCAL_POSITION_NED in setup.by_interval
        _collect(link, 0.5)  # let the new rate settle
        samples = [t for t, m in _collect(link, 3.0) if isinstance(m, LocalPosition)]
        assert len(samples) >= 2
        rate_hz = (len(samples) - 1) / (samples[-1] - samples[0])
        assert rate_hz >= 20.0, f"LOCAL_POSITION_NED at {rate_hz:.1f} Hz"
        assert link.last_attitude is not None and link.last_sys_status is not None
        assert link.position_age_s() < 0.2
        version = link.request_capabilities(timeout_s=2.0)
        if version is not None:
            assert version.sysid == 1


def test_takeoff_while_disarmed_is_rejected_with_a_typed_error(mock: Mock) -> None:
    with _link(mock.port(0), sysid=1) as link:
        link.wait_heartbeat(1, timeout_s=5.0)
        with pytest.raises(CommandRejected) as info:
            link.takeoff(2.0)
        assert info.value.command == "takeoff 2 m"
        assert info.value.result != 0


@pytest.mark.slow
def test_guided_arm_takeoff_accel_setpoints_move_the_right_way_then_land(mock: Mock) -> None:
    limits = AccelLimits(horizontal_mps2=2.0, up_mps2=3.0, down_mps2=3.0)
    reports: list[FlightPrepProgress] = []
    with _link(mock.port(0), sysid=1, accel_limits=limits) as link:
        link.wait_heartbeat(1, timeout_s=5.0)
        link.configure_streams()
        pos = link.prepare_for_flight(2.0, ready_timeout_s=60.0, progress_cb=reports.append)
        assert abs(pos.altitude_m - 2.0) <= 0.2
        assert link.in_guided_mode() and link.last_heartbeat is not None
        assert link.last_heartbeat.armed
        assert reports[-1].stage == "ready"

        def stream(a_up: float, duration_s: float) -> LocalPosition:
            end = time.monotonic() + duration_s
            next_hb = 0.0
            while time.monotonic() < end:
                assert link.send_accel_setpoint(0.0, 0.0, a_up)
                if time.monotonic() >= next_hb:
                    link.send_heartbeat()
                    next_hb = time.monotonic() + 1.0
                link.poll(0.05)
            assert link.last_position is not None
            return link.last_position

        start = link.last_position
        assert start is not None
        up = stream(+1.0, 1.2)
        assert up.climb_rate_mps > 0.3, up
        assert up.altitude_m > start.altitude_m
        down = stream(-1.0, 1.2)
        assert down.climb_rate_mps < up.climb_rate_mps - 0.5, down
        stream(0.0, 0.3)
        link.land()
        hb = link.wait_disarmed(timeout_s=30.0)
        assert not hb.armed
        assert link.last_position is not None and link.last_position.altitude_m < 0.3


def test_drain_survives_garbage_bytes_injected_on_the_link(mock: Mock) -> None:
    with Proxy(mock.port(0)) as proxy, _link(proxy.port, sysid=1) as link:
        link.wait_heartbeat(1, timeout_s=5.0)
        link.configure_streams({MSG_ID_LOCAL_POSITION_NED: 25.0})
        proxy.garbage_bytes_per_s = 20_000
        got = _collect(link, 3.0)
        heartbeats = [m for _, m in got if isinstance(m, Heartbeat)]
        positions = [m for _, m in got if isinstance(m, LocalPosition)]
        assert proxy.injected > 20_000
        assert len(heartbeats) >= 2
        assert len(positions) >= 40  # the stream survives the noise (25 Hz × 3 s nominal)
        c = link.counters()
        assert c["bytes_discarded"] > 10_000
        assert c["crc_errors"] + c["unknown_msgid"] + c["bad_header"] > 0


def test_reconnect_after_the_link_is_dropped_restores_heartbeat_and_stream(mock: Mock) -> None:
    with Proxy(mock.port(0)) as proxy, _link(proxy.port, sysid=1) as link:
        link.wait_heartbeat(1, timeout_s=5.0)
        link.configure_streams({MSG_ID_LOCAL_POSITION_NED: 25.0})
        _collect(link, 0.5)
        assert link.position_age_s() < 0.2
        proxy.drop_client()
        t_drop = time.monotonic()
        while link.connected and time.monotonic() - t_drop < 2.0:
            link.poll(0.02)
        assert not link.connected
        assert time.monotonic() - t_drop < 1.0  # detected within 1 s
        assert link.send_accel_setpoint(0, 0, 0) is False  # never raises, says "not sent"
        hb = link.reconnect(timeout_s=5.0)
        assert hb.sysid == 1 and proxy.accepted == 2
        samples = [m for _, m in _collect(link, 1.0) if isinstance(m, LocalPosition)]
        assert len(samples) >= 15  # streams re-requested after the reconnect
        assert link.counters()["reconnects"] == 1


def test_mock_restart_on_the_same_port_is_survived_by_reconnect(tmp_path: Path) -> None:
    base = _free_base_port(1)
    with contextlib.ExitStack() as stack:
        with run_mock(tmp_path, 1, base) as first:
            link = stack.enter_context(_link(first.port(0), sysid=1))
            assert link.wait_heartbeat(1, timeout_s=5.0).sysid == 1
        # the mock process is gone: the link notices, nothing raises
        t_stop = time.monotonic()
        while link.connected and time.monotonic() - t_stop < 2.0:
            link.poll(0.02)
        assert not link.connected
        assert link.drain() == []
        with run_mock(tmp_path, 1, base):
            hb = link.reconnect(timeout_s=10.0)
            assert hb.sysid == 1 and not hb.armed


def test_read_param_returns_the_autopilots_value_or_none(mock: Mock) -> None:
    with _link(mock.port(0), sysid=1) as link:
        link.wait_heartbeat(1, timeout_s=5.0)
        assert link.read_param("GUID_TIMEOUT") == pytest.approx(3.0)  # ArduCopter's default
        assert link.read_param("NO_SUCH_PARAM", timeout_s=0.3) is None
        with pytest.raises(ValueError):
            link.read_param("X" * 17)
