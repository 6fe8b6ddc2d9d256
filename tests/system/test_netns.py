"""Several hosts on one machine: Linux network namespaces made by the test.

Topology (addresses private to the namespaces; names unique per run)::

    lan ns: bridge ─┬─ router ns  10.77.0.1   swarm router (tcp/10.77.0.1:7447)
                    ├─ leader ns  10.77.0.11  swarm agent, zenoh client
                    ├─ f1 ns      10.77.0.12  swarm agent, zenoh client
                    └─ f2 ns      10.77.0.13  swarm agent, zenoh client
    mock ns: sitl-mock, one point-to-point link per agent host (10.78.<i>.1 <-> 10.78.<i>.2),
             standing in for each companion computer's serial line to its autopilot

The swarm must reach formation as on one host; then f2's LAN link goes down for 5 s (its
autopilot link stays up, as on a real drone that flies out of Wi-Fi range): the router drops
f2's liveliness token within a lease, f2's failsafe goes to LEADER_HOLD (leader lost), and
after the link comes back f2 rejoins, clears the failsafe and returns to formation.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

AGENTS = ("leader", "f1", "f2")
ROUTER_IP = "10.77.0.1"
MOCK_PORT = 5760
CUT_S = 5.0
LEASE_S = 1.0

FORMATION_RMS_M = 0.075
"""Formation-error bound before the cut and after recovery: the one-host bound for flying the
initial gain with exploration on (tests/system/test_agent_e2e.py, 7.5 cm)."""


RECOVERED_BY_S = 10.0
"""After the hold the formation point steps to where the leader went meanwhile (up to ~0.5 m
in 5 s of its profile); under the autopilot's jerk limit (ArduCopter's vertical channel since
#13) the follower flies that step on its large-signal gain K0 and is back in formation in
about 10 s, not 3 s as on the old mock's instant thrust (12.9 cm RMS 3-8 s after recovery
was measured on the new mock)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20,
                          check=check)  # fmt: skip


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _sweep_stale() -> None:
    """Delete namespaces left by an earlier run of this test that was killed (its pid is in the
    name and no longer runs)."""
    r = _ip("netns", "list", check=False)
    for line in r.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        parts = name.split("-")
        if len(parts) == 4 and parts[0] == "swt" and parts[1].isdigit() and not _pid_alive(
                int(parts[1])):
            _ip("netns", "del", name, check=False)


def namespaces_unavailable() -> str | None:
    """Why namespaces cannot be used here, or ``None``."""
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"swt-{os.getpid()}-probe-x"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"`ip netns add` fails as this user ({r.stderr.strip()}); run as root"
    _ip("netns", "del", probe, check=False)
    return None


