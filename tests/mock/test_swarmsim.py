"""The swarm on simulated time (sitl_mock/swarmsim.py): the agents' own ticks and learners
against the mock's vehicles, deterministic per seed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_mock.swarmsim import ParamChange, distribution, parse_assignment, parse_change, simulate
from swarm_service import config

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "deploy" / "swarm.toml"


def test_the_same_seed_flies_the_same_flight_and_another_seed_another() -> None:
    cfg = config.load(SHIPPED)
    a, b = simulate(cfg, 3, 12.0), simulate(cfg, 3, 12.0)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c = simulate(cfg, 4, 12.0)
    assert c["followers"]["f1"]["formation_rms_cm"] != a["followers"]["f1"]["formation_rms_cm"]


def test_the_shipped_swarm_holds_its_formation_and_identifies_the_mocks_lag() -> None:
    r = simulate(config.load(SHIPPED), 1, 30.0)
    assert set(r["followers"]) == {"f1", "f2"}
    for fid, f in r["followers"].items():
        # formation within a few cm of the point (the exploration keeps it moving), never
        # near the envelope floor (0.5 m), the lag identified in the first 8 s (mock: 0.1 s)
        assert f["formation_rms_cm"] < 5.0, (fid, f)
        assert f["lowest_altitude_m"] > 0.9, (fid, f)
        assert f["lag_s"] is not None and 0.05 <= f["lag_s"] <= 0.25, (fid, f)
        assert len(f["K"]) == 5


def test_the_distribution_counts_learned_flights_and_ranges() -> None:
    runs = [{"followers": {"f1": {"updates_accepted": n, "first_update_s": t,
                                  "formation_rms_cm": rms}}}
            for n, t, rms in ((0, None, 2.4), (3, 20.0, 1.0), (5, 40.0, 1.5))]
    d = distribution(runs)["f1"]
    assert d == {"learned": "2/3", "first_update_s": [20.0, 30.0, 40.0],
                 "formation_rms_cm": [1.0, 1.5, 2.4]}


def test_a_bad_config_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("version = 1\n[swarm]\nname = 'x'\nbogus = 1\n")
    p = subprocess.run([sys.executable, "-m", "sitl_mock.swarmsim", "--config", str(bad)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2 and "swarmsim:" in p.stderr and "bogus" in p.stderr, p.stderr


def test_parameters_set_before_and_during_the_flight_reach_the_vehicle() -> None:
    """A 30 % payload drop on f1 mid-flight: f1's flight differs from the calm one, f2's is
    the same (the change reached f1's vehicle only); ArduCopter's loops (the mock's) take the
    drop out, so no plant change is declared."""
    cfg = config.load(SHIPPED)
    calm = simulate(cfg, 2, 16.0)
    drop = simulate(cfg, 2, 16.0, changes=[ParamChange(10.0, "f1", "SIM_MASS_PCT", -30.0)])
    assert drop["followers"]["f1"] != calm["followers"]["f1"]
    assert drop["followers"]["f2"] == calm["followers"]["f2"]
    assert drop["followers"]["f1"]["plant_changes"] == []
    with pytest.raises(ValueError, match="no such agent: f9"):
        simulate(cfg, 2, 1.0, params={"f9": {"SIM_MASS_PCT": 1.0}})


@pytest.mark.parametrize("text", ["f1.X", "f1=2", ".X=1", "f1.X=nan", "f1.X=abc"])
def test_a_bad_assignment_is_refused(text: str) -> None:
    with pytest.raises(ValueError):
        parse_assignment(text)


def test_a_change_names_its_time_agent_parameter_and_value() -> None:
    assert parse_change("35:f1.SIM_MASS_PCT=-30") == ParamChange(35.0, "f1", "SIM_MASS_PCT",
                                                                  -30.0)
    for bad in ("f1.X=1", "-1:f1.X=1", "inf:f1.X=1"):
        with pytest.raises(ValueError):
            parse_change(bad)
