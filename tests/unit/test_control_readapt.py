"""What lets the learner follow a changed vehicle: the critic's exogenous input and cost
centre, its exact successor correlation, the filter's disturbance state and input gain, and
the payload-change monitor.  Exact-data versions; the flight is tests/system/test_faults.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_service.control.estimator import VerticalKalman
from swarm_service.control.hdp import LstdQLearner, QPIConfig
from swarm_service.control.linalg import quad_basis, rel_err
from swarm_service.control.models import altitude_lagged, zoh
from swarm_service.control.plant_change import (
    ChangeDetected,
    PlantChangeConfig,
    PlantChangeMonitor,
    PlantIdentified,
)
from swarm_service.control.riccati import dare


def _learner(n_exo: int = 1, **kw: object) -> tuple[LstdQLearner, object]:
    pr = altitude_lagged(0.05, q_accel=0.5)
    K0 = dare(*pr.discrete, pr.Qd * 0.1, pr.Rd * 10).K
    cfg = QPIConfig(**{"mu": 0.998, "warmup": 100, "min_samples_per_policy": 40,
                       "linear_features": True, "n_exo": n_exo, **kw})  # type: ignore[arg-type]
    return LstdQLearner(pr.Qd, pr.Rd, K0, cfg), pr


def test_the_successor_correlation_is_exact_for_any_gain_over_the_whole_history():
    """``C = D G(K)ᵀ`` equals ``Σ μ^age f f'(K)ᵀ`` computed sample by sample, for a gain the
    data were never collected under (the data are off-policy)."""
    lr, _pr = _learner(mu=0.99)
    rng = np.random.default_rng(3)
    n = lr.n
    feats, succ = [], []
    for _ in range(300):
        xi, u, xn = rng.normal(size=n), rng.normal(size=1), rng.normal(size=n)
        xn[-1] = xi[-1]  # the exogenous input holds over a step
        lr.observe(xi, u, xn)
        feats.append(lr._features(np.concatenate([xi, u]), 1.0))
        succ.append(xn)
    K_other = rng.normal(size=(1, lr.n_plant))
    lr.K = K_other
    direct = np.zeros((lr.nf, lr.nf))
    for f, xn in zip(feats, succ, strict=True):
        direct = 0.99 * direct + np.outer(f, lr._succ_features(xn))
    np.testing.assert_allclose(lr.C, direct, rtol=1e-10, atol=1e-10)
    # features in the exogenous input alone are average-cost terms: absent from f'
    exo_only = lr._successor_mask() == 0
    assert exo_only.sum() == 2  # v² and v (quadratic and linear)
    assert np.all(lr.C[:, exo_only] == 0.0)


def _drag_flight(lr: LstdQLearner, pr: object, drag: float, steps: int,
                 give_exo: bool) -> np.ndarray:
    """Noise-free regulated-error samples of a vehicle with drag on its *absolute* climb
    rate ``V = χ_V + v*`` (what sitl_mock and a real airframe have): ``v*`` is the formation
    point's climb rate, a slow sinusoid the nominal model says has no effect.  Returns the
    Riccati gain of the vehicle."""
    A = pr.A.copy()  # type: ignore[attr-defined]
    A[0, 0] = -drag
    Ts = pr.Ts  # type: ignore[attr-defined]
    Ad_drag = zoh(A, pr.B, Ts)[0]  # type: ignore[attr-defined]
    Ad_nom = zoh(pr.A, pr.B, Ts)[0]  # type: ignore[attr-defined]
    Ad, Bd = pr.with_(A=A).discrete  # type: ignore[attr-defined]
    w = np.geomspace(0.3, 15.7, 8)
    x = np.zeros(5)
    for k in range(steps):
        v = 0.1 * math.sin(2 * math.pi * k * Ts / 30.0)
        u = -lr.K @ x + 0.2 * float(np.mean(np.sin(w * k * Ts + np.arange(8))))
        xn = Ad @ x + Bd @ u
        # the regulated successor removes the formation point's motion with the *nominal*
        # model; the real one moved it with drag: (A_drag - A_nom) x* acts through v*
        xn[:3] += (Ad_drag - Ad_nom)[:, 0] * v
        xi_in, xn_in = (np.append(x, v), np.append(xn, v)) if give_exo else (x, xn)
        c = lr.observe(xi_in, u, xn_in)
        if c is not None and np.all(np.linalg.eigvalsh(c.P) > 0):
            lr.accept(c)
        x = xn
    return dare(Ad, Bd, pr.Qd, pr.Rd).K  # type: ignore[attr-defined]


def test_the_formation_points_climb_rate_as_an_exogenous_state_removes_the_drag_bias():
    with_exo, pr = _learner(n_exo=1)
    K_true = _drag_flight(with_exo, pr, drag=0.357, steps=4000, give_exo=True)
    without, _ = _learner(n_exo=0)
    _drag_flight(without, pr, drag=0.357, steps=4000, give_exo=False)
    e_with, e_without = rel_err(with_exo.K, K_true), rel_err(without.K, K_true)
    assert e_with < 0.01, e_with
    assert e_without > 3 * e_with


def test_the_cost_centre_leaves_the_greedy_gain_unchanged_on_exact_data():
    """Only the noise sees the centre (it enters the cost to first order around a far
    operating point); on exact data every centre gives the same candidate."""
    pr = altitude_lagged(0.05, q_accel=0.5)
    Ad, Bd = pr.discrete
    K0 = dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10).K
    centre = np.concatenate([[0.01, -0.01, -2.9, 0.9, 0.0], [0.0], [-0.36]])
    out = []
    for m in (None, centre):
        lr = LstdQLearner(pr.Qd, pr.Rd, K0, QPIConfig(warmup=10**9, linear_features=True,
                                                       n_exo=1))
        if m is not None:
            lr.reset(m)
            assert lr.centre[5] == 0.0 and lr.centre[2] == pytest.approx(-2.9)
        x = np.array([0.0, 0.0, -2.9, 0.9, 0.0])
        c_aff = (np.eye(5) - Ad) @ x - Bd[:, 0] * (-0.36)  # an equilibrium away from 0
        rng = np.random.default_rng(5)  # the same data for both centres
        for k in range(800):
            u = -K0 @ x + 0.2 * rng.normal(size=1)  # rich excitation: exact, not noisy, data
            xn = Ad @ x + Bd @ u + c_aff
            v = 0.05 * math.sin(0.013 * k) + 0.01 * rng.normal()
            lr.observe(np.append(x, v), u, np.append(xn, v))
            x = xn
        sol = lr.solve()
        assert sol is not None
        H = _H(sol, lr)
        out.append(np.linalg.solve(H[6:, 6:], H[6:, :5]))  # the greedy gain on the plant
    np.testing.assert_allclose(out[0], out[1], rtol=1e-6)
    with pytest.raises(ValueError, match="cost centre"):
        lr.reset(np.full(3, 1.0))


def _H(sol: np.ndarray, lr: LstdQLearner) -> np.ndarray:
    from swarm_service.control.linalg import P_of_theta

    return P_of_theta(sol[: lr.nq], lr.nz)


def test_the_critic_state_round_trips_with_its_centre_and_refuses_another_shape():
    lr, _pr = _learner()
    rng = np.random.default_rng(1)
    for _ in range(150):
        xi = rng.normal(size=lr.n)
        lr.observe(xi, rng.normal(size=1), np.append(rng.normal(size=lr.n_plant), xi[-1]))
    lr.reset(np.arange(lr.nz, dtype=float))
    for _ in range(150):
        xi = rng.normal(size=lr.n)
        lr.observe(xi, rng.normal(size=1), np.append(rng.normal(size=lr.n_plant), xi[-1]))
    again, _ = _learner()
    again.restore(lr.state())
    np.testing.assert_array_equal(again.centre, lr.centre)
    np.testing.assert_allclose(again.solve(), lr.solve(), rtol=1e-9)
    plain, _ = _learner(n_exo=0)
    with pytest.raises(ValueError):
        plain.restore(lr.state())
    old = lr.state()
    del old["D"]  # a critic stored by an older version (it kept "C")
    with pytest.raises(KeyError):
        again.restore(old)


# -- the filter ---------------------------------------------------------------------------


def _fly_filter(kf: VerticalKalman, beta: float, d: float, steps: int = 2000,
                seed: int = 0) -> tuple[float, float]:
    """Mean climb-rate and altitude error of the filter on a vehicle that answers β times
    the commanded acceleration plus ``d`` (sensor noise as sitl_mock's)."""
    pr = altitude_lagged(0.05)
    A = pr.A.copy()
    A[0, 2] = beta
    Ad, Bd = zoh(A, pr.B, pr.Ts)
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 2.0, 0.0])
    kf.reset(0.0, 2.0)
    errs = []
    u = 0.0
    for k in range(steps):
        # a regulator keeps the vehicle near 2 m (so the disturbance is held, as in flight)
        xhat = kf.step(x[0] + 0.01 * rng.normal(), x[1] + 0.005 * rng.normal(), u)
        u = float(-(1.5 * xhat[0] + 1.0 * (xhat[1] - 2.0)) / pr.b - d / (beta * pr.b)
                  + 0.03 * math.sin(0.9 * k))
        x = Ad @ x + Bd[:, 0] * u + np.array([d * pr.Ts, 0.5 * d * pr.Ts**2, 0.0])
        if k > steps // 2:
            errs.append(xhat[:2] - x[:2])
    e = np.mean(errs, axis=0)
    return float(e[0]), float(e[1])


