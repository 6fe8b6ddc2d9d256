"""The follower's regulation problem from the config: the model every part of the agent
(filter, guard, ``K0``, the Riccati reference) and ``swarm report`` are built on."""

from __future__ import annotations

import numpy as np

from swarm_service.config import SwarmConfig
from swarm_service.control.models import Problem, altitude, altitude_lagged

INITIAL_LAG_S = 0.3
"""The lag the nominal model starts from until the vehicle's own is identified [s]:
ArduCopter's large-swing lag (~0.3 s; ~0.1 s for small signals, measured on real SITL)."""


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


def model_with_input_gain(pr: Problem, beta: float) -> Problem:
    """The regulation problem for a vehicle whose climb rate answers the commanded
    acceleration ``β`` times as much as nominal (``dV_z/dt = β a_z``)."""
    A = pr.A.copy()
    A[0, 2] = beta
    return pr.with_(A=A)
