"""MAVProxy, a real ground station, flies the mock: param fetch, mode GUIDED, arm, takeoff 2."""

from __future__ import annotations

import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

pytestmark = [pytest.mark.multiproc, pytest.mark.slow]

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


class MavProxy:
    """MAVProxy driven through its stdin, its output read line by line with timeouts."""

    def __init__(self, port: int, state_dir: Path) -> None:
        self.proc = subprocess.Popen(
            [
                sys.executable,
                MAVPROXY,
                "--master",
                f"tcp:127.0.0.1:{port}",
                "--state-basedir",
                str(state_dir),
                "--nowait",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            cwd=state_dir,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.transcript: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip())

    def expect(self, pattern: str, timeout: float) -> str:
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.transcript.append(line)
            if rx.search(line):
                return line
        raise AssertionError(
            f"MAVProxy never printed /{pattern}/; it printed:\n" + "\n".join(self.transcript)
        )

    def send(self, cmd: str) -> None:
        assert self.proc.stdin is not None
        self.transcript.append(f">>> {cmd}")
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                f.close()


@pytest.fixture
def mavproxy(tmp_path: Path) -> Iterator[Callable[[int], MavProxy]]:
    started: list[MavProxy] = []

    def start(port: int) -> MavProxy:
        mp = MavProxy(port, tmp_path)
        started.append(mp)
        return mp

    yield start
    for mp in started:
        mp.stop()
        print("\n--- MAVProxy transcript ---\n" + "\n".join(mp.transcript))


def test_mavproxy_fetches_params_sets_guided_arms_and_takes_off_to_2m(
    server: Callable[..., Any], mavproxy: Callable[[int], MavProxy]
) -> None:
    srv = server(speedup=2.0, ready_delay_s=2.0)
    vehicle = srv.instances[0].vehicle
    mp = mavproxy(srv.cfg.base_port)
    mp.expect(r"online system 1", 30)
    mp.expect(r"STABILIZE>", 10)
    mp.send("param fetch")
    n = int(
        re.search(r"Received (\d+) parameters", mp.expect(r"Received \d+ parameters", 60)).group(1)
    )
    assert n == len(vehicle.params)
    mp.send("mode GUIDED")
    mp.expect(r"Mode GUIDED", 15)
    mp.send("arm throttle")
    mp.expect(r"ARMED", 15)
    mp.send("takeoff 2")
    mp.expect(r"NAV_TAKEOFF: ACCEPTED", 15)
    end = time.monotonic() + 20
    while time.monotonic() < end and vehicle.state.altitude_m < 1.95:
        time.sleep(0.1)
    time.sleep(1.0)
    assert vehicle.state.altitude_m == pytest.approx(2.0, abs=0.1)
    assert vehicle.armed and vehicle.mode == 4
    mp.send("mode LAND")
    mp.expect(r"Mode LAND", 15)
    mp.expect(r"DISARMED", 30)
    assert vehicle.state.on_ground


def test_mavproxy_signing_key_passphrase_matches_a_sha256_key_file(
    server: Callable[..., Any], mavproxy: Callable[[int], MavProxy], tmp_path: Path
) -> None:
    """MAVProxy's ``signing key PASSPHRASE`` uses SHA-256(passphrase) as the key, so a key
    file holding that digest (``printf %s PASSPHRASE | sha256sum``) lets it fly the signed
    mock; before the command its (unsigned) commands are refused."""
    import hashlib

    key_file = tmp_path / "swarm.key"
    key_file.write_text(hashlib.sha256(b"correct-horse-battery").hexdigest() + "\n")
    key_file.chmod(0o600)
    srv = server(speedup=2.0, ready_delay_s=1.0, signing_key_file=key_file)
    vehicle = srv.instances[0].vehicle
    mp = mavproxy(srv.cfg.base_port)
    mp.expect(r"online system 1", 30)  # signed heartbeats are readable without the key
    mp.send("mode GUIDED")
    time.sleep(2.0)
    assert vehicle.mode != 4
    st = (srv.signing_stats() or [{}])[0]
    assert st["unsigned"] > 0 and st["accepted"] == 0
    mp.send("signing key correct-horse-battery")  # one word: MAVProxy uses args[0]
    mp.expect(r"Setup signing key", 10)
    mp.send("mode GUIDED")
    mp.expect(r"Mode GUIDED", 15)
    mp.send("arm throttle")
    mp.expect(r"ARMED", 15)
    st = (srv.signing_stats() or [{}])[0]
    assert st["accepted"] > 0 and st["bad_signature"] == 0
