import json
import os
import threading
import time

import numpy as np
import pytest

from swarm_service.agent.controller import (
    Exploration,
    FollowerController,
    LeaderController,
    VerticalState,
)
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import LearnerWorker
from swarm_service.agent.loop import FixedRateLoop
from swarm_service.control.experiments import initial_gain
from swarm_service.control.guard import GuardLimits
from swarm_service.control.hdp import QPIConfig, QPILearner
from swarm_service.control.models import altitude, zoh
from swarm_service.control.riccati import dare


class FakeClock:
    """A monotonic clock advanced by the code under test (sleep) or by the test."""

    def __init__(self, step_cost_s: float = 0.0) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


def test_loop_runs_on_absolute_deadlines_with_a_fake_clock():
    c = FakeClock()
    loop = FixedRateLoop(0.01, c, c.sleep)
    starts = []

    def tick(info):
        starts.append(info.start_s)
        c.t += 0.002  # execution time

    loop.run(tick, max_ticks=100)
    np.testing.assert_allclose(np.diff(starts), 0.01, atol=1e-12)
    assert loop.stats.overruns == 0 and loop.stats.skipped == 0
    assert loop.stats.percentile("exec", 0.99) == pytest.approx(0.002)


def test_overrun_skips_missed_periods_instead_of_bursting():
    c = FakeClock()
    loop = FixedRateLoop(0.01, c, c.sleep)
    starts = []

    def tick(info):
        starts.append((info.start_s, info.skipped_before))
        if info.index == 3:
            c.t += 0.035  # 3.5 periods
        else:
            c.t += 0.001

    loop.run(tick, max_ticks=8)
    assert loop.stats.overruns == 1
    # after the long tick, the next one starts at the next free slot, not at once 3 times
    t = [s for s, _ in starts]
    # tick 3 ran 0.030-0.065: due times 0.04 and 0.05 are skipped, the one due at 0.06 runs
    # late at once, then the grid resumes (0.07, 0.08, ...)
    assert loop.stats.skipped == 2
    assert t[4] == pytest.approx(0.065)
    assert starts[4][1] == 2
    assert t[5] == pytest.approx(0.07)
    assert np.all(np.diff(t[5:]) == pytest.approx(0.01))


def closed_loop(controller, pr, steps, t0=0.0, leader_alt=2.0):
    """Drive the follower controller on the exact discrete plant (no I/O)."""
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    x = np.array([0.0, leader_alt + controller.offset_m + 0.3])
    outs = []
    for k in range(steps):
        out = controller.step(VerticalState(x[1], x[0]), pr.Ts, t0 + k * pr.Ts,
                              [(5.0, np.array([leader_alt, 0.0]))])
        x = Ad @ x + Bd[:, 0] * (out.a_up_mps2 / pr.b)
        outs.append(out)
    return x, outs


def test_follower_reaches_its_formation_point_and_yields_exact_samples():
    pr = altitude()
    K = dare(*pr.discrete, pr.Qd, pr.Rd).K
    fc = FollowerController(pr, 1.0, K, 4.0, 4.0, Exploration(0.0, 1, 10.0))
    fc.initialise(VerticalState(3.3, 0.0))
    x, outs = closed_loop(fc, pr, 200)
    assert x[1] == pytest.approx(3.0, abs=1e-3)
    assert abs(outs[-1].formation_error_m) < 1e-3
    Ad, Bd = pr.discrete
    xi, u, xn = outs[50].sample
    np.testing.assert_allclose(xn, Ad @ xi + Bd @ u, atol=1e-9)


