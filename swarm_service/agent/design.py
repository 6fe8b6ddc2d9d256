"""The agent's models and designs, built from the config (pure; numpy/scipy only): the
regulation problem, the filter, the payload-change monitor, ``K_0`` and the learner."""

from __future__ import annotations

import numpy as np

from swarm_service.agent.learning import Learner
from swarm_service.config import SwarmConfig
from swarm_service.control.estimator import VerticalKalman
from swarm_service.control.hdp import (
    HdpPaperLearner,
    LstdQLearner,
    QPIConfig,
    lyapunov_value,
)
from swarm_service.control.linalg import Array
from swarm_service.control.models import Problem, altitude, altitude_lagged, zoh
from swarm_service.control.plant_change import PlantChangeConfig, PlantChangeMonitor
from swarm_service.control.qr_solver import QRBatchLearner
from swarm_service.control.riccati import dare

INITIAL_LAG_S = 0.3
"""The lag the nominal model starts from until the vehicle's own is identified [s]:
ArduCopter's large-swing lag (~0.3 s; ~0.1 s for small signals, measured on real SITL)."""
K0_DESIGN_LAG_S = 0.5
"""``K0`` is the LQR gain (Q/10, R·100) of a vehicle this slow: the slowest lag the agent is
made for.  With the filter on :data:`INITIAL_LAG_S` or on the vehicle's own lag, it is
stabilising for every lag from 0.05 to 0.5 s, for small and large errors, under the
autopilot's jerk and acceleration limits (tests/unit/test_agent_envelope.py)."""
MAX_ERROR_M = 0.5
"""The largest altitude error the linear law acts on; beyond it a reference governor
(``FollowerController``) keeps the regulator in its linear range."""


def nominal_lag_s(cfg: SwarmConfig) -> float:
    """The lag the agent starts on: the configured override, else :data:`INITIAL_LAG_S`."""
    tau = cfg.estimator.actuator_lag_s
    return INITIAL_LAG_S if tau is None else tau


def build_problem(cfg: SwarmConfig, tau_s: float | None = None) -> Problem:
    """The follower's regulation problem from the config (``altitude`` conventions; with the
    actuator-lag state of lag ``tau_s`` — default :func:`nominal_lag_s` — when > 0)."""
    tau = nominal_lag_s(cfg) if tau_s is None else tau_s
    q = cfg.Q_diag
    if tau > 0:
        pr = altitude_lagged(tau, Ts=cfg.timing.period_s)
        return pr.with_(Q=np.diag([q[0], q[1], cfg.Q_accel, q[2], q[3]]), R=np.diag(cfg.R_diag))
    pr = altitude(Ts=cfg.timing.period_s)
    return pr.with_(Q=np.diag(q), R=np.diag(cfg.R_diag))


def build_estimator(cfg: SwarmConfig, pr: Problem) -> VerticalKalman | None:
    if pr.A.shape[0] == 2:
        return None
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    es = cfg.estimator
    return VerticalKalman(Ad, Bd, es.sensor_noise_p_m, es.sensor_noise_v_mps,
                          q_v=es.process_noise_v, q_d=es.disturbance_noise, Ts=pr.Ts)


def model_with_input_gain(pr: Problem, beta: float) -> Problem:
    """The regulation problem for a vehicle whose climb rate answers the commanded
    acceleration ``β`` times as much as nominal (``dV_z/dt = β a_z``)."""
    A = pr.A.copy()
    A[0, 2] = beta
    return pr.with_(A=A)


def build_plant_monitor(cfg: SwarmConfig, pr: Problem,
                        est: VerticalKalman | None) -> PlantChangeMonitor | None:
    lc = cfg.learner
    if est is None or not est.has_disturbance or lc.kind != "rls" or lc.plant_change_mps2 <= 0:
        return None
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    return PlantChangeMonitor(pr.Ts, float(Ad[0, 2]), float(Bd[0, 0]), PlantChangeConfig(
        threshold_mps2=lc.plant_change_mps2, settle_min_s=lc.plant_change_settle_s,
        settle_max_s=2.0 * lc.plant_change_settle_s))


def initial_gain(pr: Problem, cfg: SwarmConfig | None = None) -> Array:
    """``K_0``: stabilising and deliberately conservative.  With ``cfg`` and a lag state: the
    LQR gain (Q/10, R·100) of the vehicle with lag :data:`K0_DESIGN_LAG_S`; otherwise the
    LQR gain (Q/10, R·10) of ``pr`` itself."""
    if cfg is not None and pr.A.shape[0] == 3:
        slow = build_problem(cfg, K0_DESIGN_LAG_S)
        return dare(*slow.discrete, slow.Qd * 0.1, slow.Rd * 100.0, method="doubling").K
    Ad, Bd = pr.discrete
    return dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10.0, method="doubling").K


def make_learner(cfg: SwarmConfig, pr: Problem, K0: Array) -> Learner | None:
    lc = cfg.learner
    Ad, Bd = pr.discrete
    if lc.kind == "rls":
        return LstdQLearner(pr.Qd, pr.Rd, K0, QPIConfig(
            mu=lc.mu, warmup=lc.warmup_samples, min_samples_per_policy=lc.min_samples_per_policy,
            linear_features=lc.linear_features, n_exo=1 if lc.exogenous else 0))
    if lc.kind == "rls-paper":
        P0 = lyapunov_value(Ad, Bd, pr.Qd, pr.Rd, K0)
        return HdpPaperLearner(Ad, Bd, pr.Qd, pr.Rd, K0, P0, mu=lc.mu)
    if lc.kind == "qr-solver":
        return QRBatchLearner(pr.Qd, pr.Rd, K0, max(32, round(lc.qr_batch_s / pr.Ts)))
    return None
