"""``swarm monitor`` against a real ``swarm launch --with-mock``: every agent is seen, and the
Prometheus endpoint serves the deadline-miss and gain-update counters.  Then ``swarm land``
lands f2 (the supervisor does not restart an agent that landed) and then the rest, after
which ``swarm launch`` ends by itself."""

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from swarm_service.agent.runlog import read_records
from swarm_service.ops.demo import demo_config, pick_ports

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]


def free_port(rng: random.Random) -> int:
    while True:
        p = rng.randrange(20000, 30000)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                continue
        return p


def test_monitor_sees_every_agent_of_a_launch_and_serves_prometheus(tmp_path):
    rng = random.Random()
    base, zp = pick_ports(3, 3, rng)
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(demo_config(3, base, zp, tmp_path / "state", "rls", 0.05))
    run = tmp_path / "run"
    launch = subprocess.Popen([sys.executable, "-m", "swarm_service.cli", "launch", str(cfg),
                               "--with-mock", "--run-dir", str(run), "--agent-arg=--quiet"],
                              stderr=(tmp_path / "launch.log").open("wb"),
                              start_new_session=True)
    mon = None
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # until every agent flies
            logs = [run / "agents" / f"{a}.jsonl" for a in ("leader", "f1", "f2")]
            if all(f.exists() and any(r["type"] == "telemetry" for r in read_records(f))
                   for f in logs):
                break
            time.sleep(0.5)
        prom = free_port(rng)
        mon = subprocess.Popen([sys.executable, "-m", "swarm_service.cli", "monitor", "--config",
                                str(cfg), "--json", "--prometheus", f"127.0.0.1:{prom}",
                                "--duration-s", "12"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        time.sleep(8)
        with urllib.request.urlopen(f"http://127.0.0.1:{prom}/metrics", timeout=5) as resp:
            metrics = resp.read().decode()
        out, err = mon.communicate(timeout=30)
        assert mon.returncode == 0, err
        seen = {json.loads(line)["agent"] for line in out.splitlines()
                if line.startswith("{") and json.loads(line).get("type") == "telemetry"}
        assert seen == {"leader", "f1", "f2"}
        assert "swarm_deadline_misses_total" in metrics
        assert "swarm_gain_updates_accepted_total" in metrics
        assert "swarm_gain_updates_rejected_total" in metrics
        for a in ("leader", "f1", "f2"):
            assert f'agent="{a}"' in metrics

        land = [sys.executable, "-m", "swarm_service.cli", "land", "--config", str(cfg),
                "--timeout-s", "60"]
        one = subprocess.run([*land, "--id", "f2"], capture_output=True, text=True, timeout=90)
        print(one.stdout, end="")
        assert one.returncode == 0, one.stdout + one.stderr
        assert "f2: land sent" in one.stdout and "f2: landed and ended after" in one.stdout
        time.sleep(3.0)  # longer than the supervisor's first restart back-off (1 s)
        text = (tmp_path / "launch.log").read_text()
        assert "f2 finished (status 0" in text and "restarted f2" not in text, text
        f2 = read_records(run / "agents" / "f2.jsonl")
        assert sum(r["type"] == "start" for r in f2) == 1  # never started again
        assert any(r["type"] == "land" and "land command from operator" in str(r["reason"])
                   for r in f2)
        assert launch.poll() is None  # the others still fly
        rest = subprocess.run([*land, "--id", "leader", "--id", "f1"], capture_output=True,
                              text=True, timeout=90)
        print(rest.stdout, end="")
        assert rest.returncode == 0, rest.stdout + rest.stderr
        lines = [ln for ln in rest.stdout.splitlines() if ": land sent" in ln]
        assert [ln.split(":")[0] for ln in lines] == ["f1", "leader"]  # followers first
        launch.wait(60)  # every agent ended: launch stops the mock and exits by itself
        assert "every agent has ended" in (tmp_path / "launch.log").read_text()
    finally:
        if mon is not None and mon.poll() is None:
            mon.kill()
        launch.send_signal(signal.SIGTERM)
        try:
            launch.wait(120)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
            launch.wait(10)
    assert launch.returncode == 0
