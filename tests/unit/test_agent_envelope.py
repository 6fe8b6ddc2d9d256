"""The vertical envelope, the autopilot's limits, the lag identification and K0's robustness.

Plants here are simulated in closed form (exact ZOH steps), on a fake clock: no I/O.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarm_service import config
from swarm_service.agent.controller import Exploration, FollowerController, VerticalState
from swarm_service.agent.design import MAX_ERROR_M, build_estimator, initial_gain, start_gain
from swarm_service.agent.envelope import CommandShaper, VerticalEnvelope
from swarm_service.agent.problem import INITIAL_LAG_S, build_problem
from swarm_service.control.lag_id import LagIdentifier
from swarm_service.control.models import zoh
from swarm_service.mavlink.limits import CONSERVATIVE
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED
from swarm_service.mavlink.profiles.arducopter import arducopter_limits
from swarm_service.mavlink.profiles.px4 import px4_limits

TRACES = Path(__file__).resolve().parents[1] / "data" / "sitl-traces"
Ts = 0.05


def envelope(**kw: float) -> VerticalEnvelope:
    base = dict(accel_up_mps2=4.0, accel_down_mps2=4.0, min_altitude_m=0.5,
                max_altitude_m=30.0, climb_max_mps=2.0, descent_max_mps=1.5, jerk_mps3=5.0,
                margin_m=0.5)
    base.update(kw)
    return VerticalEnvelope(**base)  # type: ignore[arg-type]


def fly_double_integrator(shaper: CommandShaper, request, h0: float, v0: float = 0.0,
                          n: int = 4000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A vehicle that flies exactly the acceleration sent (the harshest case: no lag)."""
    h, v = h0, v0
    hs, vs, As = [], [], []
    prev = None
    for k in range(n):
        a, _ = shaper(request(k), h, v, Ts)
        if prev is not None:
            assert abs(a.a_up_mps2 - prev) <= shaper.envelope.jerk_mps3 * Ts + 1e-9
        prev = a.a_up_mps2
        h += v * Ts + 0.5 * a.a_up_mps2 * Ts * Ts
        v += a.a_up_mps2 * Ts
        hs.append(h)
        vs.append(v)
        As.append(a.a_up_mps2)
    return np.array(hs), np.array(vs), np.array(As)


def test_a_full_climb_request_stops_below_the_ceiling_plus_margin() -> None:
    env = envelope(max_altitude_m=10.0)
    shaper = CommandShaper(env)
    h, v, a = fly_double_integrator(shaper, lambda k: 50.0, h0=5.0)
    assert h.max() <= 10.5 + 1e-6
    assert v.max() <= 2.0 + 0.15  # the jerk limit lets the rate loop overshoot a little
    assert a.max() <= 4.0 and a.min() >= -4.0
    assert shaper.episodes["ceiling"] >= 1 and shaper.counts["accel"] > 0


def test_a_full_descent_request_stops_above_the_floor_minus_margin() -> None:
    shaper = CommandShaper(envelope())
    h, v, _ = fly_double_integrator(shaper, lambda k: -50.0, h0=6.0)
    assert h.min() >= 0.0 - 1e-6
    assert v.min() >= -1.5 - 0.15
    assert shaper.episodes["floor"] >= 1