def test_gain_swap_is_bumpless_and_the_spanning_sample_is_withheld():
    pr = altitude()
    K = dare(*pr.discrete, pr.Qd, pr.Rd).K
    fc = FollowerController(pr, 0.0, K, 40.0, 40.0, Exploration(0.0, 1, 10.0))
    meas = VerticalState(2.5, 0.1)
    fc.initialise(meas)
    nb = [(5.0, np.array([2.4, 0.0]))]
    fc.step(meas, 0.05, 0.0, nb)
    chi_x = fc._prev[0][:2]  # the tracking error the swap must not bump

    def u_now():
        return float((-fc.K @ np.concatenate([chi_x, fc.z]))[0])

    u_before = u_now()
    fc.set_gain(K * 1.3)
    u_after = u_now()
    assert u_after == pytest.approx(u_before, abs=1e-12)
    assert fc.step(meas, 0.05, 0.05, nb).sample is None
    assert fc.step(meas, 0.05, 0.10, nb).sample is not None


def test_initialise_starts_at_hover():
    pr = altitude()
    K = dare(*pr.discrete, pr.Qd, pr.Rd).K
    fc = FollowerController(pr, 1.0, K, 4.0, 4.0, Exploration(0.0, 1, 10.0))
    fc.initialise(VerticalState(3.0, 0.0))
    out = fc.step(VerticalState(3.0, 0.0), 0.05, 0.0, [(5.0, np.array([2.0, 0.0]))])
    assert abs(out.a_up_mps2) < 1e-9


def test_saturation_freezes_the_internal_model_and_withholds_the_sample():
    pr = altitude()
    K = dare(*pr.discrete, pr.Qd, pr.Rd).K
    fc = FollowerController(pr, 0.0, K, 0.5, 0.5, Exploration(0.0, 1, 10.0))
    out1 = fc.step(VerticalState(10.0, 0.0), 0.05, 0.0, [(5.0, np.array([2.0, 0.0]))])
    assert out1.saturated and out1.a_up_mps2 == -0.5
    z_before = fc.z.copy()
    out2 = fc.step(VerticalState(10.0, 0.0), 0.05, 0.05, [(5.0, np.array([2.0, 0.0]))])
    assert out2.sample is None
    np.testing.assert_array_equal(fc.z, z_before)


def test_leader_follows_its_a_to_b_to_a_profile():
    lc = LeaderController(2.0, 3.0, 30.0, 4.0, 3.0, 4.0, 4.0)
    assert lc.reference(0.0)[0] == pytest.approx(2.0)
    assert lc.reference(15.0)[0] == pytest.approx(3.0)
    a, v = lc.step(VerticalState(1.9, 0.0), 0.0)
    assert a > 0 and v.tolist() == [1.9, 0.0]


def make_worker(delay_s=0.0, deadline_s=0.025, clock=time.monotonic, warmup=20):
    pr = altitude()
    Ad, Bd = pr.discrete
    K0 = initial_gain(pr, discrete=True)
    learner = QPILearner(pr.Qd, pr.Rd, K0, QPIConfig(warmup=warmup, min_samples_per_policy=10))
    return pr, LearnerWorker(learner, Ad, Bd, GuardLimits(), deadline_s, clock,
                             inject_delay_s=delay_s)


def feed(pr, worker, steps, rng, pace_s=0.002):
    Ad, Bd = pr.discrete
    xi = np.array([0.0, 0.3, 0.0, 0.0])
    events = []
    for k in range(steps):
        u = -worker.K @ xi + 0.05 * rng.normal(size=1)
        xn = Ad @ xi + Bd @ u
        worker.submit(xi, u, xn)
        xi = xn
        time.sleep(pace_s)
        events += worker.poll(k * 0.05)
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and worker._in.qsize():
        time.sleep(0.01)
    time.sleep(0.05)
    events += worker.poll(steps * 0.05)
    return events


