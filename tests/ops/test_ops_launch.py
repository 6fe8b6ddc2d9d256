"""``swarm launch --with-mock``: supervision, SIGKILL recovery with the stored gain, landing."""

import os
import random
import re
import signal
import subprocess
import sys
import time

import pytest

from swarm_service.agent.runlog import read_records
from swarm_service.ops.demo import demo_config, pick_ports

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]


def wait_for(pred, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


def test_launch_restarts_a_killed_agent_which_resumes_its_stored_gain(tmp_path):
    base, zp = pick_ports(3, 3, random.Random())
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(demo_config(3, base, zp, tmp_path / "state", "rls", 0.05))
    run = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "swarm_service.cli", "launch", str(cfg),
                          "--with-mock", "--run-dir", str(run), "--agent-arg=--quiet"],
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines: list[str] = []
    try:
        assert p.stderr is not None
        os.set_blocking(p.stderr.fileno(), False)

        def read_err():
            while True:
                line = p.stderr.readline()
                if not line:
                    break
                lines.append(line)
            return lines

        log = run / "agents" / "f1.jsonl"

        def accepted():
            read_err()
            return log.exists() and any(r["type"] == "gain" and r["accepted"]
                                        for r in read_records(log))

        wait_for(accepted, 150, "f1's first accepted gain update")
        assert any("log " in ln and "f1.jsonl" in ln for ln in lines)  # says where logs are
        assert any("f1 is flying" in ln for ln in lines)  # READY=1 through SWARM_READY_FD
        pid = int(next(re.search(r"started f1 \(pid (\d+)\)", ln).group(1)
                       for ln in lines if "started f1 (pid" in ln))
        os.kill(pid, signal.SIGKILL)
        # what was on disk when it died is what the restarted agent must resume
        stored = (tmp_path / "state" / "f1" / "gain.json").read_bytes()

        def resumed():
            read_err()
            return next((r for r in read_records(log) if r["type"] == "resume"), None)

        rec = wait_for(resumed, 90, "the restarted f1 to resume its gain")
        assert any("restarted f1" in ln for ln in lines)
        import json

        assert rec["K"] == json.loads(stored)["payload"]["K"]
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            rc = p.wait(120)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
            raise
    assert rc == 0, "".join(lines)[-3000:]
    for aid in ("leader", "f1", "f2"):
        recs = read_records(run / "agents" / f"{aid}.jsonl")
        assert any(r["type"] == "land" for r in recs), aid
