"""End to end: sitl-mock with 3 vehicles, leader + 2 follower agents, Zenoh peers on loopback."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]


def fly(tmp_path: Path, procs: Procs, seconds: float, agent_args: tuple[str, ...] = ()
        ) -> dict[str, list[dict]]:
    base = free_port_block(3)
    zp = free_ports(3)
    cfg = write_config(tmp_path / "swarm.toml", base, zp)
    procs.start("mock", [*MOCK, "--instances", "3", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "3", "--quiet"], tmp_path / "mock.log")
    agents = {}
    for aid in ("leader", "f1", "f2"):
        agents[aid] = procs.start(aid, [*SWARM, "agent", "--config", str(cfg), "--id", aid,
                                        "--log", str(tmp_path / f"{aid}.jsonl"), *agent_args],
                                  tmp_path / f"{aid}.log")
    # wait until every agent has flown `seconds` of its control loop
    deadline = time.monotonic() + seconds + 60
    while time.monotonic() < deadline:
        done = 0
        for aid, p in agents.items():
            assert p.poll() is None, (tmp_path / f"{aid}.log").read_text()
            f = tmp_path / f"{aid}.jsonl"
            tel = [r for r in read_records(f) if r["type"] == "telemetry"] if f.exists() else []
            done += bool(tel) and tel[-1]["t_s"] >= seconds
        if done == 3:
            break
        time.sleep(0.5)
    else:
        raise AssertionError("agents did not fly long enough: "
                             + (tmp_path / "f1.log").read_text()[-2000:])
    for p in agents.values():
        p.send_signal(signal.SIGTERM)
    for aid, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]
    return {aid: read_records(tmp_path / f"{aid}.jsonl") for aid in agents}


def rms_tail(recs: list[dict], last_s: float) -> float:
    tel = [r for r in recs if r["type"] == "telemetry" and r["formation_error_m"] is not None]
    t_end = tel[-1]["t_s"]
    e = np.array([r["formation_error_m"] for r in tel if r["t_s"] >= t_end - last_s])
    return float(np.sqrt(np.mean(e**2)))


def test_three_agents_hold_formation_and_land_on_sigterm(tmp_path, procs):
    logs = fly(tmp_path, procs, 25.0)
    for aid in ("f1", "f2"):
        recs = logs[aid]
        assert rms_tail(recs, 10.0) <= 0.05, aid
        kinds = {r["type"] for r in recs}
        assert {"start", "telemetry", "land", "stop"} <= kinds
        land = next(r for r in recs if r["type"] == "land")
        assert land["reason"] == "SIGTERM"
    lead = [r for r in logs["leader"] if r["type"] == "telemetry"]
    # the leader flew its A->B->A profile: it climbed towards 3 m
    assert max(r["altitude_m"] for r in lead) > 2.3


def test_injected_learner_delay_counts_misses_and_keeps_the_previous_gain(tmp_path, procs):
    logs = fly(tmp_path, procs, 20.0, ("--inject-learner-delay-ms", "80"))
    for aid in ("f1", "f2"):
        recs = logs[aid]
        gains = [r for r in recs if r["type"] == "gain"]
        assert gains, "the learner proposed no candidate at all"
        assert all(not g["accepted"] and g["reason"] == "late" for g in gains)
        tel = [r for r in recs if r["type"] == "telemetry"]
        assert tel[0]["K"] == tel[-1]["K"]  # flew the previous gain throughout
        assert rms_tail(recs, 8.0) <= 0.05
