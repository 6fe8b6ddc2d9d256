"""``swarm monitor`` against real zenoh sessions on loopback: two AgentBus instances publish
agent-shaped telemetry, the monitor runs as a real subprocess (``python -m
swarm_service.ops.monitor``) with ``--json`` and ``--prometheus``, and is stopped with SIGINT."""

from __future__ import annotations

import json
import os
import queue
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from prometheus_client.parser import text_string_to_metric_families

from swarm_service.bus import AgentBus, BusConfig, Endpoint, GainEvent, Protocol

pytestmark = [pytest.mark.multiproc, pytest.mark.slow]

SWARM = "montest"
MEMBERS = ("leader", "f1")


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports on 127.0.0.1 from 20000-32000 that are bindable right now
    (outside the ephemeral range, so a zenoh connect from elsewhere cannot be sitting on one)."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    out: list[int] = []
    for _ in range(500):
        port = rng.randint(20000, 32000)
        if port in out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        out.append(port)
        if len(out) == n:
            return out
    raise RuntimeError("no free ports in 20000-32000")


def ep(port: int) -> Endpoint:
    return Endpoint(Protocol.TCP, "127.0.0.1", port)


def telemetry(role: str, ticks: int, misses: int, accepted: int,
              rejected: dict[str, int]) -> dict[str, Any]:
    """Shaped like swarm_service.agent.runner.Agent.telemetry()."""
    d: dict[str, Any] = {
        "role": role, "mode": "GUIDED", "armed": True, "altitude_m": 2.5,
        "formation_error_m": 0.03, "ticks": ticks, "overruns": 0, "skipped": 0,
        "tick_p50_ms": 0.6, "tick_p99_ms": 2.0, "tick_rate_hz": 20.0,
        "deadline_misses": misses, "gain_updates_accepted": accepted,
        "gain_updates_rejected": sum(rejected.values()), "rejected_by_reason": rejected,
        "learner_frozen": False, "learner_dropped_samples": 0, "last_update_age_s": 0.8,
        "neighbour_age_s": {} if role == "leader" else {"leader": 0.05},
        "heartbeat_age_s": 0.4, "position_age_s": 0.05, "healthy": True, "learner": "rls",
        "bus_dropped": 0, "zenoh_alive": ["leader", "f1"],
    }  # fmt: skip
    if role == "follower":
        d["K"] = [0.5, 1.0, 2.0, 1.0]
        d["gain_rel_err"] = 0.1
    return d


class Publisher:
    """Publishes one agent's telemetry at 10 Hz from a thread; ``fields`` may be swapped."""

    def __init__(self, bus: AgentBus, make: Callable[[int], dict[str, Any]]) -> None:
        self.bus = bus
        self.make = make
        self.stop = threading.Event()
        self.ticks = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(0.1):
            self.ticks += 2
            self.bus.publish_telemetry(self.make(self.ticks))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


