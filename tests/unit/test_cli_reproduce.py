import json
import subprocess
import sys

import pytest


def strict_loads(text):
    """json.loads that rejects NaN, Infinity and -Infinity, as strict parsers do."""
    def reject(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=reject)


@pytest.mark.slow
def test_reproduce_json_has_the_documented_keys_and_meets_the_targets(tmp_path):
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "reproduce", "--json",
                        "--plots", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = strict_loads(r.stdout)  # rel_err of a diverged learner is null, not Infinity
    for plant in ("drone", "robot"):
        d = s[plant]
        assert len(d["riccati"]["diag"]) == 4
        for k in ("qr_solver", "rls_paper", "rls"):
            assert len(d[k]["diag"]) == 4
        assert d["rls_paper"]["outcome"] in ("converged", "stalled", "diverged")
    assert [round(v, 2) for v in s["drone"]["riccati"]["diag"]] == [227.77, 7.41, 36.88, 37.49]
    assert s["drone"]["qr_solver"]["rel_err"] <= 1e-5
    assert s["drone"]["qr_solver"]["iterations"] <= 10
    assert s["drone"]["rls"]["rel_err"] <= 1e-2
    for k in ("qr_solver", "rls", "consensus"):
        assert s["formation"][k]["time_s"] > 0
        assert s["formation"][k]["error_cm"] >= 0
    assert s["flops"]["rls"] > 0 and s["flops"]["qr_solver"] > 0
    pngs = list(tmp_path.glob("*.png"))
    assert len(pngs) >= 5
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_reproduce_help_and_bad_arguments():
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "reproduce", "--help"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--json" in r.stdout
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "reproduce", "--seed", "x"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--seed: expected a whole number" in r.stderr
