"""Fixtures that start real processes: sitl-mock and swarm agents, always cleaned up."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

_rng = random.Random()


def _bindable(port: int) -> bool:
    with socket.socket() as t:
        try:
            t.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port_block(n: int, stride: int = 10) -> int:
    """A base port such that base + stride*i (i < n) are all free on loopback right now.

    Ports are drawn below Linux's ephemeral range (32768-60999), so that an outgoing
    connection made meanwhile by another process cannot take one of them before the
    process under test binds it.
    """
    for _ in range(500):
        base = _rng.randrange(20000, 32000 - stride * n)
        if all(_bindable(base + stride * i) for i in range(n)):
            return base
    raise RuntimeError("no free port block")


def free_ports(n: int) -> list[int]:
    """``n`` distinct free loopback ports below the ephemeral range."""
    out: list[int] = []
    while len(out) < n:
        p = _rng.randrange(20000, 32000)
        if p not in out and p % 10 != 0 and _bindable(p):
            out.append(p)
    return out


def write_config(path: Path, mock_base: int, zports: list[int], n_followers: int = 2,
                 extra: str = "", connect: dict[str, list[str]] | None = None) -> Path:
    """A swarm of a leader and ``n_followers`` on loopback; follower i connects to the Zenoh
    endpoints of every agent before it unless ``connect`` names its endpoints."""
    offsets = [1.0, -1.0, 2.0, 0.5, -0.5, 1.5]  # all >= 1 m above ground at take-off (2 m)
    lines = ["version = 1", "[swarm]", 'name = "t"', f'state_dir = "{path.parent / "state"}"',
             extra, ""]
    ids = ["leader"] + [f"f{i + 1}" for i in range(n_followers)]
    for i, aid in enumerate(ids):
        lines += ["[[agents]]", f'id = "{aid}"',
                  f'role = "{"leader" if i == 0 else "follower"}"',
                  f'mavlink = "tcp:127.0.0.1:{mock_base + 10 * i}"', f"sysid = {i + 1}",
                  f'zenoh_listen = ["tcp/127.0.0.1:{zports[i]}"]']
        if i > 0:
            lines += [f"offset_m = {offsets[i - 1]}",
                      "neighbours = [" + ", ".join(f'"{x}"' for x in ids[:i]) + "]",
                      "zenoh_connect = [" + ", ".join(
                          f'"{e}"' for e in (connect or {}).get(
                              aid, [f"tcp/127.0.0.1:{zports[j]}" for j in range(i)])) + "]"]
        lines.append("")
    path.write_text("\n".join(lines))
    return path


class Procs:
    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(self, name: str, argv: list[str], log: Path) -> subprocess.Popen[bytes]:
        f = open(log, "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
        f.close()
        self.procs.append((name, p))
        return p

    def stop_all(self) -> None:
        for _, p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 30
        for _, p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


@pytest.fixture
def procs() -> Iterator[Procs]:
    pr = Procs()
    try:
        yield pr
    finally:
        pr.stop_all()


SWARM = [sys.executable, "-m", "swarm_service.cli"]
MOCK = [sys.executable, "-m", "sitl_mock"]


class LeaderForger:
    """An adversary's own zenoh session (no credentials) that publishes states under the
    leader's name: the leader's true state as last seen on the bus, shifted by the lies asked
    for, with sequence numbers above the leader's.  A context manager: waits until someone
    subscribes and the leader has been seen, closes its sessions on exit."""

    def __init__(self, zenoh_ports: list[int], members: list[str], swarm: str = "t") -> None:
        from swarm_service.bus import BusConfig, parse_endpoints

        self._eps = tuple(parse_endpoints([f"tcp/127.0.0.1:{p}" for p in zenoh_ports]))
        self._cfg = BusConfig(connect=self._eps, listen=())
        self._members, self._swarm = members, swarm
        self._seq = 0

    def __enter__(self) -> LeaderForger:
        import zenoh

        from swarm_service.bus import SwarmWatcher
        from swarm_service.bus.session import to_zenoh_config

        self._session = zenoh.open(to_zenoh_config(self._cfg))
        self._eye = SwarmWatcher(self._cfg, swarm=self._swarm, members=self._members)
        self._eye.__enter__()
        self._pub = self._session.declare_publisher(f"swarm/{self._swarm}/leader/state")
        t_end = time.monotonic() + 10
        while not (self._pub.matching_status.matching and self._eye.latest_state("leader")):
            assert time.monotonic() < t_end, "the forger found no subscriber"
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self._eye.__exit__(None, None, None)
        finally:
            self._session.close()

    def forge(self, seconds: float, zeta_lie_m: float, altitude_lie_m: float) -> int:
        """Publish at 20 Hz for ``seconds``; returns how many forged states were sent."""
        from swarm_service.bus import Role, State, encode

        sent, t_stop = 0, time.time() + seconds
        while time.time() < t_stop:
            got = self._eye.latest_state("leader")
            assert got is not None
            true = got[0]
            self._seq = max(self._seq, true.seq + 10**9) + 1  # above the leader's numbers
            alt, vz = true.body.altitude_m, true.body.vz_mps
            lie = State(Role.LEADER, (alt + zeta_lie_m, vz), 0, alt + altitude_lie_m, vz)
            self._pub.put(encode(lie, sender="leader", seq=self._seq, sent_at_s=time.time()))
            sent += 1
            time.sleep(0.05)
        return sent