def test_the_disturbance_state_removes_the_bias_a_payload_change_puts_on_the_estimate():
    pr = altitude_lagged(0.05)
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    plain = _fly_filter(VerticalKalman(Ad, Bd, 0.005, 0.01, q_d=0.0), 1.0, 3.0)
    with_d = VerticalKalman(Ad, Bd, 0.005, 0.01, q_d=1e-5, Ts=pr.Ts)
    ev, ep = _fly_filter(with_d, 1.0, 3.0)
    assert abs(plain[0]) > 0.02  # the 3-state filter's climb rate is biased
    assert abs(ev) < 0.002 and abs(ep) < 0.002
    assert with_d.disturbance == pytest.approx(3.0, abs=0.05)
    # with the vehicle's input gain set, the same holds for a vehicle 1.43x as responsive
    kf = VerticalKalman(Ad, Bd, 0.005, 0.01, q_d=1e-5, Ts=pr.Ts)
    kf.set_model(1.43)
    ev, ep = _fly_filter(kf, 1.43, 4.2)
    assert abs(ev) < 0.002 and abs(ep) < 0.002
    with pytest.raises(ValueError):
        kf.set_model(float("nan"))


# -- the monitor --------------------------------------------------------------------------


def _vehicle_ticks(monitor: PlantChangeMonitor, t0: float, t1: float, beta: float, d: float,
                   d_hat: object, seed: int = 0, Ts: float = 0.05) -> list[object]:
    """Ticks of a vehicle whose climb rate follows ``ΔV = β φ + Ts d`` (φ from the lag state
    and the command), with sensor noise; ``d_hat(t)`` is what the filter would estimate."""
    rng = np.random.default_rng(seed)
    events = []
    v, a = 0.0, 0.0
    for k in range(round((t1 - t0) / Ts)):
        t = t0 + k * Ts
        u = 0.05 * math.sin(0.9 * t) + 0.03 * math.sin(5.1 * t) - d / (beta * 8.23)
        ev = monitor.feed(t, d_hat(t), a, u, v + 0.01 * rng.normal(),  # type: ignore[operator]
                          np.array([0.0, 0.0, a, 0.0, 0.0, 0.0, u]))
        if ev is not None:
            events.append(ev)
        phi = (monitor.phi_a * a + monitor.phi_u * u) / Ts
        v += Ts * (beta * phi + d)
        a = a * math.exp(-Ts / 0.05) + (1 - math.exp(-Ts / 0.05)) * 8.23 * u
    return events