def test_random_adversarial_requests_never_leave_the_envelope() -> None:
    rng = np.random.default_rng(3)
    env = envelope(min_altitude_m=1.0, max_altitude_m=8.0)
    shaper = CommandShaper(env)
    req = rng.uniform(-30, 30, 20000)
    h, v, _ = fly_double_integrator(shaper, lambda k: float(req[k // 7]), h0=4.0, n=20000)
    assert h.max() <= 8.5 + 1e-6 and h.min() >= 0.5 - 1e-6
    assert v.max() <= env.climb_max_mps + 0.15 and v.min() >= -env.descent_max_mps - 0.15


def test_beyond_the_envelope_the_command_pushes_back_in() -> None:
    shaper = CommandShaper(envelope(max_altitude_m=10.0, jerk_mps3=math.inf))
    a, started = shaper(0.0, 12.0, 0.0, Ts)
    assert a.a_up_mps2 < 0 and "ceiling" in started
    a, started = shaper(0.0, -1.0, 0.0, Ts)
    assert a.a_up_mps2 > 0 and "floor" in started


def test_an_episode_is_reported_once_and_counted_every_tick() -> None:
    shaper = CommandShaper(envelope(jerk_mps3=math.inf))
    starts = [shaper(10.0, 5.0, 0.0, Ts)[1] for _ in range(5)]
    assert starts[0] == ("accel",) and all(s == () for s in starts[1:])
    assert shaper.counts["accel"] == 5 and shaper.episodes["accel"] == 1
    shaper(0.0, 5.0, 0.0, Ts)
    shaper(10.0, 5.0, 0.0, Ts)
    assert shaper.episodes["accel"] == 2


def test_an_envelope_with_the_floor_above_the_ceiling_is_refused() -> None:
    with pytest.raises(ValueError, match="min_altitude_m"):
        envelope(min_altitude_m=10.0, max_altitude_m=5.0)


def lagged_plant(tau: float, delay_steps: int = 0):
    """Exact ZOH steps of dV = ā, dP = V, dā = (a − ā)/τ, with a transport delay."""
    A = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0 / tau]])
    B = np.array([[0.0], [0.0], [1.0 / tau]])
    Ad, Bd = zoh(A, B, Ts)
    return Ad, Bd[:, 0], delay_steps


def follower(lag: float | None = None, **env_kw: float):
    """The agent's follower as ``_setup_controller`` builds it: K0, the filter on ``lag``
    (default: the initial lag), the envelope with ArduCopter's default jerk, the governor."""
    cfg = config.parse(config.tomllib.loads(MIN_CFG))
    pr = build_problem(cfg, lag)
    K0 = initial_gain(pr, cfg)
    est = build_estimator(cfg, pr)
    env = envelope(**env_kw)
    return pr, FollowerController(pr, 1.0, K0, 4.0, 4.0, Exploration(0.0, 1, 10.0), est,
                                  envelope=env, max_error_m=MAX_ERROR_M)


MIN_CFG = """
version = 1
[swarm]
name = "t"
[[agents]]
id = "leader"
role = "leader"
mavlink = "tcp:127.0.0.1:5760"
sysid = 1
[[agents]]
id = "f1"
role = "follower"
mavlink = "tcp:127.0.0.1:5770"
sysid = 2
offset_m = 1.0
neighbours = ["leader"]
"""


