"""The swarm on simulated time (sitl_mock/swarmsim.py, simbus.py, simcli.py): the agents' own
ticks, learners and failsafes against the mock's vehicles, deterministic per seed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_mock.simbus import BusModel, SimBus
from sitl_mock.simcli import Job, parse_assignment, parse_change, run_job, stats
from sitl_mock.swarmsim import FAULTS, Fault, ParamChange, parse_fault, simulate
from swarm_service import config

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "deploy" / "swarm.toml"
TEXT = SHIPPED.read_text()


def job(seed: int, duration: float, **kw: object) -> Job:
    args: dict = {"config_text": TEXT, "overrides": (), "seed": seed, "duration_s": duration,
                  "params": {}, "changes": (), "faults": (), "bus": BusModel(),
                  "run_dir": None}
    args.update(kw)
    return Job(**args)


def without_wall(doc: dict) -> str:
    return json.dumps({k: v for k, v in doc.items() if k not in ("wall_s", "speedup")},
                      sort_keys=True)


def by_id(doc: dict) -> dict[str, dict]:
    return {f["id"]: f for f in doc["followers"]}


def test_the_same_seed_flies_the_same_flight_and_another_seed_another() -> None:
    a, b = run_job(job(3, 12.0)), run_job(job(3, 12.0))
    assert without_wall(a) == without_wall(b)
    c = run_job(job(4, 12.0))
    assert by_id(c)["f1"]["formation_rms_error_m"] != by_id(a)["f1"]["formation_rms_error_m"]


def test_the_shipped_swarm_holds_its_formation_and_identifies_the_mocks_lag() -> None:
    doc = run_job(job(1, 30.0))
    fs = by_id(doc)
    assert set(fs) == {"f1", "f2"}
    for fid, f in fs.items():
        # formation within a few cm of the point (the exploration keeps it moving), never
        # near the envelope floor (0.5 m), the lag identified in the first 8 s (mock: 0.1 s);
        # the start gain costs less than 100 % more than the true model's optimum
        assert f["formation_rms_error_m"] < 0.05, (fid, f)
        assert f["lowest_altitude_m"] > 0.9, (fid, f)
        assert f["lag_s"] is not None and 0.05 <= f["lag_s"] <= 0.25, (fid, f)
        assert f["cost_excess"] is not None and 0 <= f["cost_excess"] < 1.0, (fid, f)
        assert f["deadline_misses"] == 0 and f["starts"] == 1 and not f["landed"]


def test_a_learner_slower_than_its_deadline_misses_it_every_time_and_keeps_its_gain() -> None:
    """``--inject-learner-delay-ms`` on the modelled compute time: 30 ms > the 25 ms deadline,
    so every candidate is late, counted, and the start gain flies on."""
    slow = run_job(job(1, 40.0, overrides=(
        config.Override("learner.inject_delay_ms", 30.0, "--inject-learner-delay-ms"),)))
    for f in slow["followers"]:
        assert f["deadline_misses"] > 0 and f["gain_updates_accepted"] == 0
        assert set(f["rejected_by_reason"]) == {"late"}


def test_parameters_set_in_flight_reach_that_vehicle_only() -> None:
    """A 30 % payload drop on f1 mid-flight: f1's flight differs from the calm one, f2's is
    the same; ArduCopter's loops (the mock's) take the drop out: no plant change."""
    cfg = config.load(SHIPPED)
    calm = simulate(cfg, 2, 16.0)
    drop = simulate(cfg, 2, 16.0, changes=[ParamChange(10.0, "f1", "SIM_MASS_PCT", -30.0)])
    assert drop.records["f1"] != calm.records["f1"]
    assert drop.records["f2"] == calm.records["f2"]
    assert not [r for r in drop.records["f1"] if r[0] == "plant_change"]
    with pytest.raises(ValueError, match="no such agent: f9"):
        simulate(cfg, 2, 1.0, params={"f9": {"SIM_MASS_PCT": 1.0}})


FAULT_T = 20.0
RECOVERY_S = 5.0
"""A restarted follower back in formation (3 s RMS within 5 cm) this long after its takeover,
5 s after it died (tests/system/test_faults.py's kill -9 test checks the real processes)."""


def modes(doc: dict, fid: str) -> list[str]:
    return by_id(doc)[fid]["failsafe_modes"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FAULTS))
