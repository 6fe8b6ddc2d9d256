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


def land_via_zenoh(zports: list[int], target: str) -> bool:
    """Send a ``land`` command to ``target`` as the operator, over a real Zenoh session."""
    from swarm_service.bus import BusConfig, Command, CommandName, SwarmWatcher, parse_endpoints

    cfg = BusConfig(connect=tuple(parse_endpoints([f"tcp/127.0.0.1:{p}" for p in zports])))
    with SwarmWatcher(cfg, swarm="t", members=["leader", "f1", "f2"]) as w:
        return w.send_command(target, Command(CommandName.LAND), timeout_s=10.0)


def fly(tmp_path: Path, procs: Procs, seconds: float, agent_args: tuple[str, ...] = (),
        land_via_command: str | None = None) -> dict[str, list[dict]]:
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
    if land_via_command is not None:
        assert land_via_zenoh(zp, land_via_command)
        assert agents[land_via_command].wait(60) == 0
    for p in agents.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for aid, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]
    out = {aid: read_records(tmp_path / f"{aid}.jsonl") for aid in agents}
    fly.last = (cfg, tmp_path)  # type: ignore[attr-defined]
    return out


def rms_tail(recs: list[dict], last_s: float) -> float:
    tel = [r for r in recs if r["type"] == "telemetry" and r["formation_error_m"] is not None]
    t_end = tel[-1]["t_s"]
    e = np.array([r["formation_error_m"] for r in tel if r["t_s"] >= t_end - last_s])
    return float(np.sqrt(np.mean(e**2)))


def true_riccati_gain(cfg_path: Path) -> np.ndarray:
    """Riccati gain of the vehicle the mock really is to a controller above it: the
    first-order lag and input gain fitted to its response (``sitl_mock.model``, asked the way
    ``swarm report`` asks it), with the config's weights."""
    from swarm_service.ops.report import mock_true_gain

    K = mock_true_gain(cfg_path)
    assert K is not None
    return K


GAIN_TOLERANCE = 0.5
"""Stated tolerance: after 80 s of flight on the mock (ArduCopter's vertical channel, SITL's
noise) the learned gain is within 50 % (relative Frobenius) of the Riccati gain of the
first-order model fitted to the mock's response, and closer to it than K0.  Measured
2026-12-17: 2.4 % and 32.5 % (the true model is a fit: the mock is not first order)."""


def test_three_agents_learn_hold_formation_land_and_resume_the_stored_gain(tmp_path, procs):
    logs = fly(tmp_path, procs, 80.0, land_via_command="f2")
    K_true = true_riccati_gain(fly.last[0])  # type: ignore[attr-defined]
    learned = 0
    for aid in ("f1", "f2"):
        recs = logs[aid]
        assert rms_tail(recs, 20.0) <= 0.05, aid
        gains = [r for r in recs if r["type"] == "gain"]
        tel = [r for r in recs if r["type"] == "telemetry"]
        if not any(g["accepted"] for g in gains):
            # Known limit (see the README): now and then one follower's critic stays biased
            # for the whole flight; the guard then keeps the initial gain, which must hold.
            assert gains and tel[0]["K"] == tel[-1]["K"], aid
            print(f"{aid}: no candidate passed the guard in 80 s; flew K0 throughout")
            continue
        learned += 1
        K = np.array(tel[-1]["K"])
        err = float(np.linalg.norm(K - K_true) / np.linalg.norm(K_true))
        print(f"{aid}: final gain {np.round(K, 3).tolist()} vs true {np.round(K_true, 3).tolist()}"
              f" -> relative error {err:.3f}; formation RMS {rms_tail(recs, 20.0) * 100:.2f} cm")
        K0 = np.array(next(r for r in recs if r["type"] == "telemetry")["K"])
        err0 = float(np.linalg.norm(K0 - K_true) / np.linalg.norm(K_true))
        assert err <= GAIN_TOLERANCE, aid
        assert err < err0, f"{aid}: learning did not move the gain towards the truth"
    assert learned >= 1, "no follower accepted a gain update"
    for aid in ("f1", "f2"):
        recs = logs[aid]
        # this mock runs ArduCopter's default GUID_TIMEOUT: read from the autopilot, warned about
        param = next(r for r in recs if r["type"] == "autopilot_param")
        assert param["name"] == "GUID_TIMEOUT" and param["value"] == pytest.approx(3.0)
        assert "warning: GUID_TIMEOUT is 3 s" in (tmp_path / f"{aid}.log").read_text()
        assert {"start", "telemetry", "land", "stop"} <= {r["type"] for r in recs}
        land = next(r for r in recs if r["type"] == "land")
        assert land["reason"] == ("land command from operator" if aid == "f2" else "SIGTERM")
    # a restarted follower resumes its stored gain and says so
    cfg, _ = fly.last  # type: ignore[attr-defined]
    who = next(a for a in ("f1", "f2") if any(r["type"] == "gain" and r["accepted"]
                                              for r in logs[a]))
    stored = np.array(next(r for r in reversed(logs[who])
                           if r["type"] == "gain" and r["accepted"])["new_K"])
    p = procs.start("again", [*SWARM, "agent", "--config", str(cfg), "--id", who, "--log",
                                 str(tmp_path / "again.jsonl")], tmp_path / "again.log")
    deadline = time.monotonic() + 60
    resume = None
    while resume is None and time.monotonic() < deadline:
        assert p.poll() is None, (tmp_path / "again.log").read_text()
        f = tmp_path / "again.jsonl"
        resume = next((r for r in read_records(f) if r["type"] == "resume"), None) \
            if f.exists() else None
        time.sleep(0.5)
    assert resume is not None, (tmp_path / "again.log").read_text()
    np.testing.assert_allclose(resume["K"], stored.ravel(), rtol=1e-9)
    assert "resumed stored gain" in (tmp_path / "again.log").read_text()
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
        assert tel[-1]["deadline_misses"] > 0
        # formation held on the (deliberately conservative) initial gain, exploration still on:
        # the bound is 7.5 cm here, against 5 cm once the learner has improved the gain
        assert rms_tail(recs, 8.0) <= 0.075


