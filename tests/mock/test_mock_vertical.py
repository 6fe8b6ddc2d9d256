"""ArduCopter's vertical controller pieces (sitl_mock/vertical.py, shaping.py), pure."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock import shaping
from sitl_mock.vertical import Motors, PosControlU, VerticalGains, jerk_used, pilot_desired_throttle


def test_the_jerk_used_is_psc_jerk_z_capped_by_the_acceleration_filters() -> None:
    g = VerticalGains()
    assert jerk_used(g, 1.0) == pytest.approx(5.0)
    fifty = VerticalGains(jerk_max_m_s3=50.0)
    # min(g, WPNAV_ACCEL_Z = 1 m/s²) · 2π · PSC_ACCZ_FLTE 20 Hz / 5
    assert jerk_used(fifty, 1.0) == pytest.approx(2.0 * math.pi * 20.0 / 5.0)
    assert jerk_used(fifty, 2.5) == pytest.approx(50.0)  # the cap is 62.8 there
    assert jerk_used(VerticalGains(jerk_max_m_s3=50.0, acc_fltt_hz=5.0), 1.0) == pytest.approx(
        2.0 * math.pi
    )
    assert jerk_used(VerticalGains(jerk_max_m_s3=50.0, acc_flte_hz=0.0), 1.0) == 50.0


@settings(max_examples=200, deadline=None)
@given(
    err=st.floats(-50.0, 50.0),
    p=st.floats(0.1, 10.0),
    lim=st.floats(0.1, 20.0),
)
def test_inv_sqrt_controller_inverts_sqrt_controller(err: float, p: float, lim: float) -> None:
    out = shaping.sqrt_controller(err, p, lim, 0.0)
    assert shaping.inv_sqrt_controller(out, p, lim) == pytest.approx(err, abs=1e-9, rel=1e-9)
    # and the output never overshoots the error in one step
    assert abs(shaping.sqrt_controller(err, p, lim, 0.01)) <= abs(err) / 0.01 + 1e-12


@settings(max_examples=100, deadline=None)
@given(target=st.floats(-8.0, 8.0), start=st.floats(-8.0, 8.0), jerk=st.floats(0.5, 50.0))
def test_shape_accel_moves_at_most_jerk_dt_and_lands_on_the_target(
    target: float, start: float, jerk: float
) -> None:
    dt = 0.005
    a = start
    for _ in range(round(16.0 / jerk / dt) + 2):
        nxt = shaping.shape_accel(target, a, jerk, dt)
        assert abs(nxt - a) <= jerk * dt + 1e-12
        a = nxt
    assert a == pytest.approx(target, abs=1e-12)


def test_an_acceleration_input_ramps_at_the_jerk_and_integrates_into_the_trajectory() -> None:
    zc = PosControlU()
    zc.set_limits(1.5, 2.5, 1.0)
    zc.init(10.0, 0.0, 0.0, 0.39, 0.39)
    dt = 0.0025
    for i in range(round(0.6 / dt)):
        zc.input_accel(1.0, dt)
        if i == round(0.1 / dt) - 1:
            assert zc.accel_desired == pytest.approx(0.5, abs=1e-9)  # 5 m/s³ · 0.1 s
    for _ in range(round(0.4 / dt)):
        zc.input_accel(0.0, dt)
    # ∫ of the shaped command: the ramps cancel, 1 m/s² × 0.6 s
    assert zc.accel_desired == 0.0
    assert zc.vel_desired == pytest.approx(0.6, abs=1e-3)


def test_a_zero_climb_rate_brakes_at_the_acceleration_limit_and_stops() -> None:
    zc = PosControlU()
    zc.set_limits(1.5, 2.5, 1.0)
    zc.init(10.0, 1.2, 0.0, 0.39, 0.39)
    dt = 0.0025
    steepest = 0.0
    for _ in range(round(3.0 / dt)):
        zc.input_vel_accel(0.0, 0.0, dt)
        steepest = min(steepest, zc.accel_desired)
    assert steepest == pytest.approx(-1.0, abs=1e-6)
    assert abs(zc.vel_desired) < 1e-3


def test_init_is_bumpless_the_first_throttle_is_the_one_flown() -> None:
    zc = PosControlU()
    zc.set_limits(1.5, 2.5, 1.0)
    zc.init(5.0, 0.3, 0.2, 0.42, 0.39)
    zc.input_accel(0.2, 0.0025)
    thr = zc.update(5.0, 0.3, 0.2, 0.39, False, False, 0.0025)
    assert thr == pytest.approx(0.42, abs=2e-3)


def test_motors_low_pass_the_throttle_at_2_hz_and_flag_the_limits() -> None:
    m = Motors(0.39)
    m.set_throttle(1.0, 2.0)
    out = 0.0
    for _ in range(round(1.0 / (2 * math.pi * 2.0) / 0.0025)):
        out = m.output(0.0025)
    assert out == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)  # one time constant
    m.set_throttle(1.5, 0.0)
    assert m.output(0.0025) == 1.0 and m.limit_upper and not m.limit_lower
    m.set_throttle(-0.2, 0.0)
    assert m.output(0.0025) == 0.0 and m.limit_lower


def test_mid_stick_is_the_hover_throttle() -> None:
    for hover in (0.2, 0.365, 0.5, 0.6):
        assert pilot_desired_throttle(0.5, hover) == pytest.approx(hover, abs=1e-9)
    assert pilot_desired_throttle(0.0, 0.365) == 0.0
    assert pilot_desired_throttle(1.0, 0.365) == pytest.approx(1.0)


def test_the_mocks_vertical_model_is_a_first_order_lag_of_about_a_tenth_of_a_second():
    """``sitl_mock.model.vertical_model``: what ``swarm report`` takes as the true vehicle
    (a chirp streamed at 20 Hz, fitted by the agent's own LagIdentifier)."""
    from sitl_mock.model import vertical_model

    m = vertical_model()
    assert 0.05 <= m["tau_s"] <= 0.2, m
    assert 0.8 <= m["input_gain"] <= 1.25 and abs(m["disturbance_mps2"]) < 0.05, m
    assert m["residual_rms_mps"] < 0.01, m