def test_every_fault_scenario_does_what_it_says_and_the_swarm_recovers_or_lands(
        name: str) -> None:
    cfg = config.load(SHIPPED)
    doc = run_job(job(5, 45.0, faults=(parse_fault(f"{name}@{FAULT_T:g}", cfg),)))
    f1, f2 = by_id(doc)["f1"], by_id(doc)["f2"]
    if name == "leader_loss":  # both hold, then land: the swarm's own rule
        for f in (f1, f2):
            assert {"LEADER_HOLD", "LEADER_LAND"} <= set(f["failsafe_modes"]) and f["landed"]
        return
    for f in (f1, f2):  # everything else: back in formation, flying
        assert not f["landed"] and f["time_to_formation_s"] is not None, (name, f)
        assert f["lowest_altitude_m"] > 0.5
    if name in ("link_drop", "heartbeat_loss"):
        assert "LINK_LOST" in f1["failsafe_modes"] and f2["failsafe_modes"] == []
    elif name == "partition":  # the leader on its own: neither follower hears it for 5 s
        assert "LEADER_HOLD" in f1["failsafe_modes"] and "LEADER_HOLD" in f2["failsafe_modes"]
    elif name in ("packet_loss", "jitter"):
        assert f1["failsafe_modes"] == [] and f2["failsafe_modes"] == []
        assert (doc["bus"]["lost"] > 0) == (name == "packet_loss")
    elif name == "restart":
        assert f1["starts"] == 2 and f2["starts"] == 1
    elif name == "payload":
        assert f1["plant_changes"] == []
        assert f1["formation_rms_error_m"] < 0.05


def test_a_restarted_agent_takes_over_in_flight_from_its_gain_store(tmp_path: Path) -> None:
    """kill -9 of f2 at 50 s, after it accepted updates: back 5 s later (as a real kill -9 is
    taken over), it resumes the stored gain (a ``resume`` record) over the vehicle still flying
    (``takeover``), no take-off, and is back in formation soon."""
    cfg = config.load(SHIPPED)
    flight = simulate(cfg, 1, 60.0, faults=[Fault("restart", 50.0, "f2", 5.0)],
                      state_dir=tmp_path)
    kinds = [(k, t - flight.t0) for k, t, _ in flight.records["f2"]]
    stop = next(t for k, t in kinds if k == "stop")
    takeover = next(t for k, t in kinds if k == "takeover")
    assert 49.9 <= stop <= 50.1 and takeover == pytest.approx(stop + 5.0, abs=0.06)
    resume = next(f for k, _, f in flight.records["f2"] if k == "resume")
    accepted = [f for k, t, f in flight.records["f2"] if k == "gain" and f["accepted"]
                and t - flight.t0 < 50.0]
    assert accepted, "f2 learned nothing before the restart; the test needs a seed that does"
    assert resume["K"] == pytest.approx(accepted[-1]["new_K"])
    # back in formation (3 s RMS within 5 cm) soon after the takeover, with the stored gain
    tel = [(t, f["formation_error_m"]) for k, t, f in flight.records["f2"]
           if k == "telemetry" and t - flight.t0 >= takeover]
    back = next(ti - tel[0][0] for i, (ti, _) in enumerate(tel)
                if (w := [e for t, e in tel[i:] if t < ti + 3.0])
                and (sum(e * e for e in w) / len(w)) ** 0.5 < 0.05)
    print(f"f2 restarted: back in formation {back:.2f} s after its takeover")
    assert back <= RECOVERY_S
    # 5 s without control while the leader's profile moves at up to 0.105 m/s (0.5 m over
    # 30 s): about 0.5 m to make up at the takeover, never a second such distance
    assert max(abs(e) for _, e in tel) < 0.75


