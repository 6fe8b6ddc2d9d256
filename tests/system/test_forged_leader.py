"""Issue #14, item 2, end to end: a leader and a follower agent fly on sitl-mock with Zenoh
peers on loopback (no ACL: anyone on the network may publish).  A forger's own zenoh session
publishes states under the leader's name for 2 s, 20 Hz, each carrying the leader's *true*
altitude and climb rate (read from the bus just before) with ``zeta`` 40 m above it and a
sequence number above the leader's.  The follower's leader estimate must not move, and it
must count and report what it dropped.  Then, once the leader is followed again, 1 s of
states 100 m above the truth (altitude and zeta agree): the formation error f1 reports must be
the one against what it flies on, while ``formation_error_raw_leader_m`` shows the lie."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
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

FORGE_S = 2.0
LIE_M = 40.0


def _telemetry(path: Path) -> list[dict]:
    return [r for r in read_records(path) if r["type"] == "telemetry"] if path.exists() else []


def test_forged_leader_states_move_no_follower_and_its_formation_error_stays_true(
    tmp_path: Path, procs: Procs
) -> None:
    base = free_port_block(2)
    zp = free_ports(2)
    cfg = write_config(tmp_path / "swarm.toml", base, zp, n_followers=1)
    procs.start("mock", [*MOCK, "--instances", "2", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "6", "--quiet"], tmp_path / "mock.log")
    agents = {aid: procs.start(aid, [*SWARM, "agent", "--config", str(cfg), "--id", aid, "--log",
                                     str(tmp_path / f"{aid}.jsonl")], tmp_path / f"{aid}.log")
              for aid in ("leader", "f1")}

    def flown(aid: str) -> float:
        tel = _telemetry(tmp_path / f"{aid}.jsonl")
        return tel[-1]["t_s"] if tel else 0.0

    deadline = time.monotonic() + 90
    while min(flown(a) for a in agents) < 6.0:
        for aid, p in agents.items():
            assert p.poll() is None, (tmp_path / f"{aid}.log").read_text()[-2000:]
        assert time.monotonic() < deadline, "agents did not get airborne"
        time.sleep(0.5)

    def fly_until(t_wall: float) -> None:
        t_stop = time.monotonic() + 60
        while not ((tel := _telemetry(tmp_path / "f1.jsonl")) and tel[-1]["t"] >= t_wall):
            assert time.monotonic() < t_stop
            assert agents["f1"].poll() is None, (tmp_path / "f1.log").read_text()[-2000:]
            time.sleep(0.5)

    with LeaderForger(zp, ["leader", "f1"]) as forger:
        # 1. the adversary's state: true altitude and climb rate, zeta 40 m above
        t0 = time.time()
        sent = forger.forge(FORGE_S, LIE_M, 0.0)
        t1 = time.time()
        fly_until(t1 + 8.0)  # the quarantine (5 s) ends, the leader is followed again
        # 2. a consistent state 100 m above the truth: what does telemetry report?
        t2 = time.time()
        forger.forge(1.0, 100.0, 100.0)
        t3 = time.time()
    fly_until(t3 + 3.0)
    f1_at_stop = _telemetry(tmp_path / "f1.jsonl")[-1]["t"]
    for p in agents.values():
        p.send_signal(signal.SIGTERM)
    for aid, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]

    lead = _telemetry(tmp_path / "leader.jsonl")
    recs = read_records(tmp_path / "f1.jsonl")
    f1 = [r for r in recs if r["type"] == "telemetry" and t0 - 1.0 <= r["t"] <= f1_at_stop]
    lt = np.array([r["t"] for r in lead])
    la = np.array([r["altitude_m"] for r in lead])
    est_err = np.array([r["zeta"][0] - np.interp(r["t"], lt, la) for r in f1])
    alt_err = np.array([r["altitude_m"] - 1.0 - np.interp(r["t"], lt, la) for r in f1])
    last = next(r for r in reversed(f1) if r["t"] <= t2)
    during2 = [r for r in f1 if t2 + 0.2 <= r["t"] <= t3 + 0.2]
    fe = [r["formation_error_m"] for r in during2]
    raw = [r["formation_error_raw_leader_m"] for r in during2
           if r.get("formation_error_raw_leader_m") is not None]
    modes = [r["mode"] for r in recs if r["type"] == "failsafe"]
    quarantined = [r for r in recs if r["type"] == "neighbour_quarantined"]
    print(json.dumps({
        "forged_samples": sent, "forge_s": round(t1 - t0, 2),
        "max_estimate_error_m": round(float(np.abs(est_err).max()), 3),
        "max_altitude_error_m": round(float(np.abs(alt_err).max()), 3),
        "implausible_states": last.get("implausible_states"),
        "neighbour_quarantines": last.get("neighbour_quarantines"),
        "quarantine_events": [(q["sender"], q["reasons"]) for q in quarantined],
        "failsafe_modes": modes,
        "during_100m_lie": {
            "formation_error_m_max_abs": round(max(abs(x) for x in fe), 3) if fe else None,
            "formation_error_raw_leader_m_min": round(min(raw), 2) if raw else None,
            "implausible_states": f1[-1].get("implausible_states"),
        },
    }))
    assert len(f1) > 50
    # the follower's leader estimate and its altitude did not follow the lie
    assert np.abs(est_err).max() < 1.0
    assert np.abs(alt_err).max() < 1.5
    # it dropped the forged samples, counted them by reason and reported the liar once
    assert last["implausible_states"]["zeta"] >= 5
    assert [q["sender"] for q in quarantined if q["t"] < t2] == ["leader"]
    assert last["neighbour_quarantines"] == 1
    # 2. the formation error reported is against what f1 flies on, not the raw leader state;
    # the raw one is there under its own name and shows the lie
    assert len(fe) >= 5
    assert max(abs(x) for x in fe) < 1.0
    assert raw and min(raw) < -90.0
    assert f1[-1]["implausible_states"]["altitude"] >= 1