def closed_loop(fc: FollowerController, pr, tau: float, zeta: tuple[float, float],
                h0: float, n: int = 1200, delay_steps: int = 1, noise: float = 0.0):
    Ad, Bd, _ = lagged_plant(tau)
    rng = np.random.default_rng(0)
    s = np.array([0.0, h0, 0.0])
    queue = [0.0] * delay_steps
    fc.initialise(VerticalState(s[1], s[0]))
    hs = []
    for k in range(n):
        meas = VerticalState(s[1] + noise * rng.normal(), s[0] + noise * rng.normal())
        out = fc.step(meas, Ts, k * Ts, [(5.0, np.array(zeta))])
        queue.append(out.a_up_mps2)
        s = Ad @ s + Bd * queue.pop(0)
        hs.append(s[1])
    return np.array(hs)


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5])
@pytest.mark.parametrize("filter_lag", ["initial", "identified"])
@pytest.mark.parametrize("step_m", [0.01, 1.0, 5.0, 20.0])
def test_k0_is_stabilising_for_every_lag_from_50_to_500_ms(tau: float, filter_lag: str,
                                                            step_m: float) -> None:
    """K0 against vehicles whose lag is anything in 0.05-0.5 s (plus one sample of transport
    delay, as ArduCopter's ~60 ms), with the filter on the initial lag (before the
    identification) or on the vehicle's own (after it), under ArduCopter's default jerk
    (5 m/s³) and ±4 m/s²: a step of the formation point from 1 cm to 20 m settles to
    1 % of the step, with no limit cycle (the large steps are where a ±4 m/s² oscillation
    was flown on real SITL)."""
    assert build_problem(config.parse(config.tomllib.loads(MIN_CFG))).A[2, 2] == \
        pytest.approx(-1 / INITIAL_LAG_S)
    pr, fc = follower(None if filter_lag == "initial" else tau)
    h = closed_loop(fc, pr, tau, (3.0, 0.0), h0=4.0 + step_m, n=2400)
    assert abs(h[-1] - 4.0) < 0.01 * step_m
    tail = h[-400:]
    assert tail.max() - tail.min() < 0.01 * step_m  # settled, not oscillating
    assert h.min() > 0.0


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5])
@pytest.mark.parametrize("filter_lag", ["initial", "identified"])
@pytest.mark.parametrize("step_m", [0.01, 0.3, 1.0, 5.0, 20.0])
def test_the_start_gain_with_k0_scheduled_is_stabilising_for_every_lag_from_50_to_500_ms(
        tau: float, filter_lag: str, step_m: float) -> None:
    """The gain a learning follower starts on, flown as the agent flies it (K0 for the large
    signals), against the same vehicles as K0 above: every step settles to 1 % of itself,
    with no limit cycle, and the start gain flies again at the end."""
    cfg = config.parse(config.tomllib.loads(MIN_CFG))
    pr, fc = follower(None if filter_lag == "initial" else tau)
    fc.K_safe = fc.K.copy()  # follower() starts on K0
    fc.set_gain(start_gain(pr, cfg), bumpless=False)
    h = closed_loop(fc, pr, tau, (3.0, 0.0), h0=4.0 + step_m, n=2400)
    assert abs(h[-1] - 4.0) < 0.01 * max(step_m, 0.05)
    tail = h[-400:]
    assert tail.max() - tail.min() < 0.01 * max(step_m, 0.05)
    assert h.min() > 0.0
    assert not fc.large_signal


def test_a_forged_formation_point_above_the_ceiling_is_not_flown_to() -> None:
    pr, fc = follower(max_altitude_m=12.0)
    h = closed_loop(fc, pr, 0.15, (44.0, 0.0), h0=3.0, n=1200)
    assert h.max() <= 12.5
    assert abs(h[-1] - 12.0) < 0.05
    assert fc.formation_clamps > 0


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.2, 0.3, 0.5])
def test_the_lag_of_a_first_order_vehicle_is_identified(tau: float) -> None:
    Ad, Bd, _ = lagged_plant(tau)
    rng = np.random.default_rng(1)
    lid = LagIdentifier(Ts)
    s = np.zeros(3)
    expl = Exploration(0.1, 5, 6.0)
    for k in range(200):
        a = 8.23 * expl(k * Ts) - 2.0 * s[0] - 1.0 * s[1]
        lid.feed(a, s[0] + 0.01 * rng.normal())
        s = Ad @ s + Bd * a
    est = lid.estimate()
    assert est is not None
    assert est.tau_s == pytest.approx(tau, rel=0.26)
    assert est.input_gain == pytest.approx(1.0, abs=0.1)


def test_no_excitation_gives_no_estimate() -> None:
    lid = LagIdentifier(Ts)
    for _ in range(100):
        lid.feed(0.0, 0.0)
    assert lid.estimate() is None