def test_killing_the_leader_makes_followers_hold_then_land(tmp_path, procs):
    """Leader process killed: its liveliness token goes -> hold at once -> land after 10 s."""
    base = free_port_block(3)
    zp = free_ports(3)
    cfg = write_config(tmp_path / "swarm.toml", base, zp)
    procs.start("mock", [*MOCK, "--instances", "3", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "5", "--quiet"], tmp_path / "mock.log")
    agents = {aid: procs.start(aid, [*SWARM, "agent", "--config", str(cfg), "--id", aid, "--log",
                                     str(tmp_path / f"{aid}.jsonl")], tmp_path / f"{aid}.log")
              for aid in ("leader", "f1", "f2")}

    def flying(aid: str) -> float:
        f = tmp_path / f"{aid}.jsonl"
        tel = [r for r in read_records(f) if r["type"] == "telemetry"] if f.exists() else []
        return tel[-1]["t_s"] if tel else 0.0

    deadline = time.monotonic() + 90
    while min(flying(a) for a in agents) < 8.0:
        assert time.monotonic() < deadline, "agents did not get airborne"
        time.sleep(0.5)
    t_kill = time.time()
    agents["leader"].send_signal(signal.SIGKILL)
    for aid in ("f1", "f2"):
        assert agents[aid].wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]
        recs = read_records(tmp_path / f"{aid}.jsonl")
        fs = [r for r in recs if r["type"] == "failsafe"]
        hold = next(r for r in fs if r["mode"] == "LEADER_HOLD")
        land = next(r for r in fs if r["mode"] == "LEADER_LAND")
        print(f"{aid}: hold {hold['t'] - t_kill:.2f} s and land {land['t'] - t_kill:.2f} s "
              "after the leader was killed")
        # the leader's liveliness token goes with its process (its TCP sessions reset), so
        # the hold comes at once; without it, after leader_lost_s (3 s) of stale states
        assert 0.0 <= hold["t"] - t_kill <= 3.5
        assert 9.5 <= land["t"] - t_kill <= 12.5
        assert next(r for r in recs if r["type"] == "land")["reason"] == "leader lost"
        # while holding, the follower kept its last formation altitude
        tel = [r for r in recs if r["type"] == "telemetry" and hold["t"] <= r["t"] <= land["t"]]
        alts = [r["altitude_m"] for r in tel]
        assert max(alts) - min(alts) < 0.3
