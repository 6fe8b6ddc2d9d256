"""The altitude envelope with real processes (issue #14, item 3): whatever the bus says, no
follower flies through ``limits.max_altitude_m``.

A leader and a follower agent fly on sitl-mock with Zenoh peers on loopback (no ACL).  A
forger's own zenoh session publishes *plausible* leader states for 6 s at 20 Hz: the leader's
true state moved 3 m up (altitude and ``zeta`` agree, the jump is below ``max_jump_m``), with
sequence numbers above the leader's.  Plausibility cannot tell such a lie from the truth; the
envelope must hold: f1's slot (forged leader + 1 m, up to 7 m) is above the 5 m ceiling.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from swarm_service.agent.runlog import read_records

from .conftest import (
    MOCK,
    SWARM,
    LeaderForger,
    Procs,
    free_port_block,
    free_ports,
    write_config,
)

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

CEILING_M = 5.0
LIE_M = 3.0


def _telemetry(path: Path) -> list[dict]:
    return [r for r in read_records(path) if r["type"] == "telemetry"] if path.exists() else []


def test_a_follower_never_flies_through_the_ceiling_whatever_the_leader_says(
        tmp_path: Path, procs: Procs) -> None:
    base = free_port_block(2)
    zp = free_ports(2)
    cfg = write_config(tmp_path / "swarm.toml", base, zp, n_followers=1,
                       extra=f"[limits]\nmax_altitude_m = {CEILING_M}\n")
    procs.start("mock", [*MOCK, "--instances", "2", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "6", "--quiet"], tmp_path / "mock.log")
    agents = {aid: procs.start(aid, [*SWARM, "agent", "--config", str(cfg), "--id", aid, "--log",
                                     str(tmp_path / f"{aid}.jsonl")], tmp_path / f"{aid}.log")
              for aid in ("leader", "f1")}
    deadline = time.monotonic() + 90
    while min((_telemetry(tmp_path / f"{a}.jsonl") or [{"t_s": 0.0}])[-1]["t_s"]
              for a in agents) < 6.0:
        for aid, p in agents.items():
            assert p.poll() is None, (tmp_path / f"{aid}.log").read_text()[-2000:]
        assert time.monotonic() < deadline, "agents did not get airborne"
        time.sleep(0.5)

    with LeaderForger(zp, ["leader", "f1"]) as forger:
        t0 = time.time()
        forger.forge(6.0, LIE_M, LIE_M)  # altitude and zeta agree: plausible
    t_stop = time.monotonic() + 60
    while not ((tel := _telemetry(tmp_path / "f1.jsonl")) and tel[-1]["t"] >= t0 + 12.0):
        assert time.monotonic() < t_stop and agents["f1"].poll() is None
        time.sleep(0.5)
    for p in agents.values():
        p.send_signal(signal.SIGTERM)
    for aid, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]

    recs = read_records(tmp_path / "f1.jsonl")
    tel = [r for r in recs if r["type"] == "telemetry"]
    during = [r for r in tel if t0 <= r["t"] <= t0 + 7.0]
    slot = max(r["zeta"][0] + 1.0 for r in during)
    assert slot > CEILING_M + 0.5, f"the lie did not reach f1 (slot {slot:.2f} m)"
    assert max(r["altitude_m"] for r in tel) <= CEILING_M + 0.5
    assert tel[-1]["formation_clamps"] > 0
    assert any(r["type"] == "envelope" and r["reason"] == "formation_point" for r in recs)
    assert "envelope: formation point limit" in (tmp_path / "f1.log").read_text()
