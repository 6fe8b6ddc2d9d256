"""The agent's flight, built once airborne: its controller (resumed from the gain store when
a usable record is there), its vehicle model, its failsafe and its learner worker."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from swarm_service.agent.controller import (
    Exploration,
    FollowerController,
    LeaderController,
    VerticalState,
)
from swarm_service.agent.design import (
    MAX_ERROR_M,
    build_estimator,
    build_plant_monitor,
    initial_gain,
    make_learner,
    start_gain,
)
from swarm_service.agent.envelope import VerticalEnvelope
from swarm_service.agent.failsafe import Failsafe, FailsafeConfig
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import Learner, LearnerWorker
from swarm_service.agent.plausibility import NeighbourFilter, PlausibilityLimits
from swarm_service.agent.ports import Clock
from swarm_service.agent.tick import Tick
from swarm_service.agent.vehicle_model import Sink, VehicleModel, usable_stored_model
from swarm_service.config import AgentConfig, SwarmConfig
from swarm_service.control.hdp import LstdQLearner
from swarm_service.control.linalg import Array

Say = Callable[[str], None]
Write = Callable[..., None]


def make_failsafe(cfg: SwarmConfig) -> Failsafe:
    fs = cfg.failsafe
    return Failsafe(FailsafeConfig(
        link_lost_s=cfg.timing.link_lost_s, leader_lost_s=fs.leader_lost_s,
        leader_land_s=fs.leader_land_s, clear_s=fs.clear_s, max_jump_m=fs.max_jump_m,
        max_speed_mps=fs.max_speed_mps))


def make_neighbour_filter(cfg: SwarmConfig, q: int) -> NeighbourFilter:
    """Plausibility of every neighbour's state (leader's, followers' relayed estimates)."""
    lim, fs = cfg.limits, cfg.failsafe
    return NeighbourFilter(cfg.leader.id, q, PlausibilityLimits(
        lim.min_altitude_m, lim.max_altitude_m, fs.max_speed_mps, fs.max_jump_m,
        envelope_margin_m=fs.plausible_margin_m, quarantine_after=fs.quarantine_after,
        quarantine_window_s=fs.quarantine_window_s, quarantine_s=fs.quarantine_s))


