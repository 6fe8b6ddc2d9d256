"""``swarm bench --smoke --json``: every bench program runs (learner, a real 2-drone swarm on
sitl-mock at 10/20/50 Hz, zenoh consensus, mock throughput) and the document has the issue's
shape with finite, positive figures.  Behaviour only: no timing thresholds."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]
ROOT = Path(__file__).resolve().parents[2]


def _finite_positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_bench_smoke_prints_the_documented_json_shape(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "bench", "--smoke", "--json",
                        "--output", str(out)], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert json.loads(out.read_text()) == doc
    lr = doc["learner"]
    for k in ("rls_step_us_median", "qr_solver_iter_us_median", "baseline_ratio"):
        assert _finite_positive(lr[k]), k
    assert isinstance(lr["rls_flops"], int) and lr["rls_flops"] > 0
    assert isinstance(lr["qr_solver_flops"], int) and lr["qr_solver_flops"] > 0
    assert set(doc["tick"]) == {"10", "20", "50"}
    for t in doc["tick"].values():
        for k in ("p50_us", "p99_us", "max_us", "exec_p50_us", "exec_p99_us", "exec_max_us"):
            assert _finite_positive(t[k]), k
        assert t["p50_us"] <= t["p99_us"] <= t["max_us"]
        assert t["exec_p50_us"] <= t["exec_p99_us"] <= t["exec_max_us"]
    c = doc["consensus"]
    assert _finite_positive(c["p50_ms"]) and _finite_positive(c["p99_ms"])
    assert c["p50_ms"] <= c["p99_ms"]
    assert _finite_positive(c["neighbour_age_p99_ms"])
    assert len(doc["scale"]) >= 1
    for row in doc["scale"]:
        assert row["rate_hz"] == 20
        assert isinstance(row["n"], int) and row["n"] >= 2
        assert 0.0 <= row["miss_rate"] <= 1.0
        assert row["due_periods"] > 0
        for k in ("tick_p99_ms", "rss_mb_per_agent", "cpu_cores", "formation_rms_m"):
            assert _finite_positive(row[k]), k
    assert isinstance(doc["max_drones_20hz"], int)
    assert doc["max_drones_20hz"] in {0} | {row["n"] for row in doc["scale"]}
    assert doc["mock"]["rows"] and doc["mock"]["rows"][0]["vehicles"] == 2
    assert {t["target"] for t in doc["targets"]} and all(
        isinstance(t["met"], bool) for t in doc["targets"])
    assert doc["machine"]["nproc"] >= 1


def test_bench_standalone_program_prints_its_figures():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_learner.py"), "--repeat",
                        "50"], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert "QR-RLS sample step" in r.stdout and "flops" in r.stdout