def test_learner_worker_accepts_improving_gains_within_the_deadline():
    """On a clock that only the test moves (time stands still): every step is within its
    deadline, so this checks what is accepted and where the gain goes, not how busy the
    machine is (a wall clock missed the 25 ms budget now and then on a loaded 2-core CI
    machine: the queue wait counts).  Lateness on a clock is tested with a fake clock in
    test_deadline_fallback_with_a_fake_clock and test_late_learner_steps_are_counted."""
    pr, w = make_worker(clock=lambda: 0.0)
    with w:
        events = feed(pr, w, 200, np.random.default_rng(0))
    acc = [e for e in events if e.accepted]
    assert len(acc) >= 3
    assert w.counters.deadline_misses == 0
    ref = dare(*pr.discrete, pr.Qd, pr.Rd).K
    assert np.linalg.norm(w.K - ref) / np.linalg.norm(ref) < 1e-2


def test_late_learner_steps_are_counted_and_keep_the_previous_gain():
    pr, w = make_worker(delay_s=0.03, deadline_s=0.01, warmup=12)
    K_before = w.K.copy()
    with w:
        events = feed(pr, w, 40, np.random.default_rng(1), pace_s=0.035)
    assert w.counters.deadline_misses > 0
    assert all(not e.accepted and e.reason == "late" for e in events)
    assert any(e.reason == "late" for e in events)
    np.testing.assert_array_equal(w.K, K_before)


