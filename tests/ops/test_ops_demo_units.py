"""``swarm demo``'s steps without flying: its flags, its run folder, its verdict, its signals."""

from __future__ import annotations

import os
import random
import signal
from pathlib import Path

import pytest

from swarm_service.errors import ConfigError
from swarm_service.ops.demo import (
    _stop_on_signals,
    check_demo_args,
    demo_verdict,
    new_demo_run,
)


@pytest.mark.parametrize(
    ("kwargs", "flag"),
    [
        ({"drones": 1}, "--drones"),
        ({"duration_s": 0.0}, "--duration"),
        ({"period_s": -1.0}, "--period-s"),
        ({"learner": "nope"}, "--learner"),
        ({"inject_delay_ms": -5.0}, "--inject-learner-delay-ms"),
    ],
)
def test_bad_demo_flags_are_refused_naming_the_flag(kwargs: dict, flag: str) -> None:
    args = {"drones": 3, "duration_s": 10.0, "learner": "rls", "period_s": 0.05,
            "inject_delay_ms": None, **kwargs}
    with pytest.raises(ConfigError, match=flag):
        check_demo_args(**args)


def test_a_new_demo_run_holds_a_config_the_agents_parse(tmp_path: Path) -> None:
    run = new_demo_run(tmp_path / "run", 3, "rls", 0.05, random.Random(1))
    assert run.ids == ["leader", "f1", "f2"]
    assert run.cfg_path == tmp_path / "run" / "swarm.toml" and (run.run_dir / "agents").is_dir()
    assert f"tcp:127.0.0.1:{run.mock_base + 20}" in run.cfg_path.read_text()
    with pytest.raises(ConfigError, match="already holds a run"):
        new_demo_run(tmp_path / "run", 3, "rls", 0.05, random.Random(1))


def test_the_verdict_fails_unless_every_follower_reached_formation(
        capsys: pytest.CaptureFixture[str]) -> None:
    summary = {"run_dir": "r", "followers": [], "leader": {}, "formation_reached": False}
    assert demo_verdict(summary, Path("r"), as_json=True) == 1
    out, err = capsys.readouterr()
    assert out.startswith('{"run_dir": "r"') and "formation was not reached" in err
    assert demo_verdict({**summary, "formation_reached": True}, Path("r"), as_json=False) == 0
    out, err = capsys.readouterr()
    assert "formation reached by every follower" in out and "plots: r/plots" in out and not err


def test_sigterm_sets_the_stop_event_and_the_old_handler_comes_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with _stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0)
    assert signal.getsignal(signal.SIGTERM) is before


def test_the_summary_names_a_leader_called_leader_once() -> None:
    from swarm_service.ops.report import render

    s = {"run_dir": "r", "followers": [], "formation_reached": False,
         "leader": {"id": "leader", "tracking_rms_error_m": 0.01, "flight_s": 30.0}}
    assert "leader: profile tracking RMS 1.0 cm" in render(s)
    s["leader"]["id"] = "lead"
    assert "leader lead: profile tracking" in render(s)
