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
