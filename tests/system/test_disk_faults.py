"""#14 (6, 7) with real processes: sitl-mock, a leader and a follower whose state directory and
run log live on a small tmpfs that fills up or is read-only.

These need root and mount(8) for the tmpfs (the ``disk_of`` fixture skips cleanly without);
the same faults are injected without root in tests/unit/test_agent_disk_faults.py.  The
follower's progress (stderr) goes to the normal temporary folder, where the test reads it;
the vehicle is watched as a ground station would, over the mock's second MAVLink link.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
GUIDED = 4  # ArduCopter custom mode


class Pair:
    """mock (2 vehicles) + leader + f1; f1's run log and state directory on ``disk``."""

    def __init__(self, tmp_path: Path, procs: Procs, disk: Path) -> None:
        self.dir, self.procs, self.disk = tmp_path, procs, disk
        self.base, self.gcs_base = free_port_block(2), free_port_block(2)
        self.zp = free_ports(2)
        self.cfg = write_config(tmp_path / "swarm.toml", self.base, self.zp, n_followers=1)
        self.f1_log = disk / "f1.jsonl"
        self.f1_state = disk / "state"

    def start(self) -> Pair:
        self.procs.start("mock", [*MOCK, "--instances", "2", "--base-port", str(self.base),
                                  "--ready-delay", "1", "--seed", "5", "--quiet",
                                  "--udp-out", f"127.0.0.1:{self.gcs_base}"],
                         self.dir / "mock.log")
        self.leader = self.procs.start("leader", [
            *SWARM, "agent", "--config", str(self.cfg), "--id", "leader", "--log",
            str(self.dir / "leader.jsonl")], self.dir / "leader.log")
        self.f1 = self.procs.start("f1", [
            *SWARM, "agent", "--config", str(self.cfg), "--id", "f1", "--log",
            str(self.f1_log), "--state-dir", str(self.f1_state)], self.dir / "f1.log")
        return self

    def f1_said(self) -> str:
        return (self.dir / "f1.log").read_text(errors="replace")

    def f1_recs(self) -> list[dict]:
        return read_records(self.f1_log) if self.f1_log.exists() else []

    def wait(self, what: str, done: Callable[[], object], timeout_s: float) -> object:
        """Poll ``done`` until it returns something truthy; both agents must stay alive."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = done()
            if got:
                return got
            for name, p in (("leader", self.leader), ("f1", self.f1)):
                assert p.poll() is None, (f"{name} exited with {p.returncode} waiting for "
                                          f"{what}:\n" + (self.dir / f"{name}.log").read_text(
                                              errors="replace")[-3000:])
            assert time.monotonic() < deadline, f"timed out waiting for {what}:\n" + \
                self.f1_said()[-3000:]
            time.sleep(0.25)

    def heartbeats(self, n: int, timeout_s: float = 15.0) -> list:
        """``n`` HEARTBEATs of f1's vehicle (SYSID 2), read as a ground station would."""
        from pymavlink import mavutil

        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.gcs_base + 10}",
                                       source_system=245, source_component=190)
        try:
            out: list = []
            deadline = time.monotonic() + timeout_s
            while len(out) < n and time.monotonic() < deadline:
                hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
                if hb is not None and hb.get_srcSystem() == 2 and hb.get_srcComponent() == 1:
                    out.append(hb)
            assert len(out) == n, f"only {len(out)} HEARTBEATs of vehicle 2"
            return out
        finally:
            m.close()


def telemetry(recs: list[dict]) -> list[dict]:
    return [r for r in recs if r["type"] == "telemetry"]


def test_an_agent_whose_disk_fills_in_flight_keeps_flying_lands_first_and_recovers_its_log(
        tmp_path: Path, disk_of: Callable, procs: Procs) -> None:
    disk = disk_of(4096)
    sw = Pair(tmp_path, procs, disk.path).start()
    sw.wait("f1 in flight", lambda: len(telemetry(sw.f1_recs())) >= 20, 120)

    disk.fill()  # today: OSError out of the tick, the agent dies mid-flight, no land command
    sw.wait("the run log warning", lambda: "cannot be written (No space left on device)"
            in sw.f1_said(), 30)
    flying = sw.heartbeats(3)  # 3 s of flight on a full disk, seen by a ground station
    assert all(hb.base_mode & ARMED and hb.custom_mode == GUIDED for hb in flying)
    assert sw.f1.poll() is None

    disk.free()
    gap = sw.wait("the run log to resume", lambda: next(
        (r for r in sw.f1_recs() if r["type"] == "log_gap"), None), 30)
    assert isinstance(gap, dict) and gap["lost_records"] > 0
    assert gap["error"] == "No space left on device"
    after = sw.wait("telemetry after the gap", lambda: [
        r for r in telemetry(sw.f1_recs()) if r["t"] > gap["t"]], 30)
    assert isinstance(after, list) and after[-1]["log_write_errors"] >= gap["lost_records"]
    assert "is written again" in sw.f1_said()
    print(f"full disk: {gap['lost_records']} run-log records lost while full, "
          f"log_write_errors = {after[-1]['log_write_errors']}")

    disk.fill()  # full again: landing must not depend on writing anything
    sw.f1.send_signal(signal.SIGTERM)
    assert sw.f1.wait(90) == 0, sw.f1_said()[-3000:]
    said = sw.f1_said()
    assert "landing (SIGTERM)" in said and "landed and disarmed" in said, said[-3000:]
    assert not sw.heartbeats(1)[0].base_mode & ARMED  # on the ground, disarmed
    disk.free()