def test_gain_store_survives_a_torn_newest_file(tmp_path):
    s = GainStore(tmp_path, "f1")
    s.save({"K": [1.0, 2.0]})
    s.save({"K": [3.0, 4.0]})
    assert GainStore(tmp_path, "f1").load().payload == {"K": [3.0, 4.0]}
    raw = (tmp_path / "gain.json").read_bytes()
    (tmp_path / "gain.json").write_bytes(raw[: len(raw) // 2])  # torn write
    g = GainStore(tmp_path, "f1").load()
    assert g.payload == {"K": [1.0, 2.0]} and g.source == "gain.json.prev"
    # a valid file of another agent, or with a flipped byte, is not trusted either
    doc = json.loads(raw)
    doc["payload"]["K"][0] = 9.0
    (tmp_path / "gain.json").write_text(json.dumps(doc))
    assert GainStore(tmp_path, "f1").load().source == "gain.json.prev"
    assert GainStore(tmp_path, "other").load() is None


def test_gain_store_refuses_non_finite_gains(tmp_path):
    with pytest.raises(ValueError, match="non-finite"):
        GainStore(tmp_path, "a").save({"K": [float("nan")]})
    assert not os.path.exists(tmp_path / "gain.json")


def test_gain_store_survives_sigkill_during_saves(tmp_path):
    """A child process saves in a tight loop and is SIGKILLed at a random moment; whatever is
    on disk afterwards loads, and is one of the generations written."""
    import signal
    import subprocess
    import sys

    code = ("import sys; from swarm_service.agent.gainstore import GainStore\n"
            "s = GainStore(sys.argv[1], 'f1')\n"
            "i = 0\n"
            "while True:\n"
            "    i += 1; s.save({'K': [float(i)] * 4, 'pad': 'x' * 20000})\n"
            "    print(i, flush=True) if i == 3 else None\n")
    for trial in range(5):
        d = tmp_path / f"t{trial}"
        p = subprocess.Popen([sys.executable, "-c", code, str(d)], stdout=subprocess.PIPE)
        try:
            assert p.stdout is not None
            p.stdout.readline()
            time.sleep(0.01 * trial)
            p.send_signal(signal.SIGKILL)
        finally:
            p.kill()
            p.wait(10)
        g = GainStore(d, "f1").load()
        assert g is not None and g.payload["K"][0] >= 2.0


def test_worker_thread_error_does_not_raise_into_the_tick():
    _pr, w = make_worker()

    def boom(*a):
        raise RuntimeError("learner bug")

    w.learner.observe = boom  # type: ignore[method-assign]
    with w:
        w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
        t = threading.Event()
        t.wait(0.2)
        assert w.poll(0.0) == []
    assert isinstance(w.error, RuntimeError)


def test_kalman_filter_reduces_sensor_noise_and_tracks_the_lag_state():
    from swarm_service.control.estimator import VerticalKalman
    from swarm_service.control.models import altitude_lagged

    pr = altitude_lagged(0.05)
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    kf = VerticalKalman(Ad, Bd, 0.005, 0.01)
    rng = np.random.default_rng(0)
    s = np.array([0.0, 2.0, 0.0])
    err_raw, err_kf = [], []
    u_prev = 0.0
    for k in range(2000):
        u = 0.05 * np.sin(0.5 * k * pr.Ts)
        v_m, p_m = s[0] + 0.01 * rng.normal(), s[1] + 0.005 * rng.normal()
        xh = kf.step(v_m, p_m, u_prev=u_prev)
        if k > 100:
            err_raw.append(v_m - s[0])
            err_kf.append(xh[0] - s[0])
        s = Ad @ s + Bd[:, 0] * u
        u_prev = u
    assert np.std(err_kf) < 0.8 * np.std(err_raw)


def test_follower_with_lag_state_settles_in_formation():
    from swarm_service.control.estimator import VerticalKalman
    from swarm_service.control.models import altitude_lagged

    pr = altitude_lagged(0.05, q_accel=0.5)
    K = dare(*pr.discrete, pr.Qd, pr.Rd).K
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    fc = FollowerController(pr, 1.0, K, 4.0, 4.0, Exploration(0.0, 1, 10.0),
                            VerticalKalman(Ad, Bd, 0.001, 0.001))
    s = np.array([0.0, 3.3, 0.0])
    fc.initialise(VerticalState(s[1], s[0]))
    for k in range(300):
        out = fc.step(VerticalState(s[1], s[0]), pr.Ts, k * pr.Ts,
                      [(5.0, np.array([2.0, 0.0]))])
        s = Ad @ s + Bd[:, 0] * (out.a_up_mps2 / pr.b)
    assert s[1] == pytest.approx(3.0, abs=5e-3)
    xi, u, xn = out.sample
    A5, B5 = pr.discrete
    np.testing.assert_allclose(xn, A5 @ xi + B5 @ u, atol=2e-3)  # filter is near-exact here


def test_deadline_fallback_with_a_fake_clock():
    """The worker's lateness is judged on the injected clock: a fake clock that the injected
    delay advances makes every step exactly 40 ms late against a 25 ms budget."""
    lock = threading.Lock()

    class Clock:
        t = 0.0

        def __call__(self):
            with lock:
                return self.t

        def sleep(self, s):
            with lock:
                self.t += s

    c = Clock()
    pr = altitude()
    Ad, Bd = pr.discrete
    K0 = initial_gain(pr, discrete=True)
    learner = QPILearner(pr.Qd, pr.Rd, K0, QPIConfig(warmup=5, min_samples_per_policy=5))
    w = LearnerWorker(learner, Ad, Bd, GuardLimits(), 0.025, c, inject_delay_s=0.04,
                      sleep=c.sleep, queue_size=1000)
    rng = np.random.default_rng(0)
    xi = np.array([0.0, 0.3, 0.0, 0.0])
    events = []
    with w:
        for _ in range(40):
            u = -K0 @ xi + 0.05 * rng.normal(size=1)
            xn = Ad @ xi + Bd @ u
            w.submit(xi, u, xn)
            xi = xn
        deadline = time.monotonic() + 5
        while w.counters.steps < 40 and time.monotonic() < deadline:
            events += w.poll(c())
            time.sleep(0.005)
    assert w.counters.steps == 40
    assert w.counters.deadline_misses == 40  # every step: 40 ms of (fake) work > 25 ms
    assert events and all(e.reason == "late" for e in events)
    np.testing.assert_array_equal(w.K, K0)


def _fake_candidate(K, P, samples=50):
    from swarm_service.control.hdp import Candidate

    return Candidate(K=np.array(K), P=np.array(P), theta=np.zeros(3), samples=samples)


class _ScriptedLearner:
    """Proposes the candidates it is given, one per sample (a diverging critic on demand)."""

    kind = "scripted"

    def __init__(self, K0, script):
        self.K = np.array(K0)
        self.script = list(script)

    def observe(self, xi, u, xi_next):
        return self.script.pop(0) if self.script else None

    def accept(self, c):
        self.K = c.K

    def reject(self, c):
        pass


def _drain(w, n):
    deadline = time.monotonic() + 5
    events = []
    while w.counters.steps < n and time.monotonic() < deadline:
        events += w.poll(0.0)
        time.sleep(0.002)
    return events


def test_a_critic_leaving_the_p_trust_region_is_rejected_and_three_in_a_row_freeze():
    """One candidate far outside the trust region is only rejected (a fresh critic's first
    candidate often is); ``p_diverged_after`` of them in a row freeze learning."""
    pr = altitude()
    Ad, Bd = pr.discrete
    nominal = dare(Ad, Bd, pr.Qd, pr.Rd)
    K0 = initial_gain(pr, discrete=True)
    far = _fake_candidate(nominal.K, nominal.P * 40.0)
    script = [_fake_candidate(nominal.K, nominal.P * 1.05),       # fine: accepted
              far,                                               # rejected, counted
              _fake_candidate(nominal.K, nominal.P * 1.02),       # fine: the count restarts
              far, far, far,                                     # the third freezes
              _fake_candidate(nominal.K, nominal.P)]              # never looked at
    w = LearnerWorker(_ScriptedLearner(K0, script), Ad, Bd, GuardLimits(), 1.0,
                      time.monotonic, reference_P=nominal.P, p_trust_region=10.0,
                      queue_size=10, p_diverged_after=3)
    with w:
        events: list = []
        for i in range(6):
            w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
            events += _drain(w, i + 1)
            if i < 5:
                assert not w.counters.frozen, i
        w.submit(np.zeros(4), np.zeros(1), np.zeros(4))  # ignored: frozen
        time.sleep(0.05)
        events += w.poll(0.0)
    assert [e.accepted for e in events] == [True, False, True, False, False, False]
    assert {e.reason for e in events if not e.accepted} == {"trust_region"}
    assert w.counters.frozen and w.counters.frozen_reason == "p_diverged"
    assert w.snapshot()["frozen_reason"] == "p_diverged"
    np.testing.assert_allclose(w.K, nominal.K)  # the last accepted gain stays
    assert w.counters.steps == 6


def test_a_non_finite_critic_freezes_and_consecutive_rejections_freeze_with_their_reason():
    pr = altitude()
    Ad, Bd = pr.discrete
    nominal = dare(Ad, Bd, pr.Qd, pr.Rd)
    K0 = initial_gain(pr, discrete=True)
    bad = nominal.P.copy()
    bad[0, 0] = np.nan
    w = LearnerWorker(_ScriptedLearner(K0, [_fake_candidate(nominal.K, bad)]), Ad, Bd,
                      GuardLimits(), 1.0, time.monotonic, reference_P=nominal.P)
    with w:
        w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
        ev = _drain(w, 1)
    assert ev[0].reason == "non_finite" and w.counters.frozen_reason == "p_diverged"
    np.testing.assert_array_equal(w.K, K0)
    # three not-PD candidates in a row with max_consecutive_rejections=3
    notpd = _fake_candidate(nominal.K, -nominal.P)
    w = LearnerWorker(_ScriptedLearner(K0, [notpd] * 3), Ad, Bd, GuardLimits(), 1.0,
                      time.monotonic, max_consecutive_rejections=3, queue_size=10)
    with w:
        for _ in range(3):
            w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
        ev = _drain(w, 3)
    assert [e.reason for e in ev] == ["not_pd"] * 3
    assert w.counters.frozen and w.counters.frozen_reason == "rejections"


class _ResettableLearner(_ScriptedLearner):
    def __init__(self, K0, script):
        super().__init__(K0, script)
        self.resets = 0

    def reset(self):
        self.resets += 1


def test_a_frozen_learner_restarts_with_a_fresh_critic_a_bounded_number_of_times():
    pr = altitude()
    Ad, Bd = pr.discrete
    nominal = dare(Ad, Bd, pr.Qd, pr.Rd)
    K0 = initial_gain(pr, discrete=True)
    far = _fake_candidate(nominal.K, nominal.P * 50.0)
    learner = _ResettableLearner(K0, [far, far, _fake_candidate(nominal.K, nominal.P), far,
                                      far, far])
    w = LearnerWorker(learner, Ad, Bd, GuardLimits(), 1.0, time.monotonic,
                      reference_P=nominal.P, relearn_after_s=10.0, max_relearns=1,
                      queue_size=10, p_diverged_after=1)

    def one(now):
        w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
        deadline = time.monotonic() + 5
        n = w.counters.steps
        ev = []
        while w.counters.steps == n and time.monotonic() < deadline:
            ev += w.poll(now)
            time.sleep(0.002)
        return ev

    with w:
        assert one(0.0)[0].reason == "trust_region" and w.counters.frozen
        w.poll(9.9)
        assert w.counters.frozen  # not yet
        w.poll(10.0)
        assert not w.counters.frozen and w.counters.relearns_total == 1
        assert one(10.1)[0].reason == "trust_region" and w.counters.frozen
        w.poll(30.0)
        assert w.counters.frozen  # max_relearns=1 without an accepted update in between
        assert learner.resets == 1
    assert w.snapshot()["relearns"] == 1
    np.testing.assert_array_equal(w.K, K0)  # the flown gain never moved


def test_an_accepted_update_renews_the_relearn_allowance():
    pr = altitude()
    Ad, Bd = pr.discrete
    nominal = dare(Ad, Bd, pr.Qd, pr.Rd)
    K0 = initial_gain(pr, discrete=True)
    far = _fake_candidate(nominal.K, nominal.P * 50.0)
    good = _fake_candidate(nominal.K, nominal.P)
    learner = _ResettableLearner(K0, [far, good, far])
    w = LearnerWorker(learner, Ad, Bd, GuardLimits(), 1.0, time.monotonic,
                      reference_P=nominal.P, relearn_after_s=1.0, max_relearns=1,
                      queue_size=10, p_diverged_after=1)
    with w:
        for now in (0.0, 2.0, 3.0):
            w.poll(now)
            w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
            _drain(w, w.counters.steps + 1)
        w.poll(5.0)
    assert learner.resets == 2 and w.counters.accepted == 1 and not w.counters.frozen


def test_a_critic_rejected_too_often_in_a_row_is_replaced_and_the_gain_flies_on():
    pr = altitude()
    Ad, Bd = pr.discrete
    nominal = dare(Ad, Bd, pr.Qd, pr.Rd)
    K0 = initial_gain(pr, discrete=True)
    notpd = _fake_candidate(nominal.K, -nominal.P)
    good = _fake_candidate(nominal.K, nominal.P)
    learner = _ResettableLearner(K0, [notpd] * 3 + [notpd] * 3 + [good] + [notpd] * 3)
    w = LearnerWorker(learner, Ad, Bd, GuardLimits(), 1.0, time.monotonic,
                      max_consecutive_rejections=100, restart_after_rejections=3,
                      max_relearns=1, queue_size=20)
    with w:
        for i in range(10):
            w.submit(np.zeros(4), np.zeros(1), np.zeros(4))
            _drain(w, i + 1)
        w.submit(np.zeros(4), np.zeros(1), np.zeros(4))  # lets the worker apply decisions
        _drain(w, 11)
    # 3 rejections: a fresh critic; 3 more: no second restart (max_relearns=1 without an
    # accepted update); the accepted update renews the allowance; 3 more: a restart again
    assert learner.resets == 2 and w.counters.critic_restarts == 2
    assert not w.counters.frozen and w.counters.accepted == 1
    np.testing.assert_allclose(w.K, nominal.K)
