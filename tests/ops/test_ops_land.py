"""``swarm land`` against a real ``swarm launch --with-mock``: land one agent, then all (the
one already down is skipped and said so), exit 0 quickly; and against an empty bus."""

import random
import subprocess
import sys
import time

import pytest

from swarm_service.agent.runlog import read_records
from swarm_service.ops.demo import demo_config, pick_ports

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

SWARM = [sys.executable, "-m", "swarm_service.cli"]


def _flying(run, agents):
    logs = [run / "agents" / f"{a}.jsonl" for a in agents]
    return all(f.exists() and any(r["type"] == "telemetry" for r in read_records(f))
               for f in logs)


def test_land_one_then_all_skips_the_ended_agent_and_exits_0_within_20_s(tmp_path,
                                                                        stop_launch):
    base, zp = pick_ports(3, 3, random.Random())
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(demo_config(3, base, zp, tmp_path / "state", "rls", 0.05))
    run = tmp_path / "run"
    launch = subprocess.Popen([*SWARM, "launch", str(cfg), "--with-mock", "--run-dir", str(run),
                               "--agent-arg=--quiet"],
                              stderr=(tmp_path / "launch.log").open("wb"),
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not _flying(run, ("leader", "f1", "f2")):
            assert time.monotonic() < deadline, (tmp_path / "launch.log").read_text()
            assert launch.poll() is None, (tmp_path / "launch.log").read_text()
            time.sleep(0.5)
        land = [*SWARM, "land", "--config", str(cfg)]
        one = subprocess.run([*land, "--id", "f2"], capture_output=True, text=True, timeout=60)
        assert one.returncode == 0, one.stdout + one.stderr
        assert "f2: landed and ended after" in one.stdout
        t0 = time.monotonic()
        rest = subprocess.run(land, capture_output=True, text=True, timeout=60)
        took = time.monotonic() - t0
        print(rest.stdout, end="")
        assert rest.returncode == 0, rest.stdout + rest.stderr
        assert took < 20, rest.stdout
        out = rest.stdout.splitlines()
        assert any(ln.startswith("f2: not running") and "skipped" in ln for ln in out)
        assert [ln.split(":")[0] for ln in out if ln.endswith(": land sent")] == ["f1", "leader"]
        assert any(ln.startswith("f1: landed and ended after") for ln in out)
        assert any(ln.startswith("leader: landed and ended after") for ln in out)
        launch.wait(60)  # every agent ended: launch stops the mock and exits by itself
        text = (tmp_path / "launch.log").read_text()
        assert "f1 finished (status 0" in text and "leader finished (status 0" in text, text
    finally:
        stop_launch(launch)
    assert launch.returncode == 0


def test_land_with_nothing_running_says_so_quickly_and_exits_1(tmp_path):
    base, zp = pick_ports(3, 3, random.Random())
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(demo_config(3, base, zp, tmp_path / "state", "rls", 0.05))
    t0 = time.monotonic()
    r = subprocess.run([*SWARM, "land", "--config", str(cfg), "--discover-s", "2"],
                       capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t0
    assert r.returncode == 1, r.stdout + r.stderr
    assert took < 10, r.stdout
    lines = r.stdout.splitlines()
    assert sum(ln.endswith("skipped") for ln in lines) == 3
    assert lines[-1] == "no target was running: nothing landed"
    assert "Traceback" not in r.stderr