def test_an_agent_on_a_read_only_state_dir_flies_learns_and_saves_when_it_can(
        tmp_path: Path, disk_of: Callable, procs: Procs) -> None:
    disk = disk_of(4096)
    sw = Pair(tmp_path, procs, disk.path)
    (sw.f1_state / "f1").mkdir(parents=True)
    disk.read_only()  # run log and gain store: EROFS from the start
    sw.start()
    # the operator's view over Zenoh: its JSON lines (and stderr) go to monitor.log
    mon = procs.start("monitor", [*SWARM, "monitor", "--config", str(sw.cfg), "--json",
                                  "--duration-s", "300"], tmp_path / "monitor.log")

    def f1_samples() -> list[dict]:
        out = []
        for line in (tmp_path / "monitor.log").read_text(errors="replace").splitlines():
            if not line.startswith("{"):
                continue
            try:
                d = json.loads(line)
            except ValueError:
                continue  # the line being written
            if d.get("type") == "telemetry" and d.get("agent") == "f1":
                out.append(d["fields"])
        return out

    # today: RunLog.__init__ raises EROFS and f1 exits before it connects
    sw.wait("the run log warning", lambda: "cannot be opened (Read-only file system)"
            in sw.f1_said(), 60)
    sw.wait("a failed gain save", lambda: "the accepted gain could not be saved"
            in sw.f1_said(), 150)

    def learning_on() -> dict | None:
        # the learner thread lives on after the failed save: it retries the save (every 5 s,
        # counted) while it keeps learning; a second accepted update is not required, since
        # whether a critic passes the guard within the wait is the learner's luck, not the
        # disk's (it failed once in a loaded full run)
        return next((s for s in reversed(f1_samples()) if s.get("gain_save_errors", 0) >= 2
                     and s.get("gain_updates_accepted", 0) >= 1), None)

    s = sw.wait("learning to go on after a failed save", learning_on, 120)
    assert isinstance(s, dict)
    assert s["learner_frozen"] is False and s["learner_error"] == ""
    assert s["log_write_errors"] > 0 and s["learner_dropped_samples"] < 50
    assert s["failsafe"] == "NOMINAL" and s["armed"] is True
    print(f"read-only state dir: {s['gain_updates_accepted']} updates accepted, "
          f"gain_save_errors = {s['gain_save_errors']}, log_write_errors = "
          f"{s['log_write_errors']}, learner_frozen = {s['learner_frozen']}")

    disk.read_only(False)
    # the gain store and the run log retry on their own clocks (every 5 s each): the store may
    # come back first, and then its "gain_saved" record is one of the records the still
    # read-only log drops and counts (CI: the wait for that record timed out). What the operator
    # sees is the agent's own line on stderr, and the log's gap record once it is written again.
    said = sw.wait("the gain saved once writable", lambda: re.search(
        r"the accepted gain is saved again \(after (\d+) failed saves", sw.f1_said()), 30)
    assert isinstance(said, re.Match) and int(said.group(1)) >= 2
    sw.wait("the run log written again", lambda: sw.f1_recs(), 30)
    recs = sw.f1_recs()
    assert recs[0]["type"] == "log_gap" and recs[0]["lost_records"] > 0
    logged = [r for r in recs if r["type"] == "gain_saved"]
    assert all(r["save_errors"] >= 2 for r in logged)
    g = GainStore(sw.f1_state / "f1", "f1").load()
    assert g is not None and g.source == "gain.json"
    sw.f1.send_signal(signal.SIGTERM)
    assert sw.f1.wait(90) == 0, sw.f1_said()[-3000:]
    # the gain in use at the end is the last accepted one (its "gain" record may have been
    # written while the log was read-only, i.e. dropped and counted): the store holds it
    flown = [r for r in read_records(sw.f1_log) if r["type"] == "telemetry"][-1]["K"]
    stored = GainStore(sw.f1_state / "f1", "f1").load()
    assert stored is not None and stored.payload["K"] == pytest.approx(flown)
    mon.send_signal(signal.SIGINT)
    try:
        mon.wait(20)
    except subprocess.TimeoutExpired:
        mon.kill()
