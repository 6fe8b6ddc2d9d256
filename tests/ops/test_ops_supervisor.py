import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_service import config
from swarm_service.errors import ConfigError
from swarm_service.ops.demo import check_mock_params, demo_config
from swarm_service.ops.supervisor import (
    MOCK_SWARM_PARAMS,
    LaunchError,
    Supervisor,
    agent_argv,
    mock_argv,
)


def test_argv_builders_are_pure_and_complete():
    a = agent_argv("s.toml", "f1", "f1.jsonl", ["--quiet"])
    assert a[:3] == [sys.executable, "-m", "swarm_service.cli"]
    assert a[3:] == ["agent", "--config", "s.toml", "--id", "f1", "--log", "f1.jsonl", "--quiet"]
    m = mock_argv(3, 25000, seed=4)
    assert m[1:3] == ["-m", "sitl_mock"] and "--instances" in m and "25000" in m and "4" in m


def test_demo_config_parses_with_the_one_parser(tmp_path):
    text = demo_config(5, 25000, [31001, 31002, 31003, 31004, 31005], tmp_path, "rls", 0.05)
    p = tmp_path / "s.toml"
    p.write_text(text)
    c = config.load(p)
    assert [a.sysid for a in c.agents] == [1, 2, 3, 4, 5]
    assert [a.offset_m for a in c.agents] == [0.0, 1.0, -1.0, 2.0, 0.5]
    assert c.agent("f3").neighbours == ("leader", "f2")
    assert c.agents[3].mavlink == "tcp:127.0.0.1:25030"


def test_demo_config_keeps_every_follower_off_the_ground_in_large_swarms(tmp_path):
    n = 60
    p = tmp_path / "s.toml"
    p.write_text(demo_config(n, 20000, list(range(31001, 31001 + n)), tmp_path, "rls", 0.05))
    c = config.load(p)
    low = c.leader_profile.low_m
    assert all(low + a.offset_m >= 1.0 for a in c.agents)
    assert all(c.limits.start_altitude_m + a.offset_m >= 1.0 for a in c.agents)


def sleeper(seconds: float, rc: int = 0) -> list[str]:
    return [sys.executable, "-c", f"import time, sys; time.sleep({seconds}); sys.exit({rc})"]


def test_start_is_all_or_none(tmp_path):
    sup = Supervisor()
    sup.add("ok", sleeper(30), tmp_path / "ok.log")
    sup.add("bad", sleeper(0, 3), tmp_path / "bad.log")
    with pytest.raises(LaunchError, match="bad exited with status 3"):
        sup.start_all(settle_s=1.0)
    assert sup.child("ok").proc is not None and sup.child("ok").proc.poll() is not None


def test_a_crashed_child_is_restarted_with_backoff_and_a_crash_loop_stops(tmp_path):
    messages: list[str] = []
    with Supervisor(report=messages.append, backoff_s=(0.1, 0.2), crash_loop=(3, 30.0)) as sup:
        sup.add("flaky", sleeper(0.3, 1), tmp_path / "flaky.log")
        sup.start_all(settle_s=0.1)
        deadline = time.monotonic() + 15
        while not sup.child("flaky").gave_up and time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.05)
    c = sup.child("flaky")
    assert c.gave_up and c.restarts == 3
    assert any("crash loop" in m for m in messages)
    assert any("restarting in" in m for m in messages)


def test_an_agent_that_exits_0_has_landed_and_is_not_restarted_but_a_mock_is(tmp_path):
    messages: list[str] = []
    with Supervisor(report=messages.append, backoff_s=(0.1, 0.2)) as sup:
        sup.add("f1", sleeper(0.3, 0), tmp_path / "f1.log")
        sup.add("f2", sleeper(2.0, 0), tmp_path / "f2.log")
        sup.add("mock", sleeper(0.3, 0), tmp_path / "mock.log", kind="mock")
        sup.start_all(settle_s=0.1)
        f1, f2, mock = sup.child("f1"), sup.child("f2"), sup.child("mock")
        deadline = time.monotonic() + 10.0
        while not f1.finished and time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.05)
        assert f1.finished and not sup.agents_finished()  # f2 still flies
        while not sup.agents_finished() and time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.05)
        assert f2.finished and sup.agents_finished()
        assert f1.restarts == f2.restarts == 0 and f1.proc is None and f2.proc is None
        assert mock.restarts >= 1 and not mock.finished  # the mock never ends on its own
        assert any("f1 finished (status 0" in m for m in messages)


