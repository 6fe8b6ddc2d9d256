"""The agent's designs, built from the config (pure; numpy/scipy only): the filter, the
payload-change monitor, ``K_0`` and the learner.  The regulation problem itself lives in
:mod:`swarm_service.agent.problem` (what ``swarm report`` reads too), the learner kinds in
:mod:`swarm_service.agent.learners`; both are re-exported here for the agent's use."""

from __future__ import annotations

from swarm_service.agent import learners
from swarm_service.agent.learning import Learner
from swarm_service.agent.problem import (
    INITIAL_LAG_S,
    build_problem,
    model_with_input_gain,
    nominal_lag_s,
)
from swarm_service.config import SwarmConfig
from swarm_service.control.estimator import VerticalKalman
from swarm_service.control.linalg import Array
from swarm_service.control.models import Problem, zoh
from swarm_service.control.plant_change import PlantChangeConfig, PlantChangeMonitor
from swarm_service.control.riccati import dare

__all__ = [
    "INITIAL_LAG_S", "K0_DESIGN_LAG_S", "MAX_ERROR_M", "build_estimator", "build_plant_monitor",
    "build_problem", "initial_gain", "make_learner", "model_with_input_gain", "nominal_lag_s",
    "start_gain",
]

K0_DESIGN_LAG_S = 0.5
"""``K0`` is the LQR gain (Q/10, R·100) of a vehicle this slow: the slowest lag the agent is
made for.  With the filter on :data:`INITIAL_LAG_S` or on the vehicle's own lag, it is
stabilising for every lag from 0.05 to 0.5 s, for small and large errors, under the
autopilot's jerk and acceleration limits (tests/unit/test_agent_envelope.py)."""
START_GAIN_R_FACTOR = 60.0
"""The start gain is the LQR gain (Q, R·60) of the :data:`K0_DESIGN_LAG_S` vehicle."""
MAX_ERROR_M = 0.5
"""The largest altitude error the linear law acts on; beyond it a reference governor
(``FollowerController``) keeps the regulator in its linear range."""


def build_estimator(cfg: SwarmConfig, pr: Problem) -> VerticalKalman | None:
    if pr.A.shape[0] == 2:
        return None
    Ad, Bd = zoh(pr.A, pr.B, pr.Ts)
    es = cfg.estimator
    return VerticalKalman(Ad, Bd, es.sensor_noise_p_m, es.sensor_noise_v_mps,
                          q_v=es.process_noise_v, q_d=es.disturbance_noise, Ts=pr.Ts)


def build_plant_monitor(cfg: SwarmConfig, pr: Problem,
                        est: VerticalKalman | None) -> PlantChangeMonitor | None:
    lc = cfg.learner
    if (est is None or not est.has_disturbance or not learners.LEARNERS[lc.kind].watches_plant
            or lc.plant_change_mps2 <= 0):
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


def start_gain(pr: Problem, cfg: SwarmConfig) -> Array:
    """The gain a learning follower starts on (and its learner first evaluates): the LQR gain
    (Q, R·:data:`START_GAIN_R_FACTOR`) of the :data:`K0_DESIGN_LAG_S` vehicle (of ``pr``
    itself when it has no lag state).  ``K0`` stays the large-signal gain of the scheduling.

    Why not start on ``K0``: its closed loop is slow (formation error ~2.4 cm RMS on the
    A→B→A profile, against ~0.7 cm), and the critic's Bellman noise grows with the error
    (``2 χᵀ H n``) while what it learns about the input comes from the exploration alone, so
    from ``K0`` the critic often never became positive definite.  Seeded flights on the
    mock's plant (the agents' ticks in ``sitl_mock.swarmsim``, 12 seeds, the exploration
    varied per seed) learned (>= 1 accepted update) in 17/24 follower flights from ``K0``
    (formation RMS 0.8-2.4 cm) and in 22/24 from this gain (0.5-0.9 cm); R·30 learned in
    24/24 but chattered at the jerk limit on a 50 ms vehicle.  Like ``K0`` it is designed on
    the slowest lag, and with ``K0`` scheduled for the large signals it is stabilising for
    every lag from 0.05 to 0.5 s (tests/unit/test_agent_envelope.py)."""
    if pr.A.shape[0] != 3:
        Ad, Bd = pr.discrete
        return dare(Ad, Bd, pr.Qd, pr.Rd * START_GAIN_R_FACTOR, method="doubling").K
    slow = build_problem(cfg, K0_DESIGN_LAG_S)
    return dare(*slow.discrete, slow.Qd, slow.Rd * START_GAIN_R_FACTOR, method="doubling").K


def make_learner(cfg: SwarmConfig, pr: Problem, K0: Array) -> Learner | None:
    """The learner of the configured kind (the registry :data:`~swarm_service.agent.learners.
    LEARNERS`); None: fly ``K_0`` only."""
    return learners.make_learner(cfg.learner, pr, K0)
