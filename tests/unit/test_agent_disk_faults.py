"""Issue #14 (5-7): full and read-only disks under the gain store, the signing timestamp, the
mock's parameters and the run log.

Tests named ``..._on_a_full_disk`` / ``..._on_a_read_only_disk`` use a real 256 KiB tmpfs
(the ``small_disk`` fixture: they need root and mount(8) and skip cleanly without them).  Each
has an ``..._injected`` twin that makes ``os.write`` (or ``open``) fail the same way and always
runs.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
from pathlib import Path

import pytest

from swarm_service.agent.gainstore import GainStore

BIG = {"K": [1.0, 2.0, 3.0, 4.0], "learner": {"theta": [0.123456789] * 2000}}
"""A payload of ~26 kB, like a real LSTD-Q critic: more than one page of a nearly full disk."""


def good_store(d: Path) -> GainStore:
    s = GainStore(d, "f1")
    s.save({"K": [0.5, 0.5, 0.5, 0.5]})  # generation 1, will be in gain.json.prev
    s.save({"K": [0.6, 0.6, 0.6, 0.6]})  # generation 2, in gain.json
    return s


def assert_good_generations_untouched(d: Path, before: dict[str, bytes]) -> None:
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.name.startswith("gain")} == before
    g = GainStore(d, "f1").load()
    assert g is not None and g.source == "gain.json" and g.generation == 2


def snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in d.iterdir() if p.name.startswith("gain")}


def test_a_short_write_on_a_full_disk_fails_the_save_and_keeps_both_generations(small_disk):
    d = small_disk.path / "f1"
    s = good_store(d)
    before = snapshot(d)
    small_disk.fill(leave_bytes=4096)  # room for one page: os.write writes part of the record
    for _ in range(3):  # today: the 1st torn save is renamed in place, the 2nd pushes it to .prev
        with pytest.raises(OSError) as e:
            s.save(BIG)
        assert e.value.errno == errno.ENOSPC
    assert_good_generations_untouched(d, before)
    small_disk.free()
    assert s.save(BIG) == 3  # room again: the next save goes through, generation 3
    g = GainStore(d, "f1").load()
    assert g is not None and g.generation == 3 and g.payload == BIG
    assert GainStore(d, "f1")._read(d / "gain.json.prev").generation == 2  # type: ignore[union-attr]


def short_then_enospc(real_write):
    """``os.write`` of a nearly full disk: the first call writes half, the next finds no room."""
    state = {"calls": 0}

    def write(fd: int, data) -> int:
        state["calls"] += 1
        if state["calls"] == 1:
            return real_write(fd, bytes(data[: max(1, len(data) // 2)]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    return write


def test_a_short_write_fails_the_save_and_keeps_both_generations_injected(tmp_path, monkeypatch):
    d = tmp_path / "f1"
    s = good_store(d)
    before = snapshot(d)
    for _ in range(3):
        monkeypatch.setattr(os, "write", short_then_enospc(os.write))
        with pytest.raises(OSError) as e:
            s.save(BIG)
        monkeypatch.undo()
        assert e.value.errno == errno.ENOSPC
    assert not (d / "gain.json.tmp").exists()
    assert_good_generations_untouched(d, before)


def test_short_writes_that_make_progress_are_continued_until_the_record_is_whole(tmp_path,
                                                                                 monkeypatch):
    real = os.write
    calls = []

    def trickle(fd: int, data) -> int:  # a kernel may write any prefix; 1000 bytes at a time
        calls.append(len(data))
        return real(fd, bytes(data[:1000]))

    d = tmp_path / "f1"
    s = good_store(d)
    monkeypatch.setattr(os, "write", trickle)
    assert s.save(BIG) == 3
    monkeypatch.undo()
    assert len(calls) > 10
    g = GainStore(d, "f1").load()
    assert g is not None and g.generation == 3 and g.payload == BIG


def test_a_torn_gain_json_is_never_rotated_over_a_good_prev(tmp_path):
    d = tmp_path / "f1"
    s = good_store(d)
    raw = (d / "gain.json").read_bytes()
    (d / "gain.json").write_bytes(raw[: len(raw) // 2])  # torn by an older version, say
    prev = (d / "gain.json.prev").read_bytes()
    s.save({"K": [0.7, 0.7, 0.7, 0.7]})
    assert (d / "gain.json.prev").read_bytes() == prev  # generation 1 kept, not the torn one
    assert json.loads((d / "gain.json").read_bytes())["payload"]["K"] == [0.7] * 4


def test_a_save_on_a_read_only_disk_fails_and_leaves_the_generations(small_disk):
    d = small_disk.path / "f1"
    s = good_store(d)
    before = snapshot(d)
    small_disk.read_only()
    with pytest.raises(OSError) as e:
        s.save(BIG)
    assert e.value.errno == errno.EROFS
    small_disk.read_only(False)
    assert_good_generations_untouched(d, before)


# ------------------------------------------------------------------ signing timestamp

NOW = 123_456_789_012


def test_signing_timestamp_on_a_full_disk_keeps_the_stored_value_and_the_link_signing(
        small_disk):
    from swarm_service.mavlink.signing import RESERVE_AHEAD, OutgoingTimestamps, TimestampStore

    store = TimestampStore(small_disk.path / "f1" / "signing_timestamp")
    wall = [NOW]
    out = OutgoingTimestamps(store, lambda: wall[0])
    first = out.next()
    assert store.load() == first + RESERVE_AHEAD
    small_disk.fill()
    wall[0] += RESERVE_AHEAD  # the reservation is due again, the disk is full
    assert out.next() == NOW + RESERVE_AHEAD and out.next() == NOW + RESERVE_AHEAD + 1
    assert out.save_errors == 2
    assert store.load() == first + RESERVE_AHEAD  # the previous reservation, whole
    assert [p.name for p in store.path.parent.iterdir()] == ["signing_timestamp"]
    small_disk.free()
    out.next()
    assert out.saves == 2 and store.load() > NOW + RESERVE_AHEAD + 1


def test_signing_timestamp_short_write_fails_and_keeps_the_stored_value_injected(
        tmp_path, monkeypatch):
    from swarm_service.mavlink.signing import TimestampStore

    store = TimestampStore(tmp_path / "signing_timestamp")
    store.save(NOW)
    monkeypatch.setattr(os, "write", short_then_enospc(os.write))
    with pytest.raises(OSError) as e:
        store.save(NOW * 10)  # a torn "12345678901" would read back as a smaller number
    monkeypatch.undo()
    assert e.value.errno == errno.ENOSPC
    assert store.load() == NOW
    assert [p.name for p in tmp_path.iterdir()] == ["signing_timestamp"]


# ------------------------------------------------------------------ the mock's parameters


def mock_params(path: Path):
    from sitl_mock.params import ParamStore

    store = ParamStore(path=path)
    store.set("SIM_WIND_SPD", 3.0)
    assert store.save() and not store.dirty
    return store


def test_mock_parameters_on_a_full_disk_stay_dirty_and_are_saved_when_there_is_room(
        small_disk):
    from sitl_mock.params import ParamStore

    path = small_disk.path / "mock" / "params.json"
    store = mock_params(path)
    before = path.read_bytes()
    small_disk.fill()
    store.set("SIM_WIND_SPD", 4.0)
    assert store.save() is False  # today: OSError out of the mock's run loop
    assert store.dirty and store.save_errors == 1 and path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir()] == ["params.json"]
    small_disk.free()
    assert store.save() and not store.dirty
    again = ParamStore(path=path)
    again.load()
    assert again.get("SIM_WIND_SPD") == 4.0


def test_mock_parameters_on_a_read_only_disk_are_counted_not_raised_injected(tmp_path,
                                                                            monkeypatch):
    import tempfile

    path = tmp_path / "params.json"
    store = mock_params(path)
    before = path.read_bytes()

    def erofs(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", erofs)
    store.set("SIM_WIND_SPD", 4.0)
    assert store.save() is False
    monkeypatch.undo()
    assert store.dirty and store.save_errors == 1 and path.read_bytes() == before


# ------------------------------------------------------------------ the run log


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_run_log_on_a_full_disk_drops_and_counts_records_warns_once_and_resumes(small_disk):
    from swarm_service.agent.runlog import RunLog, read_records

    p = small_disk.path / "f1" / "agent.jsonl"
    warnings: list[str] = []
    log = RunLog(p, "f1", warn=warnings.append)
    log.write("start")
    small_disk.fill()
    for i in range(50):
        log.write("telemetry", i=i, K=[0.123456789] * 50)  # today: OSError out of the tick
    assert log.write_errors >= 40  # (a few fit in the rest of the log's last page)
    assert len(warnings) == 1 and "No space left on device" in warnings[0]
    assert "log_write_errors" in warnings[0]
    small_disk.free()
    log.write("stop")
    log.close()
    assert len(warnings) == 2 and "written again" in warnings[1]
    recs = read_records(p)
    assert recs[0]["type"] == "start" and recs[-1]["type"] == "stop"
    gap = recs[-2]
    assert gap["type"] == "log_gap" and gap["lost_records"] == log.write_errors
    kept = [r["i"] for r in recs if r["type"] == "telemetry"]
    assert len(kept) + log.write_errors == 50


def test_a_run_log_write_that_fails_half_way_leaves_a_line_readers_skip_injected(
        tmp_path, monkeypatch):
    from swarm_service.agent.runlog import RunLog, read_records

    p = tmp_path / "agent.jsonl"
    warnings: list[str] = []
    log = RunLog(p, "f1", warn=warnings.append)
    log.write("start")
    monkeypatch.setattr(os, "write", short_then_enospc(os.write))
    log.write("telemetry", i=1)  # half a line on disk, then ENOSPC
    monkeypatch.undo()
    assert log.write_errors == 1 and len(warnings) == 1
    assert not p.read_bytes().endswith(b"\n")
    log.write("stop")
    log.close()
    assert [r["type"] for r in read_records(p)] == ["start", "log_gap", "stop"]


def test_a_run_log_on_a_read_only_disk_does_not_stop_the_agent_and_is_reopened(small_disk):
    from swarm_service.agent.runlog import RunLog, read_records

    (small_disk.path / "f1").mkdir()
    small_disk.read_only()
    p = small_disk.path / "f1" / "agent.jsonl"
    clock = FakeClock()
    warnings: list[str] = []
    log = RunLog(p, "f1", warn=warnings.append, clock=clock, retry_s=5.0)  # today: OSError
    log.write("start")
    log.write("telemetry", i=0)
    assert log.write_errors == 2 and len(warnings) == 1
    assert "cannot be opened" in warnings[0] and "Read-only file system" in warnings[0]
    small_disk.read_only(False)
    log.write("telemetry", i=1)  # not retried before retry_s: still lost
    clock.t = 5.0
    log.write("telemetry", i=2)
    log.close()
    assert log.write_errors == 3
    recs = read_records(p)
    assert [(r["type"], r.get("i")) for r in recs] == [("log_gap", None), ("telemetry", 2)]
    assert recs[0]["lost_records"] == 3


def test_a_run_log_that_cannot_be_opened_is_retried_later_injected(tmp_path, monkeypatch):
    from swarm_service.agent.runlog import RunLog, read_records

    p = tmp_path / "agent.jsonl"
    real_open = os.open

    def erofs_for_the_log(path, *a, **k):
        if Path(path) == p:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", erofs_for_the_log)
    clock = FakeClock()
    log = RunLog(p, "f1", clock=clock, retry_s=5.0)
    log.write("start")
    clock.t = 10.0
    log.write("telemetry", i=0)  # retried, still failing
    monkeypatch.undo()
    log.write("telemetry", i=1)  # within retry_s of the last attempt
    clock.t = 15.0
    log.write("telemetry", i=2)
    log.close()
    assert log.write_errors == 3
    assert [r["type"] for r in read_records(p)] == ["log_gap", "telemetry"]


# ------------------------------------------------------------------ the learner worker


def scripted_worker(on_accepted, n_candidates: int, clock, observe_error_at: int | None = None):
    """A LearnerWorker over a learner that proposes ``n_candidates`` acceptable gains (the
    model's Riccati gain, P within 5 % of P*), one per sample."""
    import numpy as np

    from swarm_service.agent.learning import LearnerWorker
    from swarm_service.control.guard import GuardLimits
    from swarm_service.control.hdp import Candidate
    from swarm_service.control.models import altitude
    from swarm_service.control.riccati import dare

    pr = altitude()
    Ad, Bd = pr.discrete
    nominal = dare(Ad, Bd, pr.Qd, pr.Rd)

    class Scripted:
        kind = "scripted"

        def __init__(self) -> None:
            self.K = np.array(nominal.K)
            self.seen = 0

        def observe(self, xi, u, xi_next):
            self.seen += 1
            if observe_error_at is not None and self.seen == observe_error_at:
                raise RuntimeError("critic update failed")
            if self.seen > n_candidates:
                return None
            return Candidate(K=np.array(nominal.K), P=nominal.P * (1.0 + 0.01 * self.seen),
                             theta=np.zeros(3), samples=50 + self.seen)

        def accept(self, c):
            self.K = c.K

        def reject(self, c):
            pass

    w = LearnerWorker(Scripted(), Ad, Bd, GuardLimits(), 0.5, clock, on_accepted=on_accepted,
                      reference_P=nominal.P, queue_size=1000)
    w.save_retry_s = 5.0  # the default, set here so that the test reads without it
    return w, np.zeros(4)


def wait_until(pred, timeout_s: float = 10.0) -> None:
    import threading
    import time

    tick = threading.Event()
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "condition not reached in time"
        tick.wait(0.005)


def run_samples(w, z, n: int, now_s: float = 0.0) -> list:
    """Submit ``n`` samples one by one, each after the previous step was polled (so that its
    decision is applied, and its gain saved, before the next step)."""
    events = []
    for _ in range(n):
        steps = w.counters.steps
        w.submit(z, z[:1], z)
        wait_until(lambda s=steps: (events.extend(w.poll(now_s)) or w.counters.steps > s))
    return events


def test_a_failing_gain_save_keeps_learning_counts_and_retries_injected():
    import threading

    clock = FakeClock()
    failing = [True]
    saved: list[int] = []

    def persist(lr) -> None:
        if failing[0]:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), "state/f1/gain.json.tmp")
        saved.append(1)

    w, z = scripted_worker(persist, 6, clock)
    with w:
        events = run_samples(w, z, 7)
        wait_until(lambda: w.counters.save_errors == 6)  # the 6th decision applied by the 7th
        assert [e.accepted for e in events] == [True] * 6  # today: 1 accepted, thread dead
        c = w.counters
        assert not c.frozen and c.error == "" and w.error is None and c.save_pending
        assert c.dropped_samples == 0 and any(t.name == "learner" for t in threading.enumerate())
        notices = w.take_notices()
        assert [n.kind for n in notices] == ["gain_save_failed"]  # once per streak
        assert "Read-only file system" in notices[0].message
        failing[0] = False
        clock.t = 5.0  # the retry is due: the next sample saves the gain in use, no new one
        run_samples(w, z, 1)
        wait_until(lambda: w.counters.saves == 1)
        assert not w.counters.save_pending and saved == [1]
        assert [n.kind for n in w.take_notices()] == ["gain_saved"]
    assert w.snapshot()["save_errors"] == 6


