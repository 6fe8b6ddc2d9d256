"""Lease: a peer that stops answering (SIGSTOP, like a partition) is seen to leave within about
one lease, and seen to rejoin when it resumes.  The peer is a real subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from swarm_service.bus import AgentBus, BusConfig

from .conftest import free_port, loopback  # type: ignore[import-not-found]

MEMBERS = ("lead", "f1")
LEASE_S = 1.0


@pytest.mark.slow
def test_a_frozen_peer_leaves_within_about_one_lease_and_rejoins_on_resume() -> None:
    hub_port = free_port()
    script = textwrap.dedent(f"""
        import sys
        from swarm_service.bus import AgentBus, BusConfig, parse_endpoint
        cfg = BusConfig(listen=(), connect=(parse_endpoint("tcp/127.0.0.1:{hub_port}"),),
                        lease_s={LEASE_S})
        with AgentBus(cfg, swarm="alpha", agent_id="lead", members=["lead", "f1"]):
            print("up", flush=True)
            sys.stdin.read()
    """)
    hub = BusConfig(listen=(loopback(hub_port),), lease_s=LEASE_S)
    with AgentBus(hub, swarm="alpha", agent_id="f1", members=MEMBERS) as f1:
        proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True,
                                cwd=Path(__file__).resolve().parents[2])  # fmt: skip
        try:
            assert f1.wait_for(lambda: "lead" in f1.alive(), 15.0)
            os.kill(proc.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            assert f1.wait_for(lambda: "lead" not in f1.alive(), 5 * LEASE_S)
            detected_s = time.monotonic() - t0
            assert detected_s <= 2.5 * LEASE_S, detected_s
            os.kill(proc.pid, signal.SIGCONT)
            assert f1.wait_for(lambda: "lead" in f1.alive(), 15.0)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
            assert proc.stdin is not None
            proc.stdin.close()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        events = [(e.agent, e.joined) for e in f1.take_membership_events()]
        assert events[:3] == [("lead", True), ("lead", False), ("lead", True)]
        print(f"lease {LEASE_S} s: frozen peer detected after {detected_s:.2f} s")
