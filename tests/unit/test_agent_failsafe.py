"""The failsafe state machine on a fake clock in 10 ms steps."""

import pytest

from swarm_service.agent.failsafe import Failsafe, FailsafeConfig, Mode, plausible

DT = 0.01


def run(fs, t0, t1, link_age, leader_fresh):
    modes = []
    t = t0
    while t < t1 - 1e-9:
        modes.append((round(t, 2), fs.update(t, link_age(t), leader_fresh(t))))
        t += DT
    return modes


def first(modes, mode):
    return next(t for t, m in modes if m == mode)


def test_leader_lost_holds_after_3_s_and_lands_after_10_s():
    fs = Failsafe(FailsafeConfig())
    modes = run(fs, 0.0, 20.0, lambda t: 0.02, lambda t: t < 5.0)
    assert first(modes, Mode.LEADER_HOLD) == pytest.approx(5.0 - DT + 3.0, abs=0.02)
    assert first(modes, Mode.LEADER_LAND) == pytest.approx(5.0 - DT + 10.0, abs=0.02)
    assert modes[-1][1] == Mode.LEADER_LAND


def test_hold_clears_only_after_the_leader_is_back_for_clear_s():
    fs = Failsafe(FailsafeConfig())
    modes = run(fs, 0.0, 12.0, lambda t: 0.02, lambda t: t < 1.0 or t >= 6.0)
    assert first(modes, Mode.LEADER_HOLD) == pytest.approx(4.0 - DT, abs=0.02)
    back = [t for t, m in modes if t >= 6.0 and m == Mode.NOMINAL]
    assert back[0] == pytest.approx(7.0, abs=0.02)  # 1 s of continuous leader information


def test_landing_is_latched_even_if_the_leader_returns():
    fs = Failsafe(FailsafeConfig())
    run(fs, 0.0, 12.0, lambda t: 0.02, lambda t: t < 1.0)
    modes = run(fs, 12.0, 15.0, lambda t: 0.02, lambda t: True)
    assert all(m == Mode.LEADER_LAND for _, m in modes)


def test_no_leader_yet_is_not_leader_lost():
    fs = Failsafe(FailsafeConfig())
    modes = run(fs, 0.0, 30.0, lambda t: 0.02, lambda t: False)
    assert all(m == Mode.NOMINAL for _, m in modes)


def test_link_loss_has_priority_and_clears_with_the_link():
    fs = Failsafe(FailsafeConfig(link_lost_s=1.0))
    modes = run(fs, 0.0, 10.0, lambda t: (t - 2.0) if 2.0 <= t < 5.0 else 0.02,
                lambda t: t < 4.0 or t > 4.5)
    assert first(modes, Mode.LINK_LOST) == pytest.approx(3.0, abs=0.02)
    assert all(m == Mode.LINK_LOST for t, m in modes if 3.02 <= t < 4.99)
    assert all(m == Mode.NOMINAL for t, m in modes if t >= 5.01)


def test_implausible_leader_jumps_are_refused():
    cfg = FailsafeConfig(max_jump_m=5.0, max_speed_mps=10.0)
    assert plausible(None, None, 2.0, 0.5, 0.0, cfg)
    assert plausible(2.0, 0.0, 2.5, 0.5, 0.05, cfg)
    assert not plausible(2.0, 0.0, 9.0, 0.5, 0.05, cfg)  # 7 m in 50 ms
    assert not plausible(2.0, 0.0, 2.0, 25.0, 0.05, cfg)  # 25 m/s climb
