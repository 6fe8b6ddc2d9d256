"""#6 fault tests with real processes: sitl-mock, a leader and two followers, Zenoh on loopback.

Each test injects one kind of fault into a flying swarm and asserts what the agents did about
it (detection, the failsafe mode they went to, recovery) and that no learned gain was lost.
Times are wall-clock seconds from the run logs' ``t``; the figures are printed (``-s``) and
quoted in the README's reliability section.
"""

from __future__ import annotations

import contextlib
import math
import os
import selectors
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports, write_config

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

FORMATION_BOUND_M = 0.05
"""Formation error bound of the fault-free flight (also "back in formation")."""
RECOVERY_S = 10.0
"""After a recovery, back in formation (within FORMATION_BOUND_M for 3 s) within this long.
The step to make depends on how far the leader moved meanwhile (up to ~0.9 m in 9 s of its
profile), so a fixed-window RMS would measure the leader's profile as much as the agent."""


class Swarm:
    """mock + leader + f1 + f2 as separate processes; records read from their run logs."""

    def __init__(self, tmp_path: Path, procs: Procs, mock_args: tuple[str, ...] = (),
                 extra: str = "", connect: dict[str, list[str]] | None = None,
                 seed: int = 3, zports: list[int] | None = None) -> None:
        self.dir, self.procs = tmp_path, procs
        self.base = free_port_block(3)
        self.zp = zports or free_ports(3)
        self.gcs_base = free_port_block(3)
        """The mock's second link per vehicle (``--udp-out``), where the test talks as a GCS
        (its TCP port serves one client, the agent, like an ArduPilot serial port)."""
        self.cfg = write_config(tmp_path / "swarm.toml", self.base, self.zp, extra=extra,
                                connect=connect)
        self.mock_args, self.seed = mock_args, seed
        self.agents: dict[str, subprocess.Popen[bytes]] = {}

    def start(self) -> Swarm:
        self.procs.start("mock", [*MOCK, "--instances", "3", "--base-port", str(self.base),
                                  "--ready-delay", "1", "--seed", str(self.seed), "--quiet",
                                  "--udp-out", f"127.0.0.1:{self.gcs_base}", *self.mock_args],
                         self.dir / "mock.log")
        for aid in ("leader", "f1", "f2"):
            self.agents[aid] = self.procs.start(
                aid, [*SWARM, "agent", "--config", str(self.cfg), "--id", aid, "--log",
                      str(self.dir / f"{aid}.jsonl")], self.dir / f"{aid}.log")
        return self

    def recs(self, aid: str) -> list[dict]:
        f = self.dir / f"{aid}.jsonl"
        return read_records(f) if f.exists() else []

    def flown(self, aid: str) -> float:
        tel = [r for r in self.recs(aid) if r["type"] == "telemetry"]
        return tel[-1]["t_s"] if tel else 0.0

    def wait_flown(self, seconds: float, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while min(self.flown(a) for a in self.agents) < seconds:
            for aid, p in self.agents.items():
                assert p.poll() is None, (self.dir / f"{aid}.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "agents did not fly long enough"
            time.sleep(0.5)

    def gcs_port(self, aid: str) -> int:
        return self.gcs_base + 10 * ("leader", "f1", "f2").index(aid)

    def stop(self) -> None:
        for p in self.agents.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for aid, p in self.agents.items():
            assert p.wait(60) == 0, (self.dir / f"{aid}.log").read_text()[-3000:]


def set_vehicle_param(port: int, sysid: int, name: str, value: float) -> float:
    """PARAM_SET over a second MAVLink connection to the vehicle (as a GCS would); returns
    the wall time at which the vehicle echoed the new value."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                   source_component=190)
    try:
        m.wait_heartbeat(timeout=10)
        for _ in range(30):
            m.mav.param_set_send(sysid, 1, name.encode(), float(value),
                                 mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
                if msg is not None and msg.param_id == name and \
                        abs(msg.param_value - value) < 1e-6:
                    return time.time()
        raise AssertionError(f"{name}={value} never confirmed by the vehicle")
    finally:
        m.close()


def drop_vehicle_link(port: int, sysid: int, seconds: float) -> float:
    """Trigger the mock's one-shot SIM_LINK_DROP_S (all traffic of that vehicle stops, ours
    included, so there is no echo); returns the wall time of the last frame before the
    silence, i.e. when the drop began."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                   source_component=190)
    try:
        m.wait_heartbeat(timeout=10)
        m.mav.param_set_send(sysid, 1, b"SIM_LINK_DROP_S", float(seconds),
                             mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        echo = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
        assert echo is not None and echo.param_id == "SIM_LINK_DROP_S", "no PARAM_VALUE echo"
        t = time.time()
        assert m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.8 * seconds) is None, \
            "the vehicle kept talking: the link did not drop"
        return t
    finally:
        m.close()


class Cuttable:
    """A TCP forwarder 127.0.0.1:listen -> 127.0.0.1:target that can black-hole its traffic.

    While cut, bytes in both directions are read and discarded (connections stay open, as
    when a radio link fades), so only Zenoh's lease can notice.
    """

    def __init__(self, target: int) -> None:
        self.target = target
        self.lsock = socket.create_server(("127.0.0.1", 0))
        self.port = self.lsock.getsockname()[1]
        self.cut = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.lsock, selectors.EVENT_READ, None)
        peer: dict[socket.socket, socket.socket] = {}
        while not self._stop.is_set():
            for key, _ in sel.select(0.05):
                s = key.fileobj
                assert isinstance(s, socket.socket)
                if s is self.lsock:
                    c, _ = self.lsock.accept()
                    try:
                        u = socket.create_connection(("127.0.0.1", self.target), timeout=1)
                    except OSError:
                        c.close()
                        continue
                    for a, b in ((c, u), (u, c)):
                        a.setblocking(False)
                        peer[a] = b
                        sel.register(a, selectors.EVENT_READ, None)
                    continue
                try:
                    data = s.recv(65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                other = peer.get(s)
                if not data or other is None:
                    for x in (s, other):
                        if x is not None and x in peer:
                            sel.unregister(x)
                            peer.pop(x, None)
                            x.close()
                    continue
                if not self.cut.is_set():
                    with contextlib.suppress(OSError):
                        other.setblocking(True)
                        other.sendall(data)
                        other.setblocking(False)
        for x in list(peer):
            x.close()
        self.lsock.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


@pytest.fixture
def cuttables() -> Iterator[list[Cuttable]]:
    made: list[Cuttable] = []
    try:
        yield made
    finally:
        for c in made:
            c.close()


def telemetry(recs: list[dict], t0: float = -math.inf, t1: float = math.inf) -> list[dict]:
    return [r for r in recs if r["type"] == "telemetry" and t0 <= r["t"] <= t1]


def rms_error(recs: list[dict], t0: float, t1: float) -> float:
    e = [r["formation_error_m"] for r in telemetry(recs, t0, t1)
         if r["formation_error_m"] is not None and math.isfinite(r["formation_error_m"])]
    assert e, "no telemetry in that window"
    return float(np.sqrt(np.mean(np.square(e))))


def peak_error(recs: list[dict], t0: float, t1: float) -> float:
    e = [abs(r["formation_error_m"]) for r in telemetry(recs, t0, t1)
         if r["formation_error_m"] is not None and math.isfinite(r["formation_error_m"])]
    return max(e) if e else float("nan")


def back_in_formation(recs: list[dict], t0: float) -> float | None:
    """Seconds from ``t0`` until the formation error's RMS over the next 3 s (30 run-log
    samples at 10 Hz) is within FORMATION_BOUND_M; None if it never is."""
    tel = [r for r in telemetry(recs, t0) if r["formation_error_m"] is not None]
    for i, r in enumerate(tel):
        win = [x["formation_error_m"] for x in tel[i:i + 30]]
        if len(win) == 30 and float(np.sqrt(np.mean(np.square(win)))) <= FORMATION_BOUND_M:
            return round(float(r["t"] - t0), 2)
    return None


def first(recs: list[dict], after: float, **match: object) -> dict:
    for r in recs:
        if r["t"] >= after and all(r.get(k) == v for k, v in match.items()):
            return r
    raise AssertionError(f"no record {match} after {after}")


def accepted_gains(recs: list[dict]) -> list[dict]:
    return [r for r in recs if r["type"] == "gain" and r["accepted"]]


def gain_in_use(recs: list[dict], at: float) -> list[float]:
    """The K an agent reported last before ``at``."""
    return [r for r in telemetry(recs, t1=at)][-1]["K"]


def test_mavlink_link_drop_and_zenoh_partition_are_detected_and_recovered(
        tmp_path: Path, procs: Procs, cuttables: list[Cuttable]) -> None:
    """f1's autopilot link drops for 3 s (the mock's SIM_LINK_DROP_S); later f2 is cut off
    from every other agent for 5 s (its only Zenoh links go through black-holing forwarders;
    gossip is off so that it cannot find another way, the lease is 1 s).

    The vehicles run GUID_TIMEOUT = 1 s, as the README recommends for swarms: ArduPilot keeps
    flying the last acceleration target until then (with the default 3 s, f1 was measured up
    to 1.2 m off its slot when the link came back), then brakes and holds."""
    zp = free_ports(3)
    cut_leader, cut_f1 = Cuttable(zp[0]), Cuttable(zp[1])
    cuttables += [cut_leader, cut_f1]
    sw = Swarm(tmp_path, procs, extra="[zenoh]\ngossip_scouting = false\nlease_s = 1.0\n",
               mock_args=("--param", "GUID_TIMEOUT=1"),
               connect={"f2": [f"tcp/127.0.0.1:{cut_leader.port}",
                               f"tcp/127.0.0.1:{cut_f1.port}"]}, zports=zp)
    sw.start()
    sw.wait_flown(15.0)

    # --- 1. the MAVLink link of f1 drops for 3 s
    t_drop = drop_vehicle_link(sw.gcs_port("f1"), 2, 3.0)
    K_before = gain_in_use(sw.recs("f1"), t_drop)
    time.sleep(9.0)

    # --- 2. f2 is partitioned from all others for 5 s; meanwhile f1's autopilot stops its
    # 1 Hz HEARTBEAT for 15 s (position still streams): f1 asks for HEARTBEATs instead
    t_hb = set_vehicle_param(sw.gcs_port("f1"), 2, "SIM_HB_DROP_S", HB_DROP_S)
    t_cut = time.time()
    cut_leader.cut.set()
    cut_f1.cut.set()
    time.sleep(5.0)
    cut_leader.cut.clear()
    cut_f1.cut.clear()
    t_back = time.time()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        fs = [r for r in sw.recs("f2") if r["type"] == "failsafe" and r["t"] > t_back]
        if fs and fs[-1]["mode"] == "NOMINAL" and time.time() - fs[-1]["t"] > 14.0:
            break
        time.sleep(0.5)
    sw.stop()
    f1, f2 = sw.recs("f1"), sw.recs("f2")

    assert next(r for r in f1 if r["type"] == "autopilot_param")["value"] == pytest.approx(1.0)
    assert "GUID_TIMEOUT is" not in (tmp_path / "f1.log").read_text()  # 1 s: no warning
    lost = first(f1, t_drop - 0.5, type="failsafe", mode="LINK_LOST")
    resumed = first(f1, lost["t"], type="resume_control")
    detect, outage = lost["t"] - t_drop, resumed["t"] - t_drop
    link_ok = first(f1, lost["t"], type="link", healthy=True)
    during = telemetry(f1, lost["t"] + 0.05, link_ok["t"] - 0.05)
    assert during and not any(r["healthy"] for r in during)
    # between the link coming back and the next HEARTBEAT the agent waits, passive
    assert link_ok["t"] <= resumed["t"]
    after = rms_error(f1, resumed["t"] + 3.0, resumed["t"] + 8.0)
    back = back_in_formation(f1, resumed["t"])
    print(f"link drop: f1 detected after {detect:.2f} s, resumed control {outage:.2f} s after "
          f"the drop began; peak error {peak_error(f1, t_drop, resumed['t'] + 3) * 100:.1f} cm,"
          f" back in formation {back} s after resuming, RMS {after * 100:.2f} cm from 3 s to "
          "8 s after")
    assert 0.0 < detect <= 1.5
    # the 3 s drop, then a fresh HEARTBEAT to re-read the mode (asked for at once: the last
    # one is older than 2.5 s); 2.9: t_drop is read on the GCS side, a little after the cut
    assert 2.9 <= outage <= 5.0
    assert back is not None and back <= RECOVERY_S
    K_after = gain_in_use(f1, resumed["t"] + 0.5)
    later = [g["new_K"] for g in accepted_gains(f1) if t_drop <= g["t"] <= resumed["t"] + 0.5]
    assert K_after == K_before or K_after in later, "the gain in use was lost over the outage"
    assert not [r for r in sw.recs("f2") if r["type"] == "failsafe"
                and t_drop <= r["t"] <= t_cut]  # f2 still had the leader directly

    hold = first(f2, t_cut, type="failsafe", mode="LEADER_HOLD")
    nominal = first(f2, t_back, type="failsafe", mode="NOMINAL")
    alts = [r["altitude_m"] for r in telemetry(f2, hold["t"], nominal["t"])]
    after2 = rms_error(f2, nominal["t"] + 3.0, nominal["t"] + 8.0)
    back2 = back_in_formation(f2, nominal["t"])
    print(f"partition: f2 held {hold['t'] - t_cut:.2f} s after the cut (lease 1 s), back to "
          f"NOMINAL {nominal['t'] - t_back:.2f} s after the links returned; altitude span "
          f"while holding {(max(alts) - min(alts)) * 100:.1f} cm; back in formation {back2} s "
          f"after NOMINAL, RMS {after2 * 100:.2f} cm from 3 s to 8 s after")
    assert hold["t"] - t_cut <= 2.5
    assert nominal["t"] - t_back <= 10.0
    assert max(alts) - min(alts) < 0.3
    assert back2 is not None and back2 <= RECOVERY_S
    assert not [r for r in f2 if r["type"] == "land" and r["t"] < t_back + 5]  # never landed
    for aid in ("f1", "f2"):
        assert {"gain", "stop"} <= {r["type"] for r in sw.recs(aid)}

    quiet = telemetry(f1, t_hb + 0.5, t_hb + HB_DROP_S)
    asked = quiet[-1]["heartbeat_requests"] - quiet[0]["heartbeat_requests"]
    worst = max(r["heartbeat_age_s"] for r in quiet)
    print(f"periodic HEARTBEAT off for {HB_DROP_S:.0f} s: f1 asked for {asked} HEARTBEATs, "
          f"oldest HEARTBEAT {worst:.2f} s (timeout 5 s), "
          f"{sum(not r['healthy'] for r in quiet)} unhealthy ticks")
    assert asked >= 4 and worst < 4.0
    assert all(r["healthy"] for r in quiet)
    assert not [r for r in f1 if r["type"] in ("failsafe", "link")
                and t_hb <= r["t"] <= t_hb + HB_DROP_S]


HB_DROP_S = 15.0
"""How long f1's autopilot withholds its periodic HEARTBEAT in the link/partition test."""


def test_twenty_percent_loss_and_50_ms_jitter_on_every_autopilot_link(tmp_path: Path,
                                                                      procs: Procs) -> None:
    sw = Swarm(tmp_path, procs, mock_args=("--param", "SIM_LOSS_PCT=20", "--param",
                                           "SIM_JIT_MS=50"), seed=11).start()
    sw.wait_flown(35.0)
    sw.stop()
    for aid in ("f1", "f2"):
        recs = sw.recs(aid)
        tel = telemetry(recs)
        t_end = tel[-1]["t"]
        e = rms_error(recs, t_end - 15.0, t_end)
        links = [r for r in recs if r["type"] == "failsafe" and r["mode"] == "LINK_LOST"]
        print(f"{aid} under 20 % loss + 50 ms jitter: formation RMS {e * 100:.2f} cm over the "
              f"last 15 s; {len(accepted_gains(recs))} gain updates accepted; "
              f"{len(links)} link-lost events")
        assert e <= LOSSY_BOUND_M, aid
        # the 25 Hz position stream never goes 1 s silent at 20 % loss, and five 1 Hz
        # HEARTBEATs lost in a row (p = 0.2^5 per second, ~3 % of runs before the agent asked
        # for overdue HEARTBEATs) no longer reach the 5 s timeout
        assert not links, aid


LOSSY_BOUND_M = 0.08
"""Stated bound under 20 % loss and 50 ms jitter (measured 2-4 cm; see the README)."""


def _agent_pid(config: Path, aid: str) -> int | None:
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            argv = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"agent" in argv and str(config).encode() in argv and aid.encode() in argv:
            return int(d)
    return None


def test_kill_9_follower_is_restarted_by_the_supervisor_and_resumes_its_gain(
        tmp_path: Path, procs: Procs) -> None:
    base = free_port_block(3)
    cfg = write_config(tmp_path / "swarm.toml", base, free_ports(3))
    run = tmp_path / "run"
    launch = procs.start("launch", [*SWARM, "launch", str(cfg), "--with-mock", "--run-dir",
                                    str(run)], tmp_path / "launch.log")
    logs = run / "agents"

    def recs(aid: str) -> list[dict]:
        f = logs / f"{aid}.jsonl"
        return read_records(f) if f.exists() else []

    deadline = time.monotonic() + 120
    who = None
    while who is None:
        assert launch.poll() is None, (tmp_path / "launch.log").read_text()[-3000:]
        assert time.monotonic() < deadline, "no follower accepted a gain update in time"
        who = next((a for a in ("f1", "f2") if accepted_gains(recs(a))
                    and telemetry(recs(a)) and telemetry(recs(a))[-1]["t_s"] > 20), None)
        time.sleep(0.5)
    time.sleep(2.0)
    # Kill it while it is not commanding a descent near the ground: the vehicle flies the
    # last acceleration target until GUID_TIMEOUT (1 s here) whatever any agent does, and a
    # descent then can put it on the ground before the restarted agent is up (that was seen
    # with 3 s; the agent then takes off again, which is not what this test is about).
    deadline = time.monotonic() + 30
    while True:
        last = telemetry(recs(who))[-1]
        if last["altitude_m"] >= 1.2 and last["a_up_mps2"] >= -0.2:
            break
        assert time.monotonic() < deadline, "never a calm moment to kill the follower"
        time.sleep(0.05)
    pid = _agent_pid(cfg, who)
    assert pid is not None
    stored = accepted_gains(recs(who))[-1]["new_K"]
    t_kill = time.time()
    os.kill(pid, signal.SIGKILL)

    deadline = time.monotonic() + 60
    takeover = None
    while takeover is None:
        assert time.monotonic() < deadline, (logs / f"{who}.log").read_text()[-3000:]
        takeover = next((r for r in recs(who) if r["type"] == "takeover" and r["t"] > t_kill),
                        None)
        time.sleep(0.5)
    start = first(recs(who), t_kill, type="start")
    resume = first(recs(who), t_kill, type="resume")
    time.sleep(16.0)
    launch.send_signal(signal.SIGTERM)
    assert launch.wait(90) == 0, (tmp_path / "launch.log").read_text()[-3000:]
    r = recs(who)
    np.testing.assert_allclose(resume["K"], stored, rtol=1e-12)  # gains lost: zero
    first_K = telemetry(r, takeover["t"])[0]["K"]
    np.testing.assert_allclose(first_K, stored, rtol=1e-12)
    after = rms_error(r, takeover["t"] + 6.0, takeover["t"] + 16.0)
    back = back_in_formation(r, takeover["t"])
    gap = peak_error(r, takeover["t"], takeover["t"] + 6.0)
    print(f"kill -9 {who}: restarted {start['t'] - t_kill:.2f} s after the kill, back in "
          f"control (takeover at {takeover['altitude_m']:.2f} m) after "
          f"{takeover['t'] - t_kill:.2f} s with the stored gain (generation "
          f"{resume['generation']}); peak error {gap * 100:.1f} cm in the first 6 s, back in "
          f"formation {back} s after the takeover, RMS {after * 100:.2f} cm from 6 s to 16 s "
          "after")
    assert takeover["t"] - t_kill <= 20.0
    # back in formation within the flight; how soon is a matter of where the kill caught the
    # vehicle and of the machine's load (a loaded CI run: 4.9 s without control, a 32 cm peak,
    # back after 11.5 s), so the recovery time is asserted on simulated time, seeded, in
    # tests/mock/test_swarmsim.py (the restart scenario)
    assert back is not None
    assert "restart" in (tmp_path / "launch.log").read_text().lower()
    # `swarm launch --with-mock` gives the mock the swarm setting GUID_TIMEOUT = 1 s, and the
    # agent read it from the autopilot (so no warning)
    param = next(x for x in r if x["type"] == "autopilot_param")
    assert param["name"] == "GUID_TIMEOUT" and param["value"] == pytest.approx(1.0)
    assert "warning: GUID_TIMEOUT" not in (logs / f"{who}.log").read_text()


def test_a_30_percent_payload_drop_is_absorbed_by_the_autopilot_and_costs_no_learning(
        tmp_path: Path, procs: Procs) -> None:
    """f1 loses 30 % of its mass in flight (SIM_MASS_PCT = -30).  ArduCopter's vertical
    channel (the mock's since #13) takes it out itself: its acceleration loop's integrator
    (PSC_ACCZ_I) and the hover-throttle learning bring the vehicle back to answering the
    commanded acceleration within about a second, so for the agent the vehicle did not change:
    a short disturbance (0.17 m/s² in its filter's estimate, measured), below the payload
    monitor's 0.3 m/s².  What must happen: a bounded bump, back in formation, no plant change
    declared, learning not frozen and going on.  (On the old mock, whose autopilot kept its
    nominal mass, the same drop was a lasting 1.43x input gain and +4.2 m/s², which the
    monitor detected and identified; its mechanism stays covered by
    tests/unit/test_control_readapt.py.)"""
    sw = Swarm(tmp_path, procs, seed=7).start()
    sw.wait_flown(35.0)
    t_change = set_vehicle_param(sw.gcs_port("f1"), 2, "SIM_MASS_PCT", -30.0)
    sw.wait_flown(35.0 + 30.0, timeout_s=90)
    sw.stop()
    f1 = sw.recs("f1")
    before = rms_error(f1, t_change - 10.0, t_change)
    peak = peak_error(f1, t_change, t_change + 10.0)
    after = rms_error(f1, t_change + 15.0, t_change + 30.0)
    tel = telemetry(f1, t_change)
    back = back_in_formation(f1, t_change)
    changes = [r for r in f1 if r["type"] == "plant_change" and r["t"] > t_change]
    accepted_after = [g for g in accepted_gains(f1) if g["t"] > t_change]
    print(f"mass -30 %: formation RMS {before * 100:.2f} cm before, peak {peak * 100:.1f} cm "
          f"in the 10 s after, back in formation after {back} s, RMS {after * 100:.2f} cm from "
          f"15 s to 30 s after; plant changes declared {len(changes)}; "
          f"{len(accepted_after)} updates accepted after the drop")
    assert peak <= 0.15
    assert back is not None and back <= 10.0
    assert after <= MASS_CHANGE_BOUND_M
    assert not changes
    assert tel[-1]["learner_frozen"] is False
    assert not [r for r in f1 if r["type"] == "land" and r["t"] < tel[-1]["t"] - 1]


MASS_CHANGE_BOUND_M = 0.05
"""Formation RMS 15-30 s after a 30 % payload drop."""