class FlightBuilder:
    """Builds one agent's :class:`Tick` (and its learner worker) from the config."""

    def __init__(self, cfg: SwarmConfig, me: AgentConfig, store: GainStore, clock: Clock,
                 say: Say, write: Write,
                 worker_class: type[LearnerWorker] = LearnerWorker) -> None:
        """``worker_class``: :class:`LearnerWorker` (a thread) or, on a simulated clock,
        :class:`~swarm_service.agent.learning.InlineLearnerWorker`."""
        self.cfg, self.me, self.store, self.clock = cfg, me, store, clock
        self.worker_class = worker_class
        self.say, self.write = say, write
        self.model = VehicleModel(cfg, me.id)
        self.resumed_from: str | None = None

    def build(self, meas: VerticalState, envelope: VerticalEnvelope,
              hold: tuple[float, float], *, log_hz: float = 10.0,
              telemetry_hz: float = 5.0) -> tuple[Tick, LearnerWorker | None]:
        cfg, me, lim = self.cfg, self.me, self.cfg.limits
        t_start = self.clock()

        def tick_of(follower: FollowerController | None = None,
                    leader: LeaderController | None = None) -> Tick:
            return Tick(cfg, me, self.model, make_failsafe(cfg),
                        make_neighbour_filter(cfg, self.model.pr.q), envelope, hold, t_start,
                        follower, leader, log_hz=log_hz, telemetry_hz=telemetry_hz)

        if me.role == "leader":
            lp = cfg.leader_profile
            return tick_of(leader=LeaderController(
                lp.low_m, lp.high_m, lp.period_s, lp.kp_per_s2, lp.kv_per_s, lim.accel_up_mps2,
                lim.accel_down_mps2, envelope=envelope)), None
        model = self.model
        # both designed on the slowest lag, not on model.pr's: K0 is the large-signal gain of
        # the scheduling, the start gain the one the learner starts from (design.start_gain)
        self._k0 = initial_gain(model.pr, cfg)
        K0 = start_gain(model.pr, cfg) if cfg.learner.kind != "fixed" else model.K_star
        learner = make_learner(cfg, model.pr, K0)
        K0 = self._resume(learner, K0)
        follower = self._follower(learner, K0, envelope)
        follower.initialise(meas)
        beta, dist = model.plant
        est = follower.estimator
        if est is not None and (beta, dist) != (1.0, 0.0):
            est.set_model(beta, dist)  # after initialise: the filter state exists to take d
            model.rebase(beta, Sink())  # no worker yet: it starts on the re-based model
            self.say(f"{me.id}: resumed the identified vehicle: input gain {beta:.3f}, "
                     f"disturbance {dist:+.2f} m/s²")
        worker = self._worker(learner) if learner is not None else None
        return tick_of(follower=follower), worker

    def _resume(self, learner: Learner | None, K0: Array) -> Array:
        """The stored gain (and critic, and vehicle model) when usable, else ``K0``."""
        me, pr = self.me, self.model.pr
        stored = self.store.load()
        if stored is None:
            return K0
        for bad in self.store.rejected_files:
            self.say(f"{me.id}: gain store: ignored {bad}")
        try:
            K = np.array(stored.payload["K"], dtype=np.float64).reshape(1, pr.n)
            if not np.all(np.isfinite(K)):
                raise ValueError("non-finite")
            if learner is not None:
                learner.K = K
            if isinstance(learner, LstdQLearner) and stored.payload.get("learner", {}).get(
                    "kind") == learner.kind:
                try:
                    learner.restore(stored.payload["learner"])
                except (KeyError, ValueError, TypeError) as e:
                    # an older or different critic: the gain is what matters; the
                    # critic starts afresh around it
                    self.say(f"{me.id}: stored critic not reused ({e}); keeping K")
                    learner.K = K
            plant, lag = usable_stored_model(stored.payload.get("estimator"))
            if plant is not None:
                self.model.plant = plant
            if self.cfg.estimator.actuator_lag_s is None and lag is not None:
                self.model.set_lag(lag, "stored", None, Sink())
            self.resumed_from = f"{stored.source} generation {stored.generation}"
            self.say(f"{me.id}: resumed stored gain ({self.resumed_from}): "
                     f"K = {np.round(K, 4).tolist()}")
            self.write("resume", source=stored.source, generation=stored.generation,
                       K=K.ravel().tolist())
            return K
        except (KeyError, ValueError, TypeError) as e:
            self.say(f"{me.id}: gain store record unusable ({e}); starting from K0")
            return K0

    def _follower(self, learner: Learner | None, K0: Array,
                  envelope: VerticalEnvelope) -> FollowerController:
        cfg, me, lim, model = self.cfg, self.me, self.cfg.limits, self.model
        pr = model.pr
        seed = sum(me.id.encode()) + 7919 * me.sysid
        expl = Exploration(cfg.learner.exploration_u if learner is not None else 0.0, seed,
                           0.25 * math.pi / pr.Ts)
        if math.isfinite(envelope.jerk_mps3):
            # the exploration alone uses at most half the jerk the autopilot allows: the
            # shaper then rarely acts on it, and the samples stay usable
            expl.scaled_to_rate(0.5 * envelope.jerk_mps3 / pr.b)
        est = build_estimator(cfg, pr)
        follower = FollowerController(pr, me.offset_m, K0, lim.accel_up_mps2,
                                      lim.accel_down_mps2, expl, est,
                                      exogenous=isinstance(learner, LstdQLearner)
                                      and learner.n_exo > 0, envelope=envelope,
                                      max_error_m=MAX_ERROR_M)
        follower.K_safe = self._k0  # the large-signal gain (scheduling)
        if learner is not None and model.lag_source == "initial" and pr.A.shape[0] == 3:
            from swarm_service.control.lag_id import LagIdentifier

            model.lag_id = LagIdentifier(pr.Ts)
        if learner is not None:
            model.monitor = build_plant_monitor(cfg, pr, est)
            if model.monitor is not None:
                model.monitor.restart(0.0)  # the filter converges first
        return follower

    def _worker(self, learner: Learner) -> LearnerWorker:
        cfg, model = self.cfg, self.model
        lc = cfg.learner
        Ad, Bd = model.guard_model

        def persist(lr: Learner) -> None:
            payload: dict[str, Any] = {"K": np.asarray(lr.K).ravel().tolist(),
                                       "kind": lr.kind}
            if isinstance(lr, LstdQLearner):
                payload["learner"] = lr.state()
            b, d = model.plant  # one tuple, swapped whole by the tick
            payload["estimator"] = {"input_gain": b, "disturbance_mps2": d,
                                    "actuator_lag_s": model.lag_s}
            self.store.save(payload)

        worker = self.worker_class(
            learner, Ad, Bd, model.guard_limits(), lc.deadline_s or 0.5 * cfg.timing.period_s,
            self.clock, lc.max_consecutive_rejections, lc.inject_delay_ms / 1e3,
            on_accepted=persist, reference_P=model.P_star, p_trust_region=lc.p_trust_region,
            relearn_after_s=lc.relearn_after_s or None, max_relearns=lc.max_relearns,
            p_diverged_after=lc.p_diverged_after,
            restart_after_rejections=lc.restart_after_rejections)
        model.learning = True
        model.learner_nz = getattr(learner, "nz", -1)
        return worker