def test_a_pending_save_is_retried_even_when_no_sample_comes():
    """A frozen learner gets no samples; the worker still wakes every ``save_retry_s``."""
    import time

    failing = [True]

    def persist(lr) -> None:
        if failing[0]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    w, z = scripted_worker(persist, 1, time.monotonic)
    w.save_retry_s = 0.05
    with w:
        run_samples(w, z, 2)
        wait_until(lambda: w.counters.save_errors >= 1)
        failing[0] = False
        wait_until(lambda: w.counters.saves == 1)  # no sample submitted since


def test_a_gain_store_on_a_read_only_disk_keeps_learning_and_saves_when_writable(small_disk):
    d = small_disk.path / "f1"
    store = GainStore(d, "f1")
    store.save({"K": [0.0] * 4})
    small_disk.read_only()
    clock = FakeClock()
    w, z = scripted_worker(lambda lr: store.save({"K": lr.K.ravel().tolist()}), 4, clock)
    with w:
        events = run_samples(w, z, 5)
        wait_until(lambda: w.counters.save_errors == 4)
        assert sum(e.accepted for e in events) == 4 and not w.counters.frozen
        assert GainStore(d, "f1").load().payload == {"K": [0.0] * 4}  # type: ignore[union-attr]
        small_disk.read_only(False)
        clock.t = 5.0
        run_samples(w, z, 1)
        wait_until(lambda: w.counters.saves == 1)
    g = GainStore(d, "f1").load()
    assert g is not None and g.generation == 2 and g.payload["K"] == w.K.ravel().tolist()