def test_arducopter_limits_from_the_real_vehicles_parameters() -> None:
    """params.json was read from real ArduCopter SITL V4.7.0-dev: PSC_JERK_Z 5 is the jerk;
    with PSC_JERK_Z 50 the acceleration filter bounds it to 1 m/s² · 2π · 20 Hz / 5
    (the trace recorder measured ~25 m/s³)."""
    params = json.loads((TRACES / "params.json").read_text())
    lim = arducopter_limits(params["at_start"])
    assert lim.jerk_mps3 == pytest.approx(5.0)
    assert lim.setpoint_timeout_s == 3.0
    assert lim.climb_max_mps == pytest.approx(2.5) and lim.descent_max_mps == pytest.approx(1.5)
    assert lim.accel_up_mps2 == pytest.approx(9.80665 * (1 / 0.39 - 1), rel=1e-3)
    assert not lim.gcs_failsafe and lim.fence_alt_max_m is None
    raised = arducopter_limits(params["at_end_jerk50"])
    assert raised.jerk_mps3 == pytest.approx(2 * math.pi * 20 / 5, rel=1e-6)


def test_limits_that_cannot_be_read_fall_back_to_conservative_ones() -> None:
    asked: list[str] = []

    def nothing(name: str) -> None:
        asked.append(name)
        return None

    lim = ARDUCOPTER_GUIDED.read_limits(nothing)
    assert lim.source == "fallback" and lim.jerk_mps3 == CONSERVATIVE.jerk_mps3
    assert len(asked) == 2  # gives up after two unanswered names
    assert px4_limits({}).source == "fallback"


def test_the_gcs_sysid_is_read_by_its_47_name_then_its_old_one() -> None:
    values = {"PSC_JERK_Z": 5.0, "WPNAV_ACCEL_Z": 100.0, "FS_GCS_ENABLE": 1.0,
              "SYSID_MYGCS": 200.0, "FENCE_ENABLE": 1.0, "FENCE_TYPE": 7.0,
              "FENCE_ALT_MAX": 20.0}
    lim = ARDUCOPTER_GUIDED.read_limits(values.get)
    assert lim.gcs_sysid == 200 and lim.gcs_failsafe and lim.fence_alt_max_m == 20.0
    lim = ARDUCOPTER_GUIDED.read_limits({**values, "MAV_GCS_SYSID": 7.0}.get)
    assert lim.gcs_sysid == 7


@pytest.mark.parametrize("lag", [0.1, 0.15, 0.2, 0.3])
@pytest.mark.parametrize("step_m", [0.05, 0.5, 2.0, -2.0, 10.0])
def test_a_riccati_gain_under_the_jerk_limit_settles_with_k0_as_the_large_signal_gain(
        lag: float, step_m: float) -> None:
    """The nominal Riccati gain K* alone falls into a limit cycle under ArduCopter's 5 m/s³
    after a 0.5 m error (±2 m, measured here and on real SITL); scheduled with K0 for the
    large-signal regime it settles from every step, and flies K* again afterwards."""
    from swarm_service.control.riccati import dare

    pr, fc = follower(lag)
    K_star = dare(*pr.discrete, pr.Qd, pr.Rd, method="doubling").K
    alone = FollowerController(pr, 1.0, K_star, 4.0, 4.0, Exploration(0.0, 1, 10.0),
                               build_estimator(config.parse(config.tomllib.loads(MIN_CFG)), pr),
                               envelope=envelope(), max_error_m=MAX_ERROR_M)
    if (lag, step_m) in ((0.2, 0.5), (0.3, 2.0)):
        h = closed_loop(alone, pr, lag, (3.0, 0.0), h0=4.0 + step_m, n=2400)
        assert h[-400:].max() - h[-400:].min() > 0.5  # the limit cycle this guards against
    fc.set_gain(K_star, bumpless=False)
    fc.K_safe = initial_gain(pr, config.parse(config.tomllib.loads(MIN_CFG)))
    h = closed_loop(fc, pr, lag, (3.0, 0.0), h0=4.0 + step_m, n=2400)
    assert abs(h[-1] - 4.0) < 0.01 * max(abs(step_m), 0.5)
    assert h[-400:].max() - h[-400:].min() < 0.01
    assert not fc.large_signal  # back on the learned gain
