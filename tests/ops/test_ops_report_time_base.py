"""`swarm report` after a restart: one time base for the whole run (issue #13, item 6)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm_service.ops.report import one_time_base, summarise


def write_log(path: Path, recs: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in recs), encoding="utf-8")


def flight(t0_wall: float, t_s: list[float], err: float) -> list[dict]:
    return [{"t": t0_wall + ts, "agent": "f1", "type": "telemetry", "t_s": ts,
             "formation_error_m": err, "altitude_m": 3.0, "exec_ms": 0.5, "K": []}
            for ts in t_s]


def test_a_restarted_agents_time_continues_instead_of_going_back_to_zero(tmp_path: Path) -> None:
    """First flight: 20 s out of formation (error 0.5 m), killed at 20 s; the restarted agent
    (2 s later, its own t_s from 0 again) flies 10 s in formation.  In formation from the
    restart, i.e. 22 s into the run — not "0.1 s" as if time went back."""
    start = {"t": 1000.0, "agent": "f1", "type": "start", "role": "follower", "K_star": []}
    first = flight(1000.0, [k * 0.1 for k in range(200)], 0.5)
    restart = {"t": 1022.0, "agent": "f1", "type": "start", "role": "follower", "K_star": []}
    second = flight(1022.0, [k * 0.1 for k in range(100)], 0.001)
    write_log(tmp_path / "agents" / "f1.jsonl", [start, *first, restart, *second])
    s = summarise(tmp_path)
    f1 = next(f for f in s["followers"] if f["id"] == "f1")
    assert f1["time_to_formation_s"] == pytest.approx(22.0, abs=0.15)
    assert f1["flight_s"] == pytest.approx(31.9, abs=1e-6)


def test_records_keep_their_own_time_under_another_name() -> None:
    recs = one_time_base(flight(50.0, [0.0, 1.0], 0.0) + flight(60.0, [0.0], 0.0))
    assert [r["t_s"] for r in recs] == [0.0, 1.0, 10.0]
    assert [r["t_s_agent"] for r in recs] == [0.0, 1.0, 0.0]
