"""Ctrl-C of a real ``swarm demo``: every drone lands, ``interrupted after N s``, no
formation verdict, exit 130, no library warning, no child left behind."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]


def _children_of_run(run: Path) -> list[int]:
    """Processes whose command line names the run folder (the agents) or the mock's ports."""
    base = None
    cfg = run / "swarm.toml"
    if cfg.exists():
        first = next(ln for ln in cfg.read_text().splitlines() if ln.startswith("mavlink ="))
        base = first.rsplit(":", 1)[1].rstrip('"')
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if str(run) in cmd or (base and "sitl_mock" in cmd and f"--base-port {base}" in cmd):
            out.append(int(pid))
    return out


def _demo(run: Path, err: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "swarm_service.cli", "demo", "--duration",
                             "120", "--run-dir", str(run), "--no-live", "--seed", "5"],
                            stdout=subprocess.PIPE, stderr=err.open("wb"), text=True,
                            start_new_session=True)


def _interrupt(p: subprocess.Popen, err: Path, when) -> tuple[str, str]:
    deadline = time.monotonic() + 240
    try:
        while not when(err.read_text()):
            assert time.monotonic() < deadline and p.poll() is None, err.read_text()
            time.sleep(0.2)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=120)
        return out, err.read_text()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def _check(p, out, err, run):
    assert p.returncode == 130, err[-3000:]
    assert "landing every drone" in err and "interrupted after" in err, err[-3000:]
    assert "formation" not in out and out.strip() == "", out
    assert "Warning" not in err and "Traceback" not in err, err[-3000:]
    assert _children_of_run(run) == []


def test_ctrl_c_in_flight_lands_and_exits_130_without_a_verdict(tmp_path):
    run = tmp_path / "run"
    p = _demo(run, tmp_path / "err.log")
    out, err = _interrupt(p, tmp_path / "err.log", lambda e: "all drones airborne" in e)
    _check(p, out, err, run)
    assert (run / "events.jsonl").exists()  # what flew is still recorded


def test_ctrl_c_during_start_up_exits_130_quietly(tmp_path):
    run = tmp_path / "run"
    p = _demo(run, tmp_path / "err.log")
    out, err = _interrupt(p, tmp_path / "err.log", lambda e: "run folder" in e)
    _check(p, out, err, run)
