"""End to end: ``swarm demo --json`` on the mock, and ``swarm report`` of its run folder."""

import json
import subprocess
import sys

import pytest

from swarm_service.agent.runlog import read_records

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]
PNG = b"\x89PNG\r\n\x1a\n"


def test_demo_json_summary_and_run_folder(tmp_path):
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "demo", "--duration", "50",
                        "--run-dir", str(run), "--json", "--seed", "11"],
                       capture_output=True, text=True, timeout=400)
    assert r.returncode in (0, 1), r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["run_dir"] == str(run)
    assert [f["id"] for f in s["followers"]] == ["f1", "f2"]
    for f in s["followers"]:
        for key in ("formation_rms_error_m", "time_to_formation_s", "gain_updates_accepted",
                    "gain_updates_rejected", "deadline_misses", "gain_rel_err"):
            assert key in f
        assert f["formation_rms_error_m"] <= 0.05
    outside = [f for f in s["followers"] if not f["in_formation"]]
    # exit 1 says "not every follower reached formation" (2 s moving RMS within 5 cm to the
    # end).  The one case allowed here is the README's known limit: a follower whose critic
    # never passed the guard flies the conservative K0 with exploration on, near 5 cm (seen
    # once in CI: 4.4 cm RMS, 20 candidates destabilising).  Anything else fails.
    assert (r.returncode == 1) == bool(outside), r.stderr[-3000:]
    assert len(outside) <= 1 and all(f["gain_updates_accepted"] == 0 for f in outside), outside
    assert (run / "swarm.toml").exists()
    events = read_records(run / "events.jsonl")
    assert {"telemetry", "gain", "start", "land"} <= {e["type"] for e in events}
    assert all(isinstance(e, dict) for e in events)
    pngs = sorted((run / "plots").glob("*.png"))
    assert {p.name for p in pngs} == {"altitudes.png", "formation_error.png", "learned_P.png",
                                      "tick_times.png"}
    assert all(p.read_bytes()[:8] == PNG and p.stat().st_size > 5000 for p in pngs)
    # the run can be reported again from its folder alone, also after a torn last line
    with open(run / "agents" / "f1.jsonl", "a") as f:
        f.write('{"t": 1, "type": "telem')
    r2 = subprocess.run([sys.executable, "-m", "swarm_service.cli", "report", str(run), "--json"],
                        capture_output=True, text=True, timeout=120)
    # the report's exit status says the same as the demo's (1: a follower not in formation)
    assert r2.returncode == r.returncode, r2.stderr
    s2 = json.loads(r2.stdout)
    assert [f["id"] for f in s2["followers"]] == ["f1", "f2"]
    assert s2["followers"][0]["gain_updates_accepted"] == s["followers"][0][
        "gain_updates_accepted"]


def test_demo_rejects_bad_arguments_with_one_line():
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "demo", "--drones", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--drones" in r.stderr