def _monitor() -> PlantChangeMonitor:
    pr = altitude_lagged(0.05)
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    return PlantChangeMonitor(pr.Ts, float(Ad[0, 2]), float(Bd[0, 0]), PlantChangeConfig())


def test_the_monitor_sees_a_payload_drop_within_a_tick_and_identifies_the_vehicle():
    mon = _monitor()
    mon.restart(0.0)
    rng = np.random.default_rng(2)
    noise = {round(k * 0.05, 2): 0.02 * rng.normal() for k in range(2000)}

    def d_hat(t: float) -> float:  # the filter's estimate: noise, then a step at 30 s
        step = 0.0 if t < 30.0 else 2.9 * (1 - math.exp(-(t - 30.0) / 0.5))
        return noise.get(round(t, 2), 0.0) + step

    before = _vehicle_ticks(mon, 0.0, 30.0, 1.0, 0.0, d_hat)
    assert before == []  # noise and commands alone: nothing
    after = _vehicle_ticks(mon, 30.0, 45.0, 1.43, 4.2, d_hat, seed=1)
    assert isinstance(after[0], ChangeDetected) and after[0].t_s - 30.0 < 0.2
    ident = after[1]
    assert isinstance(ident, PlantIdentified) and ident.fitted
    assert 5.0 <= ident.t_s - after[0].t_s <= 10.0
    assert ident.input_gain == pytest.approx(1.43, rel=0.05)
    assert ident.disturbance_mps2 == pytest.approx(4.2, rel=0.05)
    assert ident.centre.shape == (7,)
    assert len(after) == 2  # and then it watches again, quietly


def test_the_monitor_holds_off_after_a_restart_drops_gaps_and_ignores_nonsense():
    mon = _monitor()
    mon.restart(10.0)
    for k in range(80):  # a converging filter right after take-off: no change reported
        assert mon.feed(10.0 + 0.05 * k, 3.0 * (1 - math.exp(-k / 10)), 0.0, 0.0, 0.0,
                        None) is None
    assert mon.feed(20.0, float("nan"), 0.0, 0.0, 0.0, None) is None
    mon.gap()
    assert mon._prev is None
    off = PlantChangeMonitor(0.05, 0.04, 0.001, PlantChangeConfig(threshold_mps2=0.0))
    assert not off.enabled and off.feed(0.0, 100.0, 0.0, 0.0, 0.0, None) is None


