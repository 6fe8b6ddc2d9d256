"""End to end with MAVLink 2 signing: a real ``swarm agent`` and a real ``sitl-mock``, both
given the same key file; then an agent with the wrong key."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

KEY = bytes(range(90, 122))


def _key(path: Path, key: bytes) -> Path:
    path.write_bytes(key)
    path.chmod(0o600)
    return path


def _agent_telemetry(zport: int) -> dict:
    """The leader's latest telemetry, read as the operator over a real Zenoh session."""
    from swarm_service.bus import BusConfig, SwarmWatcher, parse_endpoints

    bus = BusConfig(connect=tuple(parse_endpoints([f"tcp/127.0.0.1:{zport}"])))
    with SwarmWatcher(bus, swarm="t", members=["leader"]) as w:
        end = time.monotonic() + 15.0
        while time.monotonic() < end:
            got = w.latest_telemetry("leader")
            if got is not None:
                return dict(got[0].body.fields)
            time.sleep(0.1)
    raise AssertionError("no telemetry from the leader over Zenoh")


def test_signed_agent_flies_a_signed_mock_and_a_wrong_key_is_refused(tmp_path, procs: Procs):
    base = free_port_block(1)
    key = _key(tmp_path / "swarm.key", KEY)
    zports = free_ports(1)
    cfg = write_config(tmp_path / "swarm.toml", base, zports, n_followers=0,
                       extra=f'[mavlink]\nsigning_key_file = "{key}"\n'
                             "[timing]\nconnect_timeout_s = 3.0\n")
    mock = procs.start("mock", [*MOCK, "--base-port", str(base), "--ready-delay", "1",
                                "--signing-key-file", str(key)], tmp_path / "mock.log")
    log = tmp_path / "leader.jsonl"
    agent = procs.start("leader", [*SWARM, "agent", "--config", str(cfg), "--id", "leader",
                                   "--log", str(log)], tmp_path / "leader.log")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert agent.poll() is None, (tmp_path / "leader.log").read_text()
        tel = [r for r in read_records(log) if r["type"] == "telemetry"] if log.exists() else []
        if tel and tel[-1]["t_s"] >= 3.0:
            break
        time.sleep(0.3)
    else:
        raise AssertionError((tmp_path / "leader.log").read_text()[-2000:])
    fields = _agent_telemetry(zports[0])
    assert fields["mavlink_signing"] is True
    assert fields["sig_rejected"] == {"unsigned": 0, "bad": 0, "replayed": 0, "stale": 0}
    agent.send_signal(signal.SIGTERM)
    assert agent.wait(60) == 0, (tmp_path / "leader.log").read_text()[-2000:]
    recs = read_records(log)
    (counters,) = [r for r in recs if r["type"] == "link_counters"]
    assert counters["sig_accepted"] > 100 and counters["sig_bad"] == 0
    assert counters["sig_unsigned"] == counters["sig_replayed"] == 0
    assert max(r["altitude_m"] for r in recs if r["type"] == "telemetry") > 1.5
    stored = (tmp_path / "state" / "leader" / "signing_timestamp").read_text()
    assert int(stored) > 0

    # the same vehicle, an agent with another key: no heartbeat is ever accepted
    wrong = _key(tmp_path / "wrong.key", bytes(32))
    cfg2 = write_config(tmp_path / "wrong.toml", base, free_ports(1), n_followers=0,
                        extra=f'[mavlink]\nsigning_key_file = "{wrong}"\n'
                              "[timing]\nconnect_timeout_s = 3.0\n")
    bad = procs.start("wrong", [*SWARM, "agent", "--config", str(cfg2), "--id", "leader",
                                "--log", str(tmp_path / "wrong.jsonl")], tmp_path / "wrong.log")
    assert bad.wait(60) != 0
    err = (tmp_path / "wrong.log").read_text()
    assert "no autopilot HEARTBEAT" in err and "bad signature" in err and "same key" in err

    mock.send_signal(signal.SIGTERM)
    assert mock.wait(30) == 0
    out = (tmp_path / "mock.log").read_text()
    (line,) = [s for s in out.splitlines() if "I0 signing:" in s]
    # the wrong-key agent never sent a frame: it waits for a heartbeat it can trust first
    assert "rejected unsigned 0, bad signature 0, replayed 0, stale new stream 0" in line
    for name in ("mock.log", "leader.log", "wrong.log", "leader.jsonl", "swarm.toml"):
        text = (tmp_path / name).read_text()
        assert KEY.hex() not in text and bytes(32).hex() not in text