def test_an_unexpected_learner_error_freezes_learning_with_its_reason_for_good():
    clock = FakeClock()
    w, z = scripted_worker(None, 10, clock, observe_error_at=3)
    with w:
        run_samples(w, z, 2)
        w.submit(z, z[:1], z)  # the 3rd sample: observe raises in the worker thread
        wait_until(lambda: w.error is not None)
        w.poll(1.0)
        c = w.counters
        assert c.frozen and c.frozen_reason == "learner_error"  # today: not frozen, unseen
        assert c.error == "RuntimeError: critic update failed"
        assert w.snapshot()["error"] == c.error
        w.relearn()
        w.freeze("plant_change", 2.0)
        w.poll(1000.0)  # long after relearn_after_s
        assert c.frozen and c.frozen_reason == "learner_error"
        w.submit(z, z[:1], z)  # frozen: not queued, not counted as dropped
        assert c.dropped_samples == 0


# ------------------------------------------------------------------ the agent


def make_agent(tmp_path: Path, log_path: Path, progress=None):
    from swarm_service import config
    from swarm_service.agent.runner import Agent, AgentOptions
    from swarm_service.ops.demo import demo_config

    p = tmp_path / "swarm.toml"
    p.write_text(demo_config(3, 21000, [31001, 31002, 31003], tmp_path / "state", "rls", 0.05))
    return Agent(config.load(p), AgentOptions("f1", log_path=log_path), progress=progress)


