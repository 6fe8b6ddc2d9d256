"""The failsafe state machine on a fake clock in 10 ms steps."""

import pytest

from swarm_service.agent.failsafe import Failsafe, FailsafeConfig, Mode, VehicleView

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


# ---------------------------------------------------------------- link loss and re-reading


def run_v(fs, t0, t1, link_age, leader_fresh, vehicle, leader_gone=lambda t: False):
    """Like :func:`run`, with the newest HEARTBEAT (``vehicle(t)``) and liveliness."""
    modes = []
    t = t0
    while t < t1 - 1e-9:
        modes.append((round(t, 2), fs.update(t, link_age(t), leader_fresh(t), leader_gone(t),
                                             vehicle(t))))
        t += DT
    return modes


def hb_every_second(armed=lambda t: True, guided=lambda t: True, silent=lambda t: False):
    """A HEARTBEAT at every whole second (none while ``silent``), as an autopilot sends it."""
    last = {"t": 0.0}

    def view(t):
        if not silent(t) and abs(t - round(t)) < DT / 2:
            last["t"] = round(t)
        return VehicleView(armed(last["t"]), guided(last["t"]), last["t"])

    return view


def test_after_link_loss_control_resumes_only_on_a_heartbeat_received_after_the_loss():
    # telemetry stops at 2.0 s (detected at 3.0 s) and returns at 5.0 s; the position
    # stream is back at once but the next HEARTBEAT only comes at 6.0 s
    fs = Failsafe(FailsafeConfig(link_lost_s=1.0))
    silent = lambda t: 2.0 <= t < 5.5  # noqa: E731
    modes = run_v(fs, 0.0, 9.0, lambda t: (t - 2.0) if 2.0 <= t < 5.0 else 0.02,
                  lambda t: True, hb_every_second(silent=silent))
    assert first(modes, Mode.LINK_LOST) == pytest.approx(3.0, abs=0.02)
    assert all(m == Mode.LINK_LOST for t, m in modes if 3.02 <= t < 5.99)
    assert first([(t, m) for t, m in modes if t > 3.5], Mode.NOMINAL) == pytest.approx(6.0,
                                                                                       abs=0.02)


def test_link_back_with_the_vehicle_taken_by_the_autopilot_is_not_resumed():
    # during the loss the autopilot's own failsafe switched to RTL: the agent stays passive
    # (OVERRIDE) until the vehicle is back in GUIDED for clear_s
    fs = Failsafe(FailsafeConfig(link_lost_s=1.0, clear_s=1.0))
    guided = lambda t: not (4.0 <= t < 8.0)  # noqa: E731
    modes = run_v(fs, 0.0, 12.0, lambda t: (t - 2.0) if 2.0 <= t < 5.0 else 0.02,
                  lambda t: True, hb_every_second(guided=guided, silent=lambda t: 2 <= t < 4.5))
    assert all(m == Mode.LINK_LOST for t, m in modes if 3.02 <= t < 4.99)
    assert all(m == Mode.OVERRIDE for t, m in modes if 5.01 <= t < 8.99)
    assert first([(t, m) for t, m in modes if t > 5.0], Mode.NOMINAL) == pytest.approx(
        9.0, abs=0.02)  # GUIDED again at 8 s, + clear_s


def test_a_pilot_mode_change_mid_flight_makes_the_agent_passive_at_once():
    fs = Failsafe(FailsafeConfig(clear_s=1.0))
    modes = run_v(fs, 0.0, 10.0, lambda t: 0.02, lambda t: True,
                  hb_every_second(guided=lambda t: not (3.0 <= t < 6.0)))
    assert first(modes, Mode.OVERRIDE) == pytest.approx(3.0, abs=0.02)
    assert first([(t, m) for t, m in modes if t > 3.0], Mode.NOMINAL) == pytest.approx(
        7.0, abs=0.02)
    assert not Mode.OVERRIDE.flying and not Mode.LINK_LOST.flying and Mode.LEADER_HOLD.flying


def test_leader_liveliness_gone_holds_at_once_and_clears_with_the_token():
    fs = Failsafe(FailsafeConfig(clear_s=1.0))
    gone = lambda t: 2.0 <= t < 4.0  # noqa: E731
    modes = run_v(fs, 0.0, 8.0, lambda t: 0.02, lambda t: True, lambda t: None, gone)
    assert first(modes, Mode.LEADER_HOLD) == pytest.approx(2.0, abs=0.02)
    assert first([(t, m) for t, m in modes if t > 2.0], Mode.NOMINAL) == pytest.approx(
        5.0, abs=0.02)


def test_link_loss_outranks_override_outranks_landing_outranks_hold():
    fs = Failsafe(FailsafeConfig(link_lost_s=1.0))
    # leader gone at 1 s (hold at 4 s, land at 11 s); override 12-13 s; link loss 14-16 s
    modes = run_v(fs, 0.0, 18.0, lambda t: (t - 13.0) if 13.0 <= t < 16.0 else 0.02,
                  lambda t: t < 1.0,
                  hb_every_second(guided=lambda t: not (12.0 <= t < 13.0),
                                  silent=lambda t: 13 <= t < 16))
    at = dict(modes)
    assert at[5.0] == Mode.LEADER_HOLD
    assert at[11.5] == Mode.LEADER_LAND
    assert at[12.5] == Mode.OVERRIDE
    assert at[14.5] == Mode.LINK_LOST
    assert at[17.5] == Mode.LEADER_LAND  # the landing latch survives everything above it


def test_failsafe_timings_are_validated():
    with pytest.raises(ValueError, match="leader_land_s"):
        FailsafeConfig(leader_lost_s=5.0, leader_land_s=4.0)
    with pytest.raises(ValueError, match="link_lost_s"):
        FailsafeConfig(link_lost_s=float("nan"))