def test_an_agent_killed_by_a_signal_is_restarted_not_finished(tmp_path):
    with Supervisor(backoff_s=(0.1, 0.2)) as sup:
        c = sup.add("f1", sleeper(30), tmp_path / "f1.log")
        sup.start_all(settle_s=0.1)
        assert c.proc is not None
        c.proc.kill()
        c.proc.wait(5)
        deadline = time.monotonic() + 5.0
        while c.restarts == 0 and time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.05)
        assert c.restarts == 1 and not c.finished and c.exit_codes == [-9]
        assert not sup.agents_finished()


def test_stop_escalates_terminate_to_kill(tmp_path):
    stubborn = [sys.executable, "-c",
                "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('up', flush=True); time.sleep(60)"]
    messages: list[str] = []
    sup = Supervisor(report=messages.append, agent_grace_s=1.0)
    sup.add("stubborn", stubborn, tmp_path / "s.log")
    sup.start_all(settle_s=0.3)
    t0 = time.monotonic()
    sup.stop()
    assert time.monotonic() - t0 < 10
    assert sup.child("stubborn").proc.returncode == -9
    assert any("killing it" in m for m in messages)
    assert Path(tmp_path / "s.log").read_text().startswith("up")


def test_the_mock_gets_the_swarm_guid_timeout_and_callers_params_after_it():
    m = mock_argv(2, 25000)
    assert m[m.index("--param") + 1] == "GUID_TIMEOUT=1"
    m = mock_argv(2, 25000, params=[*MOCK_SWARM_PARAMS, "GUID_TIMEOUT=3", "1:SIM_MASS_PCT=-30"])
    given = [m[i + 1] for i, a in enumerate(m) if a == "--param"]
    assert given == ["GUID_TIMEOUT=1", "GUID_TIMEOUT=3", "1:SIM_MASS_PCT=-30"]  # later wins


@pytest.mark.parametrize("spec, words", [
    ("GUID_TIMEOUT", "[I:]NAME=VALUE"),
    ("NO_SUCH=1", "unknown parameter"),
    ("GUID_TIMEOUT=abc", "not a number"),
    ("GUID_TIMEOUT=nan", "finite"),
    ("3:SIM_MASS_PCT=-30", "instance 3 does not exist"),
])
def test_bad_mock_params_are_config_errors_before_anything_starts(spec, words):
    with pytest.raises(ConfigError, match=re.escape(words)) as e:
        check_mock_params([spec], instances=3)
    assert "--mock-param" in str(e.value) or "instance" in str(e.value)