def test_the_bus_delivers_in_order_drops_late_copies_and_partitions() -> None:
    @dataclass_message
    class M:
        sender: str
        seq: int

    bus = SimBus(["a", "b", "c"], BusModel(latency_s=0.01), seed=1)
    bus.publish(0.0, M("a", 2))
    bus.deliver(0.005)
    assert bus.view("b", 0.005) == {}
    bus.deliver(0.01)
    assert bus.view("b", 0.02)["a"][0].seq == 2
    assert bus.view("b", 0.02)["a"][1] == pytest.approx(0.01)
    bus.publish(0.02, M("a", 1))  # an older sample arriving later: dropped
    bus.deliver(0.05)
    assert bus.view("c", 0.05)["a"][0].seq == 2
    bus.partition(0.1, 0.2, ["a"])
    bus.publish(0.1, M("a", 3))
    bus.deliver(0.15)
    assert bus.view("b", 0.15)["a"][0].seq == 2 and bus.lost == 2
    assert bus.alive("b", ["a", "b", "c"], 0.15) == {"b", "c"}
    assert bus.alive("b", ["a", "b", "c"], 0.25) == {"a", "b", "c"}
    bus.rejoin("a")  # a restart: its seq starts again and is taken
    bus.publish(0.3, M("a", 1))
    bus.deliver(0.4)
    assert bus.view("b", 0.4)["a"][0].seq == 1


def dataclass_message(cls: type) -> type:
    from dataclasses import dataclass

    return dataclass(frozen=True)(cls)


def test_the_statistics_are_median_p95_and_worst_with_the_followers_that_never_learned() -> None:
    runs = [{"followers": [{"cost_excess": c, "time_to_first_update_s": t,
                            "formation_rms_error_m": e, "gain_updates_accepted": n}]}
            for c, t, e, n in ((0.1, 20.0, 0.01, 3), (0.3, None, 0.02, 0), (None, 40.0, 0.03, 1))]
    s = stats(runs)
    assert s["cost_excess"] == {"median": 0.2, "p95": pytest.approx(0.29), "max": 0.3}
    assert s["time_to_first_update_s"]["max"] == 40.0
    assert s["followers_without_update"] == 1 and s["unstable_on_true_model"] == 1


@pytest.mark.parametrize("text", ["f1.X", "f1=2", ".X=1", "f1.X=nan", "f1.X=abc"])
def test_a_bad_assignment_is_refused(text: str) -> None:
    with pytest.raises(ValueError):
        parse_assignment(text)


def test_a_change_and_a_fault_name_their_time_agent_and_what() -> None:
    assert parse_change("35:f1.SIM_MASS_PCT=-30") == ParamChange(35.0, "f1", "SIM_MASS_PCT",
                                                                  -30.0)
    cfg = config.load(SHIPPED)
    assert parse_fault("link_drop@12:f2+3", cfg) == Fault("link_drop", 12.0, "f2", 3.0)
    assert parse_fault("partition", cfg) == Fault("partition", 30.0, "leader", 5.0)
    for bad in ("nope@1", "link_drop@x", "link_drop@1:f9", "leader_loss@1:f1", "restart+0"):
        with pytest.raises(ValueError):
            parse_fault(bad, cfg)


def swarm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_service.cli", *args],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_swarm_sim_refuses_bad_input_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("version = 1\n[swarm]\nname = 'x'\nbogus = 1\n")
    for argv, says in ((["--config", str(bad)], "bogus"), (["--drones", "1000"], "--drones"),
                       (["--fault", "nope"], "no such fault"),
                       (["--set", "f9.X=1"], "no such agent")):
        p = swarm("sim", *argv)
        assert p.returncode == 2 and says in p.stderr, (argv, p.stderr)
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_swarm_sim_json_is_repeatable_and_its_run_folder_is_a_report(tmp_path: Path) -> None:
    args = ["sim", "--duration", "15", "--seed", "7", "--json"]
    a = swarm(*args, "--run-dir", str(tmp_path / "a"))
    b = swarm(*args)
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    da, db = json.loads(a.stdout), json.loads(b.stdout)
    assert da.pop("run_dir") and db.pop("run_dir") is None
    assert without_wall(da) == without_wall(db) and da["speedup"] > 1
    rep = swarm("report", str(tmp_path / "a" / "seed-7"), "--json")
    assert rep.returncode in (0, 1), rep.stderr
    summary = json.loads(rep.stdout)
    assert {f["id"] for f in summary["followers"]} == {"f1", "f2"}
