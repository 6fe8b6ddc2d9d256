"""The altitude envelope with real processes: no follower flies through the ceiling, whatever
its formation point says (issue #14, item 3)."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]


def test_a_follower_whose_formation_point_is_above_the_ceiling_holds_below_it(
        tmp_path: Path, procs: Procs) -> None:
    """The leader flies 2 -> 3 m; f1's slot is 1 m above it, i.e. up to 4 m, but the ceiling
    is 3.5 m: f1 stops at the ceiling (never above it plus the 0.5 m margin, and in fact
    within 10 cm of it), says so once per episode, and follows again below it."""
    base = free_port_block(3)
    zp = free_ports(3)
    cfg = write_config(tmp_path / "swarm.toml", base, zp,
                       extra="[limits]\nmax_altitude_m = 3.5\n"
                             "[leader_profile]\nperiod_s = 20.0\n")
    procs.start("mock", [*MOCK, "--instances", "3", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "3", "--quiet"], tmp_path / "mock.log")
    agents = {aid: procs.start(aid, [*SWARM, "agent", "--config", str(cfg), "--id", aid,
                                     "--log", str(tmp_path / f"{aid}.jsonl")],
                               tmp_path / f"{aid}.log")
              for aid in ("leader", "f1", "f2")}
    deadline = time.monotonic() + 90
    f1_log = tmp_path / "f1.jsonl"
    while time.monotonic() < deadline:
        for aid, p in agents.items():
            assert p.poll() is None, (tmp_path / f"{aid}.log").read_text()[-3000:]
        tel = [r for r in read_records(f1_log) if r["type"] == "telemetry"] \
            if f1_log.exists() else []
        if tel and tel[-1]["t_s"] >= 22.0:  # past the leader's high point (10 s) and back
            break
        time.sleep(0.5)
    else:
        raise AssertionError((tmp_path / "f1.log").read_text()[-3000:])
    for p in agents.values():
        p.send_signal(signal.SIGTERM)
    for aid, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]
    recs = read_records(f1_log)
    tel = [r for r in recs if r["type"] == "telemetry"]
    alt = [r["altitude_m"] for r in tel]
    assert max(alt) <= 3.6, max(alt)
    assert tel[-1]["formation_clamps"] > 0
    episodes = [r for r in recs if r["type"] == "envelope" and r["reason"] == "formation_point"]
    assert 1 <= len(episodes) <= 3  # one per time the leader's slot crossed the ceiling
    assert "envelope: formation point limit" in (tmp_path / "f1.log").read_text()
    # below the ceiling f1 follows its slot again: in formation once the slot (3.0-3.1 m
    # over the last 3 s) is back below it
    late = sorted(abs(r["formation_error_m"]) for r in tel if r["t_s"] >= 19.0)
    assert late and late[len(late) // 2] < 0.05, late
