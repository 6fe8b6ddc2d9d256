"""The GCS-failsafe backstop (issue #13, item 5): with ``MAV_GCS_SYSID`` set to the vehicle's
own SYSID, ArduPilot's FS_GCS counts the agent's HEARTBEATs (system = the vehicle's SYSID,
component 191), so an agent killed in flight gets its drone landed by the autopilot
FS_GCS_TIMEOUT later.  With the default MAV_GCS_SYSID (255) the agent warns at start that the
failsafe does not see it."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
LAND = 9  # ArduCopter custom mode


def _flown(path: Path) -> float:
    tel = [r for r in read_records(path) if r["type"] == "telemetry"] if path.exists() else []
    return tel[-1]["t_s"] if tel else 0.0


def test_a_killed_agent_is_landed_by_the_gcs_failsafe_that_counts_its_heartbeat(
        tmp_path: Path, procs: Procs) -> None:
    from pymavlink import mavutil

    base, gcs_base = free_port_block(2), free_port_block(2)
    zp = free_ports(2)
    cfg = write_config(tmp_path / "swarm.toml", base, zp, n_followers=1)
    procs.start("mock", [*MOCK, "--instances", "2", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "5", "--quiet", "--udp-out", f"127.0.0.1:{gcs_base}",
                         "--param", "FS_GCS_ENABLE=5", "--param", "FS_GCS_TIMEOUT=3",
                         "--param", "1:MAV_GCS_SYSID=2"], tmp_path / "mock.log")
    agents = {aid: procs.start(aid, [*SWARM, "agent", "--config", str(cfg), "--id", aid, "--log",
                                     str(tmp_path / f"{aid}.jsonl")], tmp_path / f"{aid}.log")
              for aid in ("leader", "f1")}
    deadline = time.monotonic() + 90
    while min(_flown(tmp_path / f"{a}.jsonl") for a in agents) < 8.0:
        for aid, p in agents.items():
            assert p.poll() is None, (tmp_path / f"{aid}.log").read_text()[-2000:]
        assert time.monotonic() < deadline, "agents did not get airborne"
        time.sleep(0.5)
    # the leader's vehicle counts 255 (no GCS here): its agent says the failsafe can't see it
    assert "counts HEARTBEATs from system 255" in (tmp_path / "leader.log").read_text()
    assert "counts HEARTBEATs" not in (tmp_path / "f1.log").read_text()
    f1_limits = next(r for r in read_records(tmp_path / "f1.jsonl")
                     if r["type"] == "autopilot_limits")
    assert f1_limits["gcs_failsafe"] and f1_limits["gcs_sysid"] == 2

    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_base + 10}", source_system=245,
                                   source_component=190)
    try:
        agents["f1"].send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        modes: list[tuple[float, int, bool]] = []
        while time.monotonic() < t_kill + 30:
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is None or hb.get_srcSystem() != 2 or hb.get_srcComponent() != 1:
                continue
            modes.append((time.monotonic() - t_kill, hb.custom_mode, bool(hb.base_mode & ARMED)))
            if not modes[-1][2]:
                break
    finally:
        m.close()
    land_at = next((t for t, mode, _ in modes if mode == LAND), None)
    assert land_at is not None, modes
    assert 2.0 <= land_at <= 6.0, modes  # FS_GCS_TIMEOUT (3 s) after the last HEARTBEAT
    assert not modes[-1][2], "the failsafe landed and disarmed the vehicle"
    agents["leader"].send_signal(signal.SIGTERM)
    assert agents["leader"].wait(60) == 0