def test_an_unexcited_vehicle_is_not_fitted_and_keeps_its_model():
    mon = _monitor()
    mon.restart(-10.0)
    events = []
    for k in range(400):
        t = k * 0.05
        ev = mon.feed(t, 0.0 if t < 5 else 2.0, 0.0, 0.0, 0.0, np.zeros(7))
        if ev is not None:
            events.append(ev)
    ident = events[-1]
    assert isinstance(ident, PlantIdentified) and not ident.fitted
    assert ident.input_gain == 1.0


def test_quad_basis_is_what_the_successor_map_assumes():
    x = np.array([1.0, 2.0, 3.0])
    assert quad_basis(x).tolist() == [1, 2, 3, 4, 6, 9]


# -- the agent ----------------------------------------------------------------------------


def _agent(tmp_path):  # type: ignore[no-untyped-def]
    from pathlib import Path

    from swarm_service import config
    from swarm_service.agent.runner import Agent, AgentOptions
    from swarm_service.ops.demo import demo_config

    p = Path(tmp_path) / "swarm.toml"
    p.write_text(demo_config(3, 21000, [31001, 31002, 31003], Path(tmp_path) / "state", "rls",
                             0.05))
    return Agent(config.load(p), AgentOptions("f1", log_path=Path(tmp_path) / "f1.jsonl"))


def test_a_restarted_agent_resumes_the_identified_vehicle_with_its_gain(tmp_path):
    from swarm_service.agent.controller import VerticalState
    from swarm_service.agent.runner import model_with_input_gain

    a = _agent(tmp_path)
    K = (a.builder.model.K_star * 0.9).ravel().tolist()
    a.store.save({"K": K, "kind": "rls",
                  "estimator": {"input_gain": 1.4, "disturbance_mps2": 4.0}})
    tick = a.prepare_flight(VerticalState(2.0, 0.0))
    est = tick.follower.estimator
    assert est.beta == pytest.approx(1.4) and est.disturbance == pytest.approx(4.0)
    pm = model_with_input_gain(tick.model.pr, 1.4)
    np.testing.assert_allclose(tick.model.K_star, dare(*pm.discrete, pm.Qd, pm.Rd).K, rtol=1e-8)
    np.testing.assert_allclose(a.worker.Ad, pm.discrete[0])  # the guard judges the new one
    np.testing.assert_allclose(tick.follower.K.ravel(), K)
    assert tick.follower.exogenous and a.worker.learner.n_exo == 1
    a.log.close()


def test_the_agent_freezes_on_a_change_and_restarts_learning_on_the_identified_vehicle(
        tmp_path):
    from swarm_service.agent.controller import VerticalState
    from swarm_service.agent.runlog import read_records
    from swarm_service.agent.vehicle_model import Sink

    a = _agent(tmp_path)
    tick = a.prepare_flight(VerticalState(2.0, 0.0))
    fc, w, model = tick.follower, a.worker, tick.model
    assert model.monitor is not None
    rng = np.random.default_rng(0)
    # a vehicle that answers 1.43x and is pushed up by 4.2 m/s² from t = 20 s
    pr = model.pr
    A = pr.A.copy()
    x = np.array([0.0, 2.0 + fc.offset_m, 0.0])
    zeta = np.array([2.0, 0.0])
    for k in range(int(40 / pr.Ts)):
        t = k * pr.Ts
        beta, d = (1.43, 4.2) if t >= 20.0 else (1.0, 0.0)
        A[0, 2] = beta
        Ad, Bd = zoh(A, pr.B, pr.Ts)
        meas = VerticalState(x[1] + 0.005 * rng.normal(), x[0] + 0.01 * rng.normal())
        out = fc.step(meas, pr.Ts, t, [(5.0, zeta)], True)
        sink = Sink()
        model.watch_plant(t, out, meas, True, fc, sink)
        for cmd in sink.learner:  # what the shell does with the tick's learner commands
            w.apply(cmd)
        for kind, fields in sink.log:
            a.log.write(kind, **fields)
        x = Ad @ x + Bd[:, 0] * out.u + np.array([d * pr.Ts, 0.5 * d * pr.Ts**2, 0.0])
    a.log.close()
    recs = read_records(tmp_path / "f1.jsonl")
    change = next(r for r in recs if r["type"] == "plant_change")
    ident = next(r for r in recs if r["type"] == "plant_identified")
    assert change["disturbance_mps2"] > 0.3
    assert ident["fitted"] and ident["input_gain"] == pytest.approx(1.43, rel=0.1)
    assert fc.estimator.beta == pytest.approx(ident["input_gain"])
    assert not w.counters.frozen  # restarted with a fresh critic
    assert model.plant[0] == pytest.approx(ident["input_gain"])
    assert len(ident["centre"]) == w.learner.nz
