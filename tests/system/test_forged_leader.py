"""Issue #14, item 2, end to end: a leader and a follower agent fly on sitl-mock with Zenoh
peers on loopback (no ACL: anyone on the network may publish).  A forger's own zenoh session
publishes states under the leader's name for 2 s, 20 Hz, each carrying the leader's *true*
altitude and climb rate (read from the bus just before) with ``zeta`` 40 m above it and a
sequence number above the leader's.  The follower's leader estimate must not move, and it
must count and report what it dropped."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

FORGE_S = 2.0
LIE_M = 40.0


def _telemetry(path: Path) -> list[dict]:
    return [r for r in read_records(path) if r["type"] == "telemetry"] if path.exists() else []


def test_a_forged_leader_state_with_a_true_altitude_and_zeta_40_m_off_moves_no_follower(
    tmp_path: Path, procs: Procs
) -> None:
    import zenoh

    from swarm_service.bus import BusConfig, Role, State, SwarmWatcher, encode, parse_endpoints
    from swarm_service.bus.session import to_zenoh_config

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

    eps = tuple(parse_endpoints([f"tcp/127.0.0.1:{p}" for p in zp]))
    forger = zenoh.open(to_zenoh_config(BusConfig(connect=eps, listen=())))
    try:
        with SwarmWatcher(BusConfig(connect=eps, listen=()), swarm="t",
                          members=["leader", "f1"]) as eye:
            pub = forger.declare_publisher("swarm/t/leader/state")
            t_end = time.monotonic() + 10
            while not (pub.matching_status.matching and eye.latest_state("leader")):
                assert time.monotonic() < t_end, "the forger found no subscriber"
                time.sleep(0.05)
            t0 = time.time()
            sent = 0
            while time.time() < t0 + FORGE_S:
                got = eye.latest_state("leader")
                assert got is not None
                true, _ = got
                lie = State(Role.LEADER, (true.body.altitude_m + LIE_M, true.body.vz_mps), 0,
                            true.body.altitude_m, true.body.vz_mps)
                pub.put(encode(lie, sender="leader", seq=true.seq + 10**9 + sent,
                               sent_at_s=time.time()))
                sent += 1
                time.sleep(0.05)
            t1 = time.time()
    finally:
        forger.close()

    t_stop = time.monotonic() + 60
    f1_at_stop = 0.0
    while True:  # fly on 8 s after the forgery
        tel = _telemetry(tmp_path / "f1.jsonl")
        if tel and tel[-1]["t"] >= t1 + 8.0:
            f1_at_stop = tel[-1]["t"]
            break
        assert time.monotonic() < t_stop
        assert agents["f1"].poll() is None, (tmp_path / "f1.log").read_text()[-2000:]
        time.sleep(0.5)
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
    last = f1[-1]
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
    }))
    assert len(f1) > 50
    # the follower's leader estimate and its altitude did not follow the lie
    assert np.abs(est_err).max() < 1.0
    assert np.abs(alt_err).max() < 1.5
    # it dropped the forged samples, counted them by reason and reported the liar once
    assert last["implausible_states"]["zeta"] >= 5
    assert [q["sender"] for q in quarantined] == ["leader"]
    assert last["neighbour_quarantines"] == 1
