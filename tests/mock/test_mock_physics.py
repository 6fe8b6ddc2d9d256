"""Pure physics of the simulated airframe: equilibria, limits, lag, ground, gusts, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock import physics
from sitl_mock.control import lean_angles
from sitl_mock.physics import Command, PhysicsParams, State
from sitl_mock.vertical import thrust_to_actuator

CALM = PhysicsParams(gust_max_m_s=0.0)


def _fly(state: State, cmd: Command, p: PhysicsParams, seconds: float, seed: int = 0) -> State:
    rng = np.random.default_rng(seed)
    dt = 0.005
    for _ in range(round(seconds / dt)):
        state = physics.step(state, cmd, p, dt, rng)
    return state


def _airborne(alt_m: float = 10.0, thrust_n: float = 0.0) -> State:
    return State(pos_ned_m=(0.0, 0.0, -alt_m), on_ground=False, thrust_n=thrust_n)


def test_rotor_limit_gives_sitls_thrust_to_weight_while_the_papers_22000_rpm_cannot_hover() -> None:
    p = PhysicsParams()
    # ArduCopter SITL's quad learns a hover throttle of 0.365 (sitl-traces/params.json)
    assert p.weight_n / p.thrust_max_n == pytest.approx(0.365, abs=0.001)
    paper = physics.thrust_from_omega(22000 * physics.RPM_TO_RAD_S)
    assert paper < p.weight_n  # why the rotor limit cannot be the paper's operating point
    assert physics.omega_from_thrust(paper) == pytest.approx(22000 * physics.RPM_TO_RAD_S)


def test_hover_thrust_holds_altitude_in_calm_air() -> None:
    p = CALM
    s = _fly(_airborne(5.0, p.weight_n), Command(thrust_n=p.weight_n), p, 5.0)
    assert abs(s.altitude_m - 5.0) < 1e-6
    assert abs(s.vel_ned_m_s[2]) < 1e-6


def test_no_thrust_falls_at_g_before_drag_matters() -> None:
    p = CALM
    s = _fly(_airborne(100.0), Command(thrust_n=0.0), p, 0.2)
    # v = g t less a little drag
    assert 0.95 * 9.81 * 0.2 < s.vel_ned_m_s[2] <= 9.81 * 0.2 + 1e-9


def test_thrust_command_is_limited_to_the_rotor_maximum() -> None:
    p = CALM
    s = _fly(_airborne(10.0, p.thrust_max_n), Command(thrust_n=100.0), p, 0.5)
    assert s.thrust_n <= p.thrust_max_n + 1e-12
    # climbing acceleration cannot exceed (Fmax - mg)/m
    a_up = -s.accel_ned_m_s2[2]
    assert a_up <= (p.thrust_max_n - p.weight_n) / p.mass_kg + 1e-9


def test_actuator_lag_reaches_63_percent_after_one_time_constant() -> None:
    p = CALM
    s = _fly(_airborne(50.0), Command(thrust_n=1.0), p, p.thrust_tau_s)
    assert s.thrust_n == pytest.approx(1.0 - math.exp(-1.0), rel=1e-3)


def test_vehicle_never_goes_below_ground_and_rests_on_it() -> None:
    p = CALM
    s = _fly(_airborne(1.0), Command(thrust_n=0.0), p, 3.0)
    assert s.on_ground
    assert s.pos_ned_m[2] == 0.0
    assert s.vel_ned_m_s == (0.0, 0.0, 0.0)


def test_a_grounded_vehicle_lifts_off_only_with_more_thrust_than_weight() -> None:
    p = CALM
    s = _fly(State(), Command(thrust_n=0.9 * p.weight_n), p, 1.0)
    assert s.on_ground and s.altitude_m == 0.0
    s = _fly(s, Command(thrust_n=1.3 * p.weight_n), p, 1.0)
    assert not s.on_ground and s.altitude_m > 0.5


def test_tilt_accelerates_horizontally_and_drag_bounds_the_speed() -> None:
    p = CALM
    roll = 0.0
    pitch = -math.radians(20)  # nose down → forward (north)
    hover_tilted = p.weight_n / math.cos(pitch)
    s = _fly(_airborne(50.0, hover_tilted), Command(hover_tilted, roll, pitch, 0.0), p, 30.0)
    vn = s.vel_ned_m_s[0]
    assert vn > 1.0
    # terminal speed where drag balances the horizontal thrust component
    f_h = hover_tilted * math.sin(-pitch)
    c1, c2 = p.drag_lin_n_per_m_s, p.drag_quad_n_per_m2_s2
    v_term = (-c1 + math.sqrt(c1 * c1 + 4 * c2 * f_h)) / (2 * c2)
    assert vn == pytest.approx(v_term, rel=0.05)


def test_same_seed_same_trajectory_and_other_seed_other_gusts() -> None:
    p = PhysicsParams(gust_max_m_s=0.5)
    cmd = Command(thrust_n=p.weight_n)
    a = _fly(_airborne(), cmd, p, 3.0, seed=1)
    b = _fly(_airborne(), cmd, p, 3.0, seed=1)
    c = _fly(_airborne(), cmd, p, 3.0, seed=2)
    assert a == b
    assert a.pos_ned_m != c.pos_ned_m


@settings(max_examples=30, deadline=None)
@given(
    w_max=st.floats(0.01, 5.0),
    tc=st.floats(0.05, 20.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_gusts_stay_strictly_inside_the_bound(w_max: float, tc: float, seed: int) -> None:
    p = PhysicsParams(gust_max_m_s=w_max, gust_tc_s=tc)
    rng = np.random.default_rng(seed)
    ou = g = (0.0, 0.0, 0.0)
    peak = 0.0
    for _ in range(2000):
        n = rng.standard_normal(3).tolist()
        ou, g = physics.gust_step(ou, g, p, 0.005, (n[0], n[1], n[2]))
        peak = max(peak, math.sqrt(sum(x * x for x in g)))
    assert peak < w_max


def test_gust_is_continuous_its_step_change_is_small() -> None:
    p = PhysicsParams(gust_max_m_s=1.0, gust_tc_s=2.0)
    rng = np.random.default_rng(3)
    ou = g = (0.0, 0.0, 0.0)
    worst = 0.0
    for _ in range(4000):
        n = rng.standard_normal(3).tolist()
        ou, g2 = physics.gust_step(ou, g, p, 0.005, (n[0], n[1], n[2]))
        worst = max(worst, max(abs(a - b) for a, b in zip(g, g2, strict=True)))
        g = g2
    assert worst < 0.05  # m/s per 5 ms step


@pytest.mark.parametrize("thr", [0.0, 0.1, 0.365, 0.7, 1.0])
def test_linearised_throttle_gives_proportional_thrust_through_sitls_rotor_curve(
    thr: float,
) -> None:
    # the autopilot's thrust linearisation (MOT_THST_EXPO, MOT_SPIN_MIN/MAX at their defaults)
    # inverts the rotors' (1-e)c + e c² curve: thrust = throttle · F_max
    p = CALM
    act = thrust_to_actuator(thr, 0.15, 0.95, 0.65)
    assert 0.15 <= act <= 0.95
    assert physics.rotor_thrust(act, p) == pytest.approx(thr * p.thrust_max_n, abs=1e-9)
    assert physics.rotor_thrust(0.10, p) == 0.0  # MOT_SPIN_ARM: spinning, no lift


def test_lean_angles_accelerate_horizontally_and_are_limited_to_the_lean_angle() -> None:
    p = CALM
    roll, pitch = lean_angles((1.0, 0.0), 0.0, 9.81, math.radians(30))
    assert roll == 0.0 and pitch == pytest.approx(-math.atan(1.0 / 9.81))
    hover = p.weight_n / math.cos(pitch)
    s = physics.step(
        _airborne(50.0, hover), Command(hover, roll, pitch, 0.0), p, 1e-4, np.random.default_rng(0)
    )
    assert s.accel_ned_m_s2[0] > 0.0  # nose down → north
    roll, pitch = lean_angles((0.0, 50.0), 0.0, 9.81, math.radians(30))
    assert abs(roll) == pytest.approx(math.radians(30), abs=1e-6) and roll > 0


def test_sensor_bias_and_noise_appear_only_in_the_measurement() -> None:
    s = _airborne(3.0)
    sp = physics.SensorParams(pos_noise_m=0.01, vel_noise_m_s=0.0, bias_up_m=0.5)
    rng = np.random.default_rng(0)
    zs = [physics.measure(s, sp, rng)[0][2] for _ in range(2000)]
    assert np.mean(zs) == pytest.approx(-3.5, abs=0.002)
    assert np.std(zs) == pytest.approx(0.01, rel=0.1)
    assert s.pos_ned_m[2] == -3.0