class LandingLink:
    def __init__(self, calls: list) -> None:
        self.calls = calls

    def land(self):
        self.calls.append("land command")

    def wait_disarmed(self, timeout_s: float):
        self.calls.append("wait disarmed")

        class Hb:
            mode_name = "LAND"

        return Hb()


def test_landing_sends_the_land_command_before_it_writes_anything(tmp_path):
    """Writers that fail as on a full disk (an OSError from the progress stream and the run
    log): the land command still goes out, first.  Today nothing is sent."""
    calls: list = []

    def failing_progress(s: str) -> None:
        calls.append("progress")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    agent = make_agent(tmp_path, tmp_path / "f1.jsonl", progress=failing_progress)

    def failing_log(kind: str, **fields) -> None:
        calls.append(f"log {kind}")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    agent.log.write = failing_log  # type: ignore[method-assign]
    # run_agent's progress never raises; this one does, after the command
    with contextlib.suppress(OSError):
        agent._land(LandingLink(calls))
    assert calls and calls[0] == "land command"


def test_an_agent_whose_run_log_cannot_be_opened_starts_with_logging_degraded(tmp_path):
    """A real OSError without root: the log's folder is a regular file (``mkdir`` fails with
    ``FileExistsError``/``NotADirectoryError``), like a read-only state directory."""
    (tmp_path / "not-a-dir").write_text("x")
    warnings: list[str] = []
    agent = make_agent(tmp_path, tmp_path / "not-a-dir" / "f1.jsonl",
                       progress=warnings.append)  # today: OSError out of Agent()
    agent.log.write("start")
    counters = agent._counters()
    assert counters["log_write_errors"] == 1
    assert counters["gain_save_errors"] == 0 and counters["learner_error"] == ""
    assert len(warnings) == 1 and "cannot be opened" in warnings[0]


def test_an_agent_on_a_read_only_state_dir_starts_with_logging_degraded(small_disk, tmp_path):
    (small_disk.path / "f1").mkdir()
    small_disk.read_only()
    warnings: list[str] = []
    agent = make_agent(tmp_path, small_disk.path / "f1" / "agent.jsonl",
                       progress=warnings.append)
    agent.log.write("start")
    assert agent._counters()["log_write_errors"] == 1
    assert "Read-only file system" in warnings[0]