class Lab:
    """The namespaces, veths and bridge of one test run; :meth:`close` deletes everything."""

    def __init__(self) -> None:
        self.tag = secrets.token_hex(2)
        self.names: list[str] = []

    def ns(self, role: str) -> str:
        return f"swt-{os.getpid()}-{self.tag}-{role}"

    def ifname(self, role: str, end: str) -> str:
        return f"v{self.tag}{role}{end}"[:15]

    def add(self, role: str) -> str:
        name = self.ns(role)
        _ip("netns", "add", name)
        self.names.append(name)
        _ip("-n", name, "link", "set", "lo", "up")
        return name

    def veth(self, a: str, a_if: str, b: str, b_if: str) -> None:
        _ip("link", "add", a_if, "netns", a, "type", "veth", "peer", "name", b_if, "netns", b)

    def build(self) -> None:
        lan = self.add("lan")
        _ip("-n", lan, "link", "add", "br0", "type", "bridge")
        _ip("-n", lan, "link", "set", "br0", "up")
        hosts = {"router": "10.77.0.1", "leader": "10.77.0.11", "f1": "10.77.0.12",
                 "f2": "10.77.0.13"}  # fmt: skip
        for role, addr in hosts.items():
            ns = self.add(role)
            host_if, br_if = self.ifname(role[:2], "h"), self.ifname(role[:2], "b")
            self.veth(ns, host_if, lan, br_if)
            _ip("-n", lan, "link", "set", br_if, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", host_if)
            _ip("-n", ns, "link", "set", host_if, "up")
        mock = self.add("mock")
        for i, role in enumerate(AGENTS):
            m_if, a_if = self.ifname(f"m{i}", "m"), self.ifname(f"m{i}", "a")
            self.veth(mock, m_if, self.ns(role), a_if)
            _ip("-n", mock, "addr", "add", f"10.78.{i}.1/24", "dev", m_if)
            _ip("-n", mock, "link", "set", m_if, "up")
            _ip("-n", self.ns(role), "addr", "add", f"10.78.{i}.2/24", "dev", a_if)
            _ip("-n", self.ns(role), "link", "set", a_if, "up")

    def lan_link(self, role: str, up: bool) -> None:
        _ip("-n", self.ns(role), "link", "set", self.ifname(role[:2], "h"),
            "up" if up else "down")  # fmt: skip

    def exec(self, role: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(role), *argv]

    def close(self) -> None:
        for name in reversed(self.names):
            _ip("netns", "del", name, check=False)
        self.names.clear()


@pytest.fixture
def lab() -> Iterator[Lab]:
    why = namespaces_unavailable()
    if why is not None:
        pytest.skip(f"multi-host test needs network namespaces: {why}")
    _sweep_stale()
    lab = Lab()
    try:
        lab.build()
        yield lab
    finally:
        lab.close()
        left = [n for n in _ip("netns", "list", check=False).stdout.split() if lab.tag in n]
        assert not left, f"namespaces left behind: {left}"


def write_config(path: Path) -> Path:
    lines = ["version = 1", "[swarm]", 'name = "nt"', f'state_dir = "{path.parent / "state"}"',
             "[zenoh]", 'mode = "client"', f'connect = ["tcp/{ROUTER_IP}:7447"]',
             f"lease_s = {LEASE_S}", "reconnect_max_s = 1.0", ""]  # fmt: skip
    offsets = {"leader": 0.0, "f1": 1.0, "f2": -1.0}
    for i, aid in enumerate(AGENTS):
        lines += ["[[agents]]", f'id = "{aid}"', f'role = "{"leader" if i == 0 else "follower"}"',
                  f'mavlink = "tcp:10.78.{i}.1:{MOCK_PORT + 10 * i}"', f"sysid = {i + 1}"]
        if i:
            lines += [f"offset_m = {offsets[aid]}",
                      "neighbours = [" + ", ".join(f'"{a}"' for a in AGENTS[:i]) + "]"]
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def telemetry(tmp: Path, aid: str) -> list[dict]:
    f = tmp / f"{aid}.jsonl"
    return [r for r in read_records(f) if r["type"] == "telemetry"] if f.exists() else []


def rms(tel: list[dict], t0: float, t1: float) -> float:
    e = np.array([r["formation_error_m"] for r in tel if t0 <= r["t"] <= t1
                  and r["formation_error_m"] is not None])  # fmt: skip
    assert e.size >= 10, f"only {e.size} telemetry samples in [{t0}, {t1}]"
    return float(np.sqrt(np.mean(e**2)))


def router_events(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def wait_until(what: str, pred, timeout_s: float, logs: Path) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            tails = {p.name: p.read_text()[-1500:] for p in sorted(logs.glob("*.log"))}
            raise AssertionError(f"timed out waiting for {what}: {tails}")
        time.sleep(0.2)


def test_swarm_over_namespaced_hosts_holds_formation_detects_a_cut_link_and_recovers(
    lab: Lab, procs: Procs, tmp_path: Path
) -> None:
    cfg = write_config(tmp_path / "swarm.toml")
    router_log = tmp_path / "router.log"
    procs.start("router", lab.exec("router", [*SWARM, "router", "--listen",
                                              f"tcp/{ROUTER_IP}:7447", "--lease-s", str(LEASE_S),
                                              "--json", "--table-s", "0"]), router_log)
    procs.start("mock", lab.exec("mock", [*MOCK, "--instances", "3", "--base-port",
                                          str(MOCK_PORT), "--bind", "0.0.0.0", "--ready-delay",
                                          "1", "--seed", "3", "--quiet"]), tmp_path / "mock.log")
    wait_until("the router to listen", lambda: any(
        e.get("event") == "start" for e in router_events(router_log)), 20, tmp_path)
    agents = {aid: procs.start(aid, lab.exec(aid, [*SWARM, "agent", "--config", str(cfg),
                                                   "--id", aid, "--log",
                                                   str(tmp_path / f"{aid}.jsonl")]),
                               tmp_path / f"{aid}.log")
              for aid in AGENTS}  # fmt: skip

    def flown(aid: str) -> float:
        assert agents[aid].poll() is None, (tmp_path / f"{aid}.log").read_text()[-2000:]
        tel = telemetry(tmp_path, aid)
        return tel[-1]["t_s"] if tel else 0.0

    # 1. formation over the namespaced network, agents as zenoh clients of the router
    wait_until("18 s of flight", lambda: min(flown(a) for a in AGENTS) >= 18.0, 75, tmp_path)
    joins = {e["agent"] for e in router_events(router_log) if e.get("event") == "join"}
    assert joins == set(AGENTS)
    t_cut = time.time()
    before = {a: rms(telemetry(tmp_path, a), t_cut - 8.0, t_cut) for a in ("f1", "f2")}

    # 2. f2's host loses its LAN link for CUT_S
    lab.lan_link("f2", up=False)
    time.sleep(CUT_S)
    lab.lan_link("f2", up=True)
    t_back = time.time()

    def f2_failsafe() -> list[dict]:
        return [r for r in read_records(tmp_path / "f2.jsonl") if r["type"] == "failsafe"]

    wait_until("f2 to clear its failsafe", lambda: any(
        r["mode"] == "NOMINAL" and r["t"] > t_back for r in f2_failsafe()), 20, tmp_path)
    t_nominal = next(r["t"] for r in f2_failsafe() if r["mode"] == "NOMINAL" and r["t"] > t_back)
    wait_until("15 s of flight after recovery", lambda: telemetry(tmp_path, "f2")[-1]["t"]
               >= t_nominal + RECOVERED_BY_S + 5.0, 30, tmp_path)  # fmt: skip

    # 3. land everyone, check clean exits
    for p in agents.values():
        p.send_signal(signal.SIGTERM)
    for aid, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{aid}.log").read_text()[-2000:]

    ev = router_events(router_log)
    leave = next(e for e in ev if e.get("event") == "leave" and e["agent"] == "f2"
                 and e["t"] > t_cut)  # fmt: skip
    rejoin = next(e for e in ev if e.get("event") == "join" and e["agent"] == "f2"
                  and e["t"] > leave["t"])  # fmt: skip
    hold = next(r for r in f2_failsafe() if r["mode"] == "LEADER_HOLD" and r["t"] > t_cut)
    tel_f2 = telemetry(tmp_path, "f2")
    after = rms(tel_f2, t_nominal + RECOVERED_BY_S, t_nominal + RECOVERED_BY_S + 5.0)
    during_f1 = rms(telemetry(tmp_path, "f1"), t_cut, t_back)
    held = [r["altitude_m"] for r in tel_f2 if hold["t"] <= r["t"] <= t_back]
    print(f"formation RMS before the cut: f1 {before['f1'] * 100:.1f} cm, f2 "
          f"{before['f2'] * 100:.1f} cm; f1 during the cut {during_f1 * 100:.1f} cm; "
          f"router saw f2 leave {leave['t'] - t_cut:.2f} s after the cut; f2 LEADER_HOLD "
          f"{hold['t'] - t_cut:.2f} s after the cut; f2 rejoined {rejoin['t'] - t_back:.2f} s "
          f"and NOMINAL {t_nominal - t_back:.2f} s after the link came back; f2 RMS "
          f"{after * 100:.1f} cm {RECOVERED_BY_S:g}-{RECOVERED_BY_S + 5:g} s after recovery; "
          f"hold altitude spread "
          f"{(max(held) - min(held)) * 100:.1f} cm")
    assert max(before.values()) <= FORMATION_RMS_M
    assert during_f1 <= FORMATION_RMS_M  # the rest of the swarm is unaffected
    assert leave["t"] - t_cut <= LEASE_S + 1.5  # liveliness gone within about one lease
    # the leader's liveliness token goes with the lease, and the follower holds at once
    # (without liveliness it would be leader_lost_s = 3 s of stale states)
    assert hold["t"] - t_cut <= LEASE_S + 1.5
    assert max(held) - min(held) < 0.3  # holding its formation altitude meanwhile
    # reconnect_max_s = 1 s: back within about a second, failsafe clear_s = 1 s later
    assert rejoin["t"] - t_back <= 3.0 and t_nominal - t_back <= 4.5
    assert after <= FORMATION_RMS_M
    lost = [r for r in read_records(tmp_path / "f2.jsonl") if r["type"] == "link"
            and not r["healthy"]]  # fmt: skip
    assert not lost, "the autopilot link must not be affected by the LAN cut"