class MonitorProc:
    """The monitor subprocess with a reader thread: stdout lines arrive on a queue."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "swarm_service.ops.monitor", *argv],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: queue.Queue[str] = queue.Queue()
        assert self.proc.stdout is not None
        out = self.proc.stdout
        threading.Thread(target=lambda: [self.lines.put(s) for s in out], daemon=True).start()
        self.seen: list[str] = []

    def wait_json(self, pred: Callable[[dict[str, Any]], bool], timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                assert self.proc.poll() is None, f"monitor exited: {self.stderr()}"
                continue
            self.seen.append(line)
            obj = json.loads(line)  # every line is one JSON document
            if pred(obj):
                return obj
        raise AssertionError(f"no matching line in {timeout_s} s; last: {self.seen[-3:]}")

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        assert self.proc.stderr is not None
        return self.proc.stderr.read()

    def interrupt(self, timeout_s: float = 10.0) -> int:
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(timeout=timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)


def scrape(port: int) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2.0) as r:
        text = r.read().decode()
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def wait_scrape(port: int, pred: Callable[[dict[Any, float]], bool],
                timeout_s: float) -> dict[Any, float]:
    deadline = time.monotonic() + timeout_s
    last: dict[Any, float] = {}
    while time.monotonic() < deadline:
        try:
            last = scrape(port)
        except OSError:
            last = {}
        if last and pred(last):
            return last
        time.sleep(0.1)
    raise AssertionError(f"metrics never matched; last scrape: {sorted(last.items())[:40]}")


def A(agent: str, **kw: str) -> tuple[tuple[str, str], ...]:
    return tuple(sorted({"agent": agent, **kw}.items()))


@contextmanager
def swarm(hub: int, other: int) -> Iterator[tuple[AgentBus, AgentBus]]:
    lead = AgentBus(BusConfig(listen=(ep(hub),), lease_s=1.0), swarm=SWARM,
                    agent_id="leader", members=MEMBERS)
    f1 = AgentBus(BusConfig(listen=(ep(other),), connect=(ep(hub),), lease_s=1.0),
                  swarm=SWARM, agent_id="f1", members=MEMBERS)
    with lead, f1:
        yield lead, f1


def raw_put(hub: int, key: str, payloads: list[bytes]) -> None:
    """Put hostile payloads from a plain zenoh peer (not an AgentBus) once a subscriber
    matches."""
    import zenoh

    zc = zenoh.Config()
    for k, v in {"mode": "peer", "scouting/multicast/enabled": False,
                 "listen/endpoints": [], "connect/endpoints": [f"tcp/127.0.0.1:{hub}"]}.items():
        zc.insert_json5(k, json.dumps(v))
    session = zenoh.open(zc)
    try:
        pub = session.declare_publisher(key)
        deadline = time.monotonic() + 10.0
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, f"no subscriber matched {key}"
            time.sleep(0.02)
        for p in payloads:
            pub.put(p)
        time.sleep(0.3)  # let the reliable link deliver before the session goes
    finally:
        session.close()


def test_monitor_json_and_prometheus_see_both_agents_and_survive_garbage() -> None:
    hub, other, prom = free_ports(3)
    with swarm(hub, other) as (lead, f1):
        mon = MonitorProc(["--swarm", SWARM, "--members", ",".join(MEMBERS),
                           "--connect", f"tcp/127.0.0.1:{hub}", "--json",
                           "--prometheus", f"127.0.0.1:{prom}", "--duration-s", "120"])
        pubs = [
            Publisher(lead, lambda t: telemetry("leader", t, 2, 0, {})),
            Publisher(f1, lambda t: telemetry("follower", t, 7, 5, {"late": 3, "trust_region": 1})),
        ]
        try:
            seen: set[str] = set()
            while seen != set(MEMBERS):
                obj = mon.wait_json(lambda o: o["type"] == "telemetry", 30.0)
                assert obj["alive"] in (True, False) and obj["received_at_s"] > 0
                assert obj["fields"]["tick_rate_hz"] == 20.0
                seen.add(obj["agent"])
            mon.wait_json(lambda o: o["type"] == "telemetry" and o["alive"], 10.0)

            s = wait_scrape(prom, lambda s: s.get(("swarm_deadline_misses_total", A("f1")))
                            == 7 and s.get(("swarm_agent_alive", A("leader"))) == 1, 20.0)
            assert s[("swarm_deadline_misses_total", A("leader"))] == 2
            assert s[("swarm_gain_updates_accepted_total", A("f1"))] == 5
            assert s[("swarm_gain_updates_rejected_total", A("f1", reason="late"))] == 3
            assert s[("swarm_gain_updates_rejected_total", A("f1", reason="trust_region"))] == 1
            assert s[("swarm_formation_error_meters", A("f1"))] == pytest.approx(0.03)
            assert s[("swarm_tick_p99_seconds", A("f1"))] == pytest.approx(2.0e-3)
            assert s[("swarm_tick_seconds_count", A("f1"))] >= 1

            # A gain event comes out as a JSON line.
            f1.publish_gain_event(GainEvent(accepted=False, reason="late", k_old=(1.0, 2.0),
                                            k_new=(1.1, 2.1), theta=(), p_diag=()))
            g = mon.wait_json(lambda o: o["type"] == "gain", 10.0)
            assert (g["agent"], g["accepted"], g["reason"]) == ("f1", False, "late")

            # Garbage: well-formed envelopes with odd-typed fields, then bytes that are no
            # envelope at all.  Both are counted; the monitor carries on.
            pubs[1].make = lambda t: {"deadline_misses": "lots", "ticks": t, "K": "x"}
            bad = mon.wait_json(lambda o: o["type"] == "telemetry" and o["bad_fields"], 10.0)
            assert "deadline_misses" in bad["bad_fields"] and bad["totals"]["deadline_misses"] == 7
            raw_put(hub, f"swarm/{SWARM}/f1/telemetry", [b"", b"\x00" * 40, b"SWZB garbage"])
            s = wait_scrape(prom, lambda s: s.get(("swarm_bad_telemetry_total", A("f1")), 0) > 0
                            and s.get(("swarm_monitor_dropped_payloads_total",
                                       (("reason", "malformed"),)), 0) >= 3, 20.0)
            assert s[("swarm_deadline_misses_total", A("f1"))] == 7  # not reset by garbage
            pubs[1].make = lambda t: telemetry("follower", t, 8, 5, {"late": 3, "trust_region": 1})
            ok = mon.wait_json(lambda o: o["type"] == "telemetry" and o["agent"] == "f1"
                               and not o["bad_fields"], 10.0)
            assert ok["totals"]["deadline_misses"] == 8 and ok["restarts"] == 0
            assert mon.proc.poll() is None
        finally:
            for p in pubs:
                p.close()
        try:
            assert mon.interrupt() == 0, mon.stderr()
        finally:
            mon.kill()


def test_counters_stay_monotonic_when_an_agent_process_restarts() -> None:
    hub, other, prom = free_ports(3)
    with swarm(hub, other) as (_lead, f1):
        mon = MonitorProc(["--swarm", SWARM, "--members", ",".join(MEMBERS),
                           "--connect", f"tcp/127.0.0.1:{hub}", "--json",
                           "--prometheus", f"127.0.0.1:{prom}", "--duration-s", "120"])
        pub = Publisher(f1, lambda t: telemetry("follower", 1000 + t, 9, 4, {"late": 6}))
        try:
            wait_scrape(prom, lambda s: s.get(("swarm_deadline_misses_total", A("f1"))) == 9,
                        30.0)
            pub.close()
            f1.close()  # the agent process ends: its liveliness token goes
            mon.wait_json(lambda o: o["type"] == "liveliness" and o["agent"] == "f1"
                          and not o["alive"], 10.0)
            # A new process under the same name: counters from zero.
            f1b = AgentBus(BusConfig(listen=(ep(other),), connect=(ep(hub),), lease_s=1.0),
                           swarm=SWARM, agent_id="f1", members=MEMBERS)
            with f1b:
                pub = Publisher(f1b, lambda t: telemetry("follower", t, 1, 1, {"late": 2}))
                s = wait_scrape(prom, lambda s: s.get(("swarm_agent_restarts_total",
                                                       A("f1"))) == 1, 20.0)
                assert s[("swarm_deadline_misses_total", A("f1"))] == 10
                assert s[("swarm_gain_updates_accepted_total", A("f1"))] == 5
                assert s[("swarm_gain_updates_rejected_total", A("f1", reason="late"))] == 8
                assert s[("swarm_agent_alive", A("f1"))] == 1
                pub.close()
        finally:
            pub.close()
        try:
            assert mon.interrupt() == 0, mon.stderr()
        finally:
            mon.kill()


def test_once_prints_a_table_of_every_agent_and_exits_0() -> None:
    hub, other = free_ports(2)
    with swarm(hub, other) as (lead, f1):
        pubs = [Publisher(lead, lambda t: telemetry("leader", t, 0, 0, {})),
                Publisher(f1, lambda t: telemetry("follower", t, 3, 2, {"late": 1}))]
        try:
            r = subprocess.run(
                [sys.executable, "-m", "swarm_service.ops.monitor", "--swarm", SWARM,
                 "--members", "leader,f1", "--connect", f"tcp/127.0.0.1:{hub}", "--once",
                 "--duration-s", "20"], capture_output=True, text=True, timeout=40,
                env={**os.environ, "COLUMNS": "60"})  # a pipe gets every column anyway
        finally:
            for p in pubs:
                p.close()
    assert r.returncode == 0, r.stderr
    assert "\x1b" not in r.stdout  # not a terminal: no escapes, no colour
    lines = [line.split() for line in r.stdout.splitlines() if line.strip()]
    assert lines[0][:2] == ["swarm", f"{SWARM}:"]
    assert lines[1][0] == "AGENT"
    rows = {ln[0]: ln for ln in lines[2:]}
    assert set(rows) == {"leader", "f1"}
    assert rows["f1"][:4] == ["f1", "follower", "GUIDED", "yes"], r.stdout
    assert rows["f1"][8:11] == ["3", "2", "1"]


def test_once_names_the_agents_it_never_heard_from() -> None:
    (hub,) = free_ports(1)
    r = subprocess.run(
        [sys.executable, "-m", "swarm_service.ops.monitor", "--swarm", SWARM,
         "--members", "leader,f1", "--connect", f"tcp/127.0.0.1:{hub}", "--once",
         "--duration-s", "1"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert "no telemetry from leader, f1" in r.stderr


def test_taken_prometheus_port_is_one_clear_error() -> None:
    (port,) = free_ports(1)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        r = subprocess.run(
            [sys.executable, "-m", "swarm_service.ops.monitor", "--swarm", SWARM,
             "--members", "f1", "--prometheus", f"127.0.0.1:{port}", "--duration-s", "5"],
            capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"swarm monitor: error: --prometheus 127.0.0.1:{port}")
    assert len(r.stderr.strip().splitlines()) == 1


def test_bad_arguments_exit_2_with_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "swarm_service.ops.monitor", "--swarm", "x"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert r.stderr.strip() == ("swarm monitor: error: give --config FILE, or both --swarm "
                                "NAME and --members a,b,c")