def test_launch_refuses_mock_params_without_the_mock(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(demo_config(3, 25000, [31001, 31002, 31003], tmp_path, "rls", 0.05))
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "launch", str(p),
                        "--mock-param", "GUID_TIMEOUT=1", "--run-dir", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--mock-param needs --with-mock" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "launch", str(p),
                        "--with-mock", "--mock-param", "GUID_TIMEOUT=x", "--run-dir",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--mock-param GUID_TIMEOUT: not a number" in r.stderr, r.stderr


def poll_until(sup: Supervisor, done, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        sup.poll()
        time.sleep(0.05)


def test_an_agent_failing_before_flight_is_a_crash_loop_however_long_each_run_lasts(tmp_path):
    """#14.8: f2 pointed at the wrong autopilot timed out every ~31 s and was restarted
    forever (never 6 exits in 60 s).  A 1 ms window stands in for the long runs here: the
    window rule never fires, the failed-runs rule does."""
    messages: list[str] = []
    with Supervisor(report=messages.append, backoff_s=(0.05, 0.1),
                    crash_loop=(100, 0.001)) as sup:
        sup.failed_runs = 3
        c = sup.add("f2", sleeper(0.2, 1), tmp_path / "f2.log")
        sup.start_all(settle_s=0.05)
        poll_until(sup, lambda: c.gave_up or c.restarts > 6)
    assert c.gave_up and c.failed_runs == 3 and c.exit_codes[:3] == [1, 1, 1]
    assert c.restarts == 2
    assert any("f2: crash loop (3 non-zero exits in a row without ever reaching flight"
               in m for m in messages), messages


def test_an_agent_that_reached_flight_before_each_exit_is_restarted_and_not_given_up(tmp_path):
    flies_then_fails = [sys.executable, "-c",
                        "import os, sys\n"
                        "os.write(int(os.environ['SWARM_READY_FD']), b'READY=1\\n')\n"
                        "sys.exit(1)\n"]
    messages: list[str] = []
    with Supervisor(report=messages.append, backoff_s=(0.05, 0.1), crash_loop=(100, 0.001),
                    failed_runs=2) as sup:
        c = sup.add("f1", flies_then_fails, tmp_path / "f1.log")
        sup.start_all(settle_s=0.0)
        poll_until(sup, lambda: c.gave_up or c.restarts >= 4)
        assert not c.gave_up and c.restarts >= 4 and c.failed_runs == 0
        assert c.reached_flight
    assert sum("f1 is flying" in m for m in messages) >= 4  # once per run


def test_a_child_whose_log_cannot_be_opened_still_starts_and_says_so(tmp_path):
    (tmp_path / "full").write_text("")  # a file where the log folder should be: mkdir fails
    messages: list[str] = []
    with Supervisor(report=messages.append, backoff_s=(0.05, 0.1)) as sup:
        c = sup.add("f1", sleeper(0.2, 1), tmp_path / "full" / "f1.log")
        sup.start_all(settle_s=0.0)  # today: OSError out of start_all
        poll_until(sup, lambda: c.restarts >= 1 and c.proc is not None)
        assert c.proc is not None and c.restarts >= 1  # restarted too (poll did not raise)
    assert any("f1: log" in m and "cannot be opened" in m and "discarded" in m
               for m in messages), messages


def _run_folder(d: Path) -> Path:
    from swarm_service.agent.runlog import RunLog

    (d / "agents").mkdir(parents=True)
    log = RunLog(d / "agents" / "f1.jsonl", "f1")
    log.write("start")
    log.close()
    return d


def test_events_that_cannot_be_written_are_reported_and_launch_goes_on(tmp_path):
    """A real OSError without root: ``events.tmp`` is a folder, so it cannot be opened for
    writing (as on a full or read-only disk).  Today ``swarm launch`` ends in a traceback."""
    from swarm_service.ops.demo import write_events

    run = _run_folder(tmp_path / "run")
    (run / "events.tmp").mkdir()
    messages: list[str] = []
    assert write_events(run, messages.append) is False
    assert len(messages) == 1 and "events.jsonl not written" in messages[0]
    assert not (run / "events.jsonl").exists()
    (run / "events.tmp").rmdir()
    assert write_events(run, messages.append) and (run / "events.jsonl").exists()


def test_events_on_a_full_disk_are_reported_and_leave_no_temporary_file(small_disk):
    from swarm_service.ops.demo import write_events

    run = _run_folder(small_disk.path / "run")
    small_disk.fill()
    messages: list[str] = []
    assert write_events(run, messages.append) is False
    assert "No space left on device" in messages[0]
    assert sorted(p.name for p in run.iterdir()) == ["agents"]


def test_launch_into_a_run_folder_that_cannot_be_written_is_one_clear_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(demo_config(3, 25000, [31001, 31002, 31003], tmp_path, "rls", 0.05))
    (tmp_path / "file").write_text("")
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "launch", str(p),
                        "--run-dir", str(tmp_path / "file" / "run")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot write the run folder" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_stop_says_which_agents_ended_and_which_it_still_waits_for(tmp_path, monkeypatch):
    from swarm_service.ops import supervisor

    monkeypatch.setattr(supervisor, "PROGRESS_S", 0.5)
    slow = [sys.executable, "-c",  # lands for 2 s after SIGTERM, then exits 0
            "import signal, sys, time; "
            "signal.signal(signal.SIGTERM, lambda *a: (time.sleep(2.0), sys.exit(0))); "
            "print('up', flush=True); time.sleep(60)"]
    quick = [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"]
    messages: list[str] = []
    sup = Supervisor(report=messages.append, agent_grace_s=20.0)
    sup.add("slow", slow, tmp_path / "slow.log")
    sup.add("quick", quick, tmp_path / "quick.log")
    sup.start_all(settle_s=0.5)
    sup.stop()
    assert "quick stopped (status -15)" in messages
    assert "slow stopped (status 0)" in messages
    waits = [m for m in messages if m.startswith("landing: waiting for slow (")]
    assert waits and all("quick" not in m for m in waits), messages
    assert messages.index(waits[0]) < messages.index("slow stopped (status 0)")
    assert sup.child("slow").exit_codes == [0]
