"""``swarm agent``: one drone's controller process.

Composition only: the control laws (:mod:`.controller`), the learner worker
(:mod:`.learning`), the loop (:mod:`.loop`), the gain store, the MAVLink adapter
(:mod:`swarm_service.mavlink`) and the Zenoh adapter (:mod:`swarm_service.bus`).  This module
knows neither wire format.

Sequence: open the bus (liveliness token) → connect MAVLink, wait for the autopilot's
HEARTBEAT and check its SYSID → read AUTOPILOT_VERSION where offered → set message intervals
→ GUIDED, arm, take off to the start altitude (retrying politely while the autopilot is not
ready) → fly at a fixed rate → on SIGINT/SIGTERM or a ``land`` command: land, wait for
disarm, save, close everything.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from swarm_service.agent import learners
from swarm_service.agent.controller import (
    Exploration,
    FollowerController,
    LeaderController,
    VerticalState,
)
from swarm_service.agent.envelope import VerticalEnvelope
from swarm_service.agent.failsafe import Failsafe, FailsafeConfig, Mode, VehicleView
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import GainEvent, Learner, LearnerWorker
from swarm_service.agent.loop import FixedRateLoop, TickInfo
from swarm_service.agent.plausibility import NeighbourFilter, PlausibilityLimits
from swarm_service.agent.problem import (
    build_problem,
    model_with_input_gain,
    nominal_lag_s,
)
from swarm_service.agent.readiness import notify_ready
from swarm_service.agent.runlog import RunLog
from swarm_service.config import AgentConfig, SwarmConfig, neighbours_at, state_sources
from swarm_service.control.estimator import VerticalKalman
from swarm_service.control.guard import GuardLimits
from swarm_service.control.hdp import (
    LstdQLearner,
)
from swarm_service.control.lag_id import LagIdentifier
from swarm_service.control.linalg import Array
from swarm_service.control.models import Problem, zoh
from swarm_service.control.plant_change import (
    ChangeDetected,
    PlantChangeConfig,
    PlantChangeMonitor,
    PlantIdentified,
)
from swarm_service.control.riccati import dare
from swarm_service.errors import SwarmError
from swarm_service.mavlink.errors import SetpointError

Progress = Callable[[str], None]


K0_DESIGN_LAG_S = 0.5
"""``K0`` is the LQR gain (Q/10, R·100) of a vehicle this slow: the slowest lag the agent is
made for.  With the filter on :data:`INITIAL_LAG_S` or on the vehicle's own lag, it is
stabilising for every lag from 0.05 to 0.5 s, for small and large errors, under the
autopilot's jerk and acceleration limits (tests/unit/test_agent_envelope.py)."""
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


def make_learner(cfg: SwarmConfig, pr: Problem, K0: Array) -> Learner | None:
    return learners.make_learner(cfg.learner, pr, K0)


def signing_config(cfg: SwarmConfig, me: AgentConfig, state_dir: Path) -> Any:
    """The MAVLink signing set-up of agent ``me`` (a ``SigningConfig``), or None when no key
    file is configured.  Raises ``SigningError`` naming the file when the key is unusable
    (unreadable, wrong size, readable by group/others) or the timestamp file is corrupt."""
    from swarm_service.mavlink.signing import SigningConfig, TimestampStore, load_key

    path = me.signing_key_file or cfg.mavlink.signing_key_file
    if path is None:
        return None
    path = path.replace("{id}", me.id)  # like the [zenoh] paths: one file for the whole fleet
    store = TimestampStore(state_dir / "signing_timestamp")
    store.load()  # a corrupt file is an error at start, not in flight
    return SigningConfig(load_key(path), link_id=cfg.mavlink.signing_link_id,
                         timestamp_store=store,
                         require_signed_telemetry=cfg.mavlink.require_signed_telemetry)


@dataclass
class AgentOptions:
    """Per-process options (CLI flags over the config file)."""

    agent_id: str
    log_path: Path | None = None
    state_dir: Path | None = None
    quiet: bool = False
    telemetry_hz: float = 5.0
    log_hz: float = 10.0


@dataclass
class Health:
    healthy: bool = False
    link_lost_since: float | None = None
    last_heartbeat_sent: float = -math.inf
    landing: bool = False
    land_reason: str = ""
    events: deque[str] = field(default_factory=lambda: deque(maxlen=20))


class Agent:
    """One drone's controller; ``run()`` blocks until landed (or the link is gone)."""

    def __init__(self, cfg: SwarmConfig, opts: AgentOptions,
                 clock: Callable[[], float] = time.monotonic,
                 progress: Progress | None = None) -> None:
        self.cfg = cfg
        self.opts = opts
        self.me: AgentConfig = cfg.agent(opts.agent_id)
        self.clock = clock
        self.progress = progress or (lambda s: None)
        self.pr = build_problem(cfg)
        base = opts.state_dir or Path(cfg.state_dir)
        self.state_dir = base / self.me.id
        self.log = RunLog(opts.log_path or (self.state_dir / "agent.jsonl"), self.me.id,
                          warn=self.progress, clock=clock)  # a full disk degrades, never stops
        self.store = GainStore(self.state_dir, self.me.id)
        self.health = Health()
        self.loop = FixedRateLoop(cfg.timing.period_s, clock, time.sleep)
        self._stop_requested = threading.Event()
        nominal = dare(*self.pr.discrete, self.pr.Qd, self.pr.Rd, method="doubling")
        self.K_star, self.P_star = nominal.K, nominal.P
        self.guard_model = self.pr.discrete
        """The model candidates are judged against (re-based when the vehicle changes)."""
        self._plant_model: tuple[float, float] = (1.0, 0.0)
        """(input gain β, disturbance d) of the vehicle as identified; (1, 0) = nominal."""
        self.plant_monitor: PlantChangeMonitor | None = None
        self.follower: FollowerController | None = None
        self.leader: LeaderController | None = None
        self.worker: LearnerWorker | None = None
        self.last_update_t: float | None = None
        self.gain_events = {"accepted": 0, "rejected": 0}
        self.t_start = 0.0
        self.hold = (0.0, 0.0)
        self.last_formation_error: float | None = None
        """Altitude minus the formation point flown to (observer estimate + offset) [m]."""
        self.last_formation_error_raw: float | None = None
        """Altitude minus the leader's raw bus state + offset (unchecked) [m]."""
        self.setpoints_sent = 0
        self.setpoints_refused = 0
        self.resumed_from: str | None = None
        self._rate_hist: deque[tuple[float, int]] = deque(maxlen=11)
        fs = cfg.failsafe
        self.failsafe = Failsafe(FailsafeConfig(
            link_lost_s=cfg.timing.link_lost_s, leader_lost_s=fs.leader_lost_s,
            leader_land_s=fs.leader_land_s, clear_s=fs.clear_s, max_jump_m=fs.max_jump_m,
            max_speed_mps=fs.max_speed_mps))
        self._ever_alive: set[str] = set()
        self._gone: frozenset[str] = frozenset()
        self._was_flying = True
        self._reported_frozen = False
        self._frozen_reason = ""
        self._critic_restarts_seen = 0
        self._last_reopen_s = -math.inf
        self._heartbeat_asked_s = -math.inf
        self.link_recoveries = 0
        lim = cfg.limits
        self.envelope = VerticalEnvelope(
            lim.accel_up_mps2, lim.accel_down_mps2, lim.min_altitude_m, lim.max_altitude_m,
            climb_max_mps=lim.max_climb_mps, descent_max_mps=lim.max_descent_mps,
            margin_m=lim.envelope_margin_m)
        """The vertical envelope (re-built from the autopilot's limits once they are read)."""
        self.ap_limits: Any = None
        self.lag_s = nominal_lag_s(cfg)
        """The lag of the nominal model flown on now [s]."""
        self.lag_source = "config" if cfg.estimator.actuator_lag_s is not None else "initial"
        self.lag_id: LagIdentifier | None = None
        self._lag_id_start_t: float | None = None
        self.neighbour_filter = NeighbourFilter(cfg.leader.id, self.pr.q, PlausibilityLimits(
            lim.min_altitude_m, lim.max_altitude_m, fs.max_speed_mps, fs.max_jump_m,
            envelope_margin_m=fs.plausible_margin_m, quarantine_after=fs.quarantine_after,
            quarantine_window_s=fs.quarantine_window_s, quarantine_s=fs.quarantine_s))
        """Plausibility of every neighbour's state (leader's, followers' relayed estimates)."""

    # ------------------------------------------------------------------ lifecycle

    def request_stop(self, reason: str = "signal") -> None:
        if not self._stop_requested.is_set():
            self.health.land_reason = reason
            self._stop_requested.set()
            self.loop.stop()

    def install_signal_handlers(self) -> None:
        def handler(signum: int, frame: FrameType | None) -> None:
            self.request_stop(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def run(self) -> int:
        """Fly until stopped.  Returns the process exit status."""
        from swarm_service.bus import AgentBus
        from swarm_service.bus.settings import bus_config_for
        from swarm_service.mavlink.link import VehicleLink
        from swarm_service.mavlink.setpoints import AccelLimits

        cfg, me = self.cfg, self.me
        lim = cfg.limits
        self.log.write("start", role=me.role, mavlink=me.mavlink, sysid=me.sysid,
                       learner=cfg.learner.kind, period_s=cfg.timing.period_s,
                       offset_m=me.offset_m, K_star=self.K_star.ravel().tolist())
        members = [a.id for a in cfg.agents]
        signing = signing_config(cfg, me, self.state_dir)  # a bad key file: error before flying
        with AgentBus(bus_config_for(cfg, me.id), swarm=cfg.name, agent_id=me.id,
                      state_sources=state_sources(cfg, me.id),
                      members=members) as bus:
            self.progress(f"{me.id}: zenoh session open, liveliness token declared")
            accel = AccelLimits(max(lim.horizontal_accel_mps2, 0.01), lim.accel_up_mps2,
                                lim.accel_down_mps2)
            if signing is not None:  # the file name only: the key is never logged
                key_file = (me.signing_key_file or cfg.mavlink.signing_key_file
                            or "").replace("{id}", me.id)
                self.progress(f"{me.id}: MAVLink 2 signing on (key file {key_file}, link id "
                              f"{signing.link_id})")
                self.log.write("signing", key_file=key_file, link_id=signing.link_id)
            with VehicleLink(me.mavlink, sysid=me.sysid, clock=self.clock,
                             accel_limits=accel, signing=signing) as link:
                self.progress(f"{me.id}: connecting to {me.mavlink}")
                link.connect(cfg.timing.connect_timeout_s)
                hb = link.wait_heartbeat(me.sysid, cfg.timing.connect_timeout_s)
                self.progress(f"{me.id}: autopilot sysid {me.sysid} "
                              f"({link.profile.label}), mode {hb.mode_name}")
                ver = link.request_capabilities(2.0)
                if ver is not None:
                    self.log.write("autopilot", version=ver.flight_sw_version_text,
                                   capabilities=list(ver.capability_names))
                self._read_autopilot_limits(link, hb)
                pos_hz = min(50.0, max(25.0, 2.0 / cfg.timing.period_s))
                from swarm_service.mavlink.telemetry import (
                    MSG_ID_ATTITUDE,
                    MSG_ID_LOCAL_POSITION_NED,
                    MSG_ID_SYS_STATUS,
                )

                link.configure_streams({MSG_ID_LOCAL_POSITION_NED: pos_hz,
                                        MSG_ID_ATTITUDE: 10.0, MSG_ID_SYS_STATUS: 2.0})
                start_alt = lim.start_altitude_m + me.offset_m
                self.progress(f"{me.id}: GUIDED, arm, take off to {start_alt:.2f} m")

                def prep(p: Any) -> None:
                    self.progress(f"{me.id}: [{p.stage} #{p.attempt} {p.elapsed_s:.0f}s] "
                                  f"{p.detail}")
                    if self._stop_requested.is_set():
                        raise KeyboardInterrupt

                pos = self._airborne_already(link)
                if pos is not None:
                    # A restarted agent over a vehicle that is still flying: take over where
                    # it is (armed, GUIDED, airborne) instead of insisting on the start
                    # altitude; anything else goes through the normal preparation.
                    self.progress(f"{me.id}: vehicle already airborne in GUIDED at "
                                  f"{pos.altitude_m:.2f} m; taking over in flight")
                    self.log.write("takeover", altitude_m=pos.altitude_m)
                else:
                    try:
                        pos = link.prepare_for_flight(start_alt, cfg.timing.ready_timeout_s,
                                                      prep)
                    except KeyboardInterrupt:
                        self.log.write("stop", reason="stopped before take-off")
                        self.log.close()
                        return 130
                self.hold = (me.hold_north_m if me.hold_north_m is not None else pos.north_m,
                             me.hold_east_m if me.hold_east_m is not None else pos.east_m)
                self.progress(f"{me.id}: airborne at {pos.altitude_m:.2f} m; control loop "
                              f"at {1 / cfg.timing.period_s:.0f} Hz")
                self._setup_controller(VerticalState(pos.altitude_m, pos.climb_rate_mps))
                notify_ready()  # swarm launch: this run reached flight (not a crash loop)
                try:
                    if self.worker is not None:
                        with self.worker:
                            self._fly(link, bus)
                    else:
                        self._fly(link, bus)
                finally:
                    self._land(link)
                    self.log.write("link_counters", **link.counters())
        self.log.write("stop", reason=self.health.land_reason)
        self.log.close()
        return 0

    # ------------------------------------------------------------------ setup

    def _read_autopilot_limits(self, link: Any, hb: Any) -> None:
        """Read what the autopilot enforces on a vertical acceleration target
        (:mod:`swarm_service.mavlink.limits`), build the envelope every command passes
        through from it and the config, and say once what could not be read or is unsafe:
        GUID_TIMEOUT / COM_OF_LOSS_T above 1 s, an autopilot fence below our ceiling, a GCS
        failsafe that does not count our HEARTBEAT."""
        me, lim = self.me, self.cfg.limits
        ap = link.profile.read_limits(lambda n: link.read_param(n, timeout_s=0.5, attempts=2))
        self.ap_limits = ap
        self.log.write("autopilot_limits", source=ap.source, jerk_mps3=ap.jerk_mps3,
                       accel_up_mps2=ap.accel_up_mps2, accel_down_mps2=ap.accel_down_mps2,
                       climb_max_mps=ap.climb_max_mps, descent_max_mps=ap.descent_max_mps,
                       setpoint_timeout_s=ap.setpoint_timeout_s,
                       fence_alt_max_m=ap.fence_alt_max_m, gcs_failsafe=ap.gcs_failsafe,
                       gcs_sysid=ap.gcs_sysid, missing=list(ap.missing))
        if ap.source == "fallback":
            self.progress(f"{me.id}: warning: the autopilot's vertical limits could not be "
                          f"read; flying on conservative ones (jerk {ap.jerk_mps3:g} m/s³, "
                          f"±{ap.accel_up_mps2:g} m/s², climb {ap.climb_max_mps:g} / descent "
                          f"{ap.descent_max_mps:g} m/s)")
        name = link.profile.setpoint_timeout_param
        v = ap.setpoint_timeout_s
        self.log.write("autopilot_param", name=name, value=v)
        if v is not None and v > 1.0:
            self.progress(f"{me.id}: warning: {name} is {v:g} s; if this link dies the "
                          f"vehicle flies its last acceleration target for that long "
                          "(1 s is recommended for swarms)")
        ceiling = lim.max_altitude_m
        if ap.fence_alt_max_m is not None and ap.fence_alt_max_m < ceiling + lim.envelope_margin_m:
            ceiling = max(ap.fence_alt_max_m - lim.envelope_margin_m, lim.min_altitude_m + 0.1)
            self.progress(f"{me.id}: the autopilot's fence (FENCE_ALT_MAX "
                          f"{ap.fence_alt_max_m:g} m) is below limits.max_altitude_m "
                          f"{lim.max_altitude_m:g} m + margin: flying below {ceiling:g} m")
        if ap.gcs_failsafe and ap.gcs_sysid is not None and ap.gcs_sysid != me.sysid:
            self.progress(f"{me.id}: note: the GCS failsafe (FS_GCS_ENABLE) counts HEARTBEATs "
                          f"from system {ap.gcs_sysid} (MAV_GCS_SYSID) only, not this agent's "
                          f"(system {me.sysid}): it does not notice this agent dying")
        self.envelope = VerticalEnvelope(
            accel_up_mps2=min(lim.accel_up_mps2, ap.accel_up_mps2),
            accel_down_mps2=min(lim.accel_down_mps2, ap.accel_down_mps2),
            min_altitude_m=lim.min_altitude_m, max_altitude_m=ceiling,
            climb_max_mps=min(lim.max_climb_mps, ap.climb_max_mps),
            descent_max_mps=min(lim.max_descent_mps, ap.descent_max_mps),
            jerk_mps3=ap.jerk_mps3, margin_m=lim.envelope_margin_m)

    def _airborne_already(self, link: Any) -> Any:
        """The current position if the vehicle is armed, in GUIDED and above the minimum
        altitude (re-read from fresh telemetry, never assumed), else None."""
        t_end = self.clock() + 3.0
        while link.last_position is None and self.clock() < t_end:
            link.poll(0.1)
        hb, pos = link.last_heartbeat, link.last_position
        if hb is None or pos is None or not hb.armed or not link.in_guided_mode():
            return None
        return pos if pos.altitude_m > self.cfg.limits.min_altitude_m else None

    def _setup_controller(self, meas: VerticalState) -> None:
        cfg, me, lim = self.cfg, self.me, self.cfg.limits
        self.t_start = self.clock()
        if me.role == "leader":
            lp = cfg.leader_profile
            self.leader = LeaderController(lp.low_m, lp.high_m, lp.period_s, lp.kp_per_s2,
                                           lp.kv_per_s, lim.accel_up_mps2, lim.accel_down_mps2,
                                           envelope=self.envelope)
            return
        pr = self.pr
        K0 = initial_gain(pr, cfg) if cfg.learner.kind != "fixed" else self.K_star
        learner = make_learner(cfg, pr, K0)
        stored = self.store.load()
        if stored is not None:
            for bad in self.store.rejected_files:
                self.progress(f"{me.id}: gain store: ignored {bad}")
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
                        self.progress(f"{me.id}: stored critic not reused ({e}); keeping K")
                        learner.K = K
                K0 = K
                model = stored.payload.get("estimator")
                if isinstance(model, dict):
                    beta = float(model.get("input_gain", 1.0))
                    dist = float(model.get("disturbance_mps2", 0.0))
                    if math.isfinite(beta) and 0.5 <= beta <= 2.0 and math.isfinite(dist):
                        self._plant_model = (beta, dist)
                    lag = model.get("actuator_lag_s")
                    if (cfg.estimator.actuator_lag_s is None and isinstance(lag, (int, float))
                            and 0.01 <= lag <= 2.0):
                        self._set_lag(float(lag), "stored")
                self.resumed_from = f"{stored.source} generation {stored.generation}"
                self.progress(f"{me.id}: resumed stored gain ({self.resumed_from}): "
                              f"K = {np.round(K, 4).tolist()}")
                self.log.write("resume", source=stored.source, generation=stored.generation,
                               K=K.ravel().tolist())
            except (KeyError, ValueError, TypeError) as e:
                self.progress(f"{me.id}: gain store record unusable ({e}); starting from K0")
        w_hi = 0.25 * math.pi / pr.Ts
        seed = sum(me.id.encode()) + 7919 * me.sysid
        expl = Exploration(cfg.learner.exploration_u if learner is not None else 0.0, seed,
                           w_hi)
        if math.isfinite(self.envelope.jerk_mps3):
            # the exploration alone uses at most half the jerk the autopilot allows: the
            # shaper then rarely acts on it, and the samples stay usable
            expl.scaled_to_rate(0.5 * self.envelope.jerk_mps3 / pr.b)
        pr = self.pr
        est = build_estimator(cfg, pr)
        self.follower = FollowerController(pr, me.offset_m, K0, lim.accel_up_mps2,
                                           lim.accel_down_mps2, expl, est,
                                           exogenous=isinstance(learner, LstdQLearner)
                                           and learner.n_exo > 0, envelope=self.envelope,
                                           max_error_m=MAX_ERROR_M)
        self.follower.K_safe = initial_gain(pr, cfg)  # the large-signal gain (scheduling)
        if learner is not None and self.lag_source == "initial" and pr.A.shape[0] == 3:
            self.lag_id = LagIdentifier(pr.Ts)
        if learner is not None:
            self.plant_monitor = build_plant_monitor(cfg, pr, est)
            if self.plant_monitor is not None:
                self.plant_monitor.restart(0.0)  # the filter converges first
        self.follower.initialise(meas)
        beta, dist = self._plant_model
        if est is not None and (beta, dist) != (1.0, 0.0):
            est.set_model(beta, dist)  # after initialise: the filter state exists to take d
            self._rebase_references(beta)
            self.progress(f"{me.id}: resumed the identified vehicle: input gain {beta:.3f}, "
                          f"disturbance {dist:+.2f} m/s²")
        if learner is not None:
            deadline = cfg.learner.deadline_s or 0.5 * cfg.timing.period_s
            Ad, Bd = self.guard_model

            def persist(lr: Learner) -> None:
                payload: dict[str, Any] = {"K": np.asarray(lr.K).ravel().tolist(),
                                           "kind": lr.kind}
                if isinstance(lr, LstdQLearner):
                    payload["learner"] = lr.state()
                b, d = self._plant_model  # one tuple, swapped whole by the tick
                payload["estimator"] = {"input_gain": b, "disturbance_mps2": d,
                                        "actuator_lag_s": self.lag_s}
                self.store.save(payload)

            self.worker = LearnerWorker(
                learner, Ad, Bd, GuardLimits(trust_region=cfg.learner.trust_region,
                                             reference_K=self.K_star,
                                             reference_radius=cfg.learner.reference_radius),
                deadline, self.clock, cfg.learner.max_consecutive_rejections,
                cfg.learner.inject_delay_ms / 1e3, on_accepted=persist,
                reference_P=self.P_star, p_trust_region=cfg.learner.p_trust_region,
                relearn_after_s=cfg.learner.relearn_after_s or None,
                max_relearns=cfg.learner.max_relearns,
                p_diverged_after=cfg.learner.p_diverged_after,
                restart_after_rejections=cfg.learner.restart_after_rejections)

    def _set_lag(self, tau_s: float, source: str, t: float = 0.0) -> None:
        """Fly on the nominal model with lag ``tau_s`` from now on: the filter (started at
        the old one's estimate), the Riccati reference, the guard's model and the payload
        monitor are rebuilt on it; the gain flown is kept (``K0`` is stabilising over the
        whole lag range, and a learned gain was learned on this vehicle)."""
        cfg = self.cfg
        self.lag_s, self.lag_source = tau_s, source
        self.pr = build_problem(cfg, tau_s)
        nominal = dare(*self.pr.discrete, self.pr.Qd, self.pr.Rd, method="doubling")
        self.K_star, self.P_star = nominal.K, nominal.P
        self.guard_model = self.pr.discrete
        fc = self.follower
        if fc is not None:
            est = build_estimator(cfg, self.pr)
            fc.set_problem(self.pr, est)
            if self.worker is not None:
                self.plant_monitor = build_plant_monitor(cfg, self.pr, est)
                if self.plant_monitor is not None:
                    self.plant_monitor.restart(t)
        beta = self._plant_model[0]
        if beta != 1.0 or self.worker is not None:
            self._rebase_references(beta)

    def _identify_lag(self, t: float, a_sent: float, meas: VerticalState, regular: bool) -> None:
        """Feed the lag identifier one tick; when its window is full, fly on what it found."""
        lid = self.lag_id
        if lid is None:
            return
        if not regular:
            lid.gap()
            return
        if self._lag_id_start_t is None:
            self._lag_id_start_t = t
        lid.feed(a_sent, meas.climb_rate_mps)
        if t - self._lag_id_start_t < self.cfg.estimator.identify_s:
            return
        est = lid.estimate()
        if est is None:
            if t - self._lag_id_start_t > 4 * self.cfg.estimator.identify_s:
                self.lag_id = None  # no excitation to identify from: keep the initial lag
                self.lag_source = "initial (not identifiable)"
                self.log.write("lag_identified", tau_s=self.lag_s, fitted=False)
            return
        self.lag_id = None
        self._set_lag(est.tau_s, "identified", t)
        self.log.write("lag_identified", tau_s=est.tau_s, fitted=True,
                       input_gain=est.input_gain, disturbance_mps2=est.disturbance_mps2,
                       residual_rms_mps=est.residual_rms_mps, samples=est.samples,
                       candidates_s=lid.candidates.tolist(), residuals_mps=list(est.residuals_mps),
                       K_ref=self.K_star.ravel().tolist())
        self.progress(f"{self.me.id}: vertical response identified: lag {est.tau_s:g} s "
                      f"(input gain {est.input_gain:.2f}, {est.samples} samples); learning "
                      "starts on this model")

    def _rebase_references(self, beta: float) -> None:
        """The Riccati gain and value of the vehicle with input gain ``β``: the guard's
        model and the references the learner is judged against from now on."""
        pm = model_with_input_gain(self.pr, beta)
        ref = dare(*pm.discrete, pm.Qd, pm.Rd, method="doubling")
        self.K_star, self.P_star = ref.K, ref.P
        self.guard_model = pm.discrete
        if self.worker is not None:
            cfg = self.cfg
            self.worker.rebase(*pm.discrete, GuardLimits(
                trust_region=cfg.learner.trust_region, reference_K=self.K_star,
                reference_radius=cfg.learner.reference_radius), self.P_star)

    def _plant_watch(self, t: float, out: Any, meas: VerticalState, regular: bool) -> None:
        """Feed the payload-change monitor one tick and act on what it says."""
        mon, fc, me = self.plant_monitor, self.follower, self.me
        est = fc.estimator if fc is not None else None
        if mon is None or est is None or est.x is None or self.worker is None:
            return
        if not regular:
            mon.gap()
            return
        z = (np.concatenate([out.sample[0], out.sample[1]]) if out.sample is not None
             else None)
        ev = mon.feed(t, est.disturbance, float(est.x[2]), out.u, meas.climb_rate_mps, z)
        if isinstance(ev, ChangeDetected):
            self.worker.freeze("plant_change", t)
            self.log.write("plant_change", disturbance_mps2=ev.disturbance_mps2,
                           reference_mps2=ev.reference_mps2)
            self.progress(f"{me.id}: the vehicle changed (disturbance "
                          f"{ev.reference_mps2:+.2f} -> {ev.disturbance_mps2:+.2f} m/s²); "
                          "learning frozen while it is identified")
        elif isinstance(ev, PlantIdentified):
            if ev.fitted:
                est.set_model(ev.input_gain, ev.disturbance_mps2)
                self._plant_model = (ev.input_gain, ev.disturbance_mps2)
                self._rebase_references(ev.input_gain)
            learner = self.worker.learner
            n_z = getattr(learner, "nz", -1)
            self.worker.relearn(ev.centre if ev.centre.shape == (n_z,) else None)
            self.log.write("plant_identified", input_gain=ev.input_gain,
                           disturbance_mps2=ev.disturbance_mps2, samples=ev.samples,
                           fitted=ev.fitted, K_ref=self.K_star.ravel().tolist(),
                           centre=ev.centre.tolist())
            self.progress(f"{me.id}: vehicle identified: input gain {ev.input_gain:.3f}, "
                          f"disturbance {ev.disturbance_mps2:+.2f} m/s² ({ev.samples} samples"
                          f"{'' if ev.fitted else ', not fitted: model kept'}); learning "
                          "restarted, centred on the new operating point")

    # ------------------------------------------------------------------ flight

    def _fly(self, link: Any, bus: Any) -> None:
        self._link, self._bus = link, bus
        self._tick_count = 0
        try:
            self.loop.run(self._tick)
        finally:  # per-tick timings for bench/ (one record per flight)
            self.log.write("timing", period_s=self.cfg.timing.period_s, **self.loop.stats.record(),
                           position_to_setpoint_s=[[round(a, 6), round(b, 7)] for a, b
                                                   in link.position_to_setpoint_s])

    def _neighbour_states(self, now_wall: float) -> tuple[list[tuple[float, Array]], int | None,
                                                           dict[str, float]]:
        cfg = self.cfg
        nbs = neighbours_at(cfg, self.me.id, now_wall)
        out: list[tuple[float, Array]] = []
        ages: dict[str, float] = {}
        hops: int | None = None
        max_hops = len(cfg.agents) - 1  # no simple path is longer: beyond it, a stale loop
        now = self.clock()
        fz = self.follower.zeta if self.follower is not None else None
        own = float(fz[0]) if fz is not None else None  # the leader altitude we fly on
        for nb in nbs:
            if nb in self._gone:
                continue  # its liveliness token was seen and is gone: out of the weights
            got = self._bus.latest(nb)
            if got is None:
                continue
            msg, age = got
            ages[nb] = age
            if age > cfg.timing.neighbour_stale_s:
                continue
            st = msg.body
            # every field we use, judged once per sample; a liar is quarantined (no weight)
            if not self.neighbour_filter.accept(nb, msg.seq, st, now - age, now, own):
                continue
            out.append((cfg.topology.observer_gain, np.array(st.zeta)))
            if st.hops_to_leader is not None and st.hops_to_leader + 1 <= max_hops:
                h = st.hops_to_leader + 1
                hops = h if hops is None else min(hops, h)
        for q in self.neighbour_filter.take_events():
            self.log.write("neighbour_quarantined", sender=q.sender, for_s=q.until_s - q.at_s,
                           reasons=q.reasons)
            self.progress(f"{self.me.id}: {q.sender}'s states are implausible ({q.reasons}); "
                          f"ignored for {q.until_s - q.at_s:.0f} s")
        return out, hops, ages

    def _tick(self, info: TickInfo) -> None:
        from swarm_service.bus import Role, State

        link, bus, cfg, me = self._link, self._bus, self.cfg, self.me
        now = info.start_s
        self._tick_count += 1
        if not link.connected and now - self._last_reopen_s >= 2.0:
            self._reopen(link, now)
        link.drain()
        pos = link.last_position
        pos_age = link.position_age_s()
        hb_age = link.heartbeat_age_s()
        hb_fresh = hb_age <= cfg.timing.heartbeat_lost_s
        if (pos is not None and pos_age <= cfg.timing.link_lost_s
                and hb_age > 0.5 * cfg.timing.heartbeat_lost_s
                and now - self._heartbeat_asked_s >= 1.0):
            # position fresh, HEARTBEATs overdue: a lossy link, not a lost one; ask for one
            self._heartbeat_asked_s = now
            link.request_heartbeat()
        healthy = pos is not None and pos_age <= cfg.timing.link_lost_s and hb_fresh
        link_age = pos_age if hb_fresh else max(pos_age, cfg.timing.link_lost_s)
        if healthy != self.health.healthy:
            self.health.events.append(f"{'link ok' if healthy else 'link lost'}")
            self.log.write("link", healthy=healthy, position_age_s=pos_age,
                           heartbeat_age_s=hb_age)
            if not healthy:
                self.progress(f"{me.id}: autopilot link lost (position {pos_age:.1f} s old); "
                              "HEARTBEAT withheld")
        self.health.healthy = healthy
        alive = bus.alive()
        self._ever_alive |= alive
        self._gone = frozenset(self._ever_alive - alive)
        for cmd in bus.take_commands():
            if cmd.body.name.value == "land":
                self.progress(f"{me.id}: land requested by {cmd.sender}")
                self.request_stop(f"land command from {cmd.sender}")
                return
        if pos is None:
            return
        meas = VerticalState(pos.altitude_m, pos.climb_rate_mps)
        t = now - self.t_start
        from swarm_service.mavlink.setpoints import HorizontalHoldGains, horizontal_hold_accel

        a_n, a_e = horizontal_hold_accel(
            pos.north_m, pos.east_m, pos.v_north_mps, pos.v_east_mps,
            hold_north_m=self.hold[0], hold_east_m=self.hold[1],
            gains=HorizontalHoldGains(1.0, 2.0, max(cfg.limits.horizontal_accel_mps2, 0.01)))
        hb = link.last_heartbeat
        vehicle = (VehicleView(bool(hb.armed), link.in_guided_mode(), now - hb_age)
                   if hb is not None else None)
        if vehicle is not None and not vehicle.armed:
            # disarmed under us (landed by the autopilot's failsafe, or by a pilot): never
            # re-arm on our own; the agent's flight is over
            self.progress(f"{me.id}: the vehicle disarmed (mode {hb.mode_name if hb else '?'});"
                          " stopping")
            self.request_stop("vehicle disarmed")
            return
        nb: list[tuple[float, Array]] = []
        hops: int | None = 0
        ages: dict[str, float] = {}
        if self.follower is not None:
            nb, hops, ages = self._neighbour_states(time.time())
        before = self.failsafe.mode
        mode = self.failsafe.update(now, link_age, hops is not None,
                                    cfg.leader.id in self._gone and self.follower is not None,
                                    vehicle)
        if mode != before:
            self.log.write("failsafe", mode=mode.name, previous=before.name,
                           armed=vehicle.armed if vehicle else None,
                           guided=vehicle.guided if vehicle else None,
                           autopilot_mode=hb.mode_name if hb else None)
            self.progress(f"{me.id}: failsafe {before.name} -> {mode.name}"
                          + (f" (autopilot {hb.mode_name}, "
                             f"{'armed' if hb.armed else 'disarmed'})" if hb else ""))
            if mode.flying and not before.flying:
                # control resumes only after mode and arming were re-read from a HEARTBEAT
                # received after the loss; the controller restarts bumplessly from here
                self.link_recoveries += 1
                if self.follower is not None:
                    self.follower.resume(meas)
                if self.plant_monitor is not None:
                    self.plant_monitor.restart(now - self.t_start)
                self.log.write("resume_control", altitude_m=meas.altitude_m,
                               autopilot_mode=hb.mode_name if hb else None)
            if (before == Mode.LEADER_HOLD and mode == Mode.NOMINAL and nb
                    and self.follower is not None):
                # the leader moved while we held: start the observer at the neighbours' fresh
                # estimate (a clean step of the formation point) instead of letting it chase
                # from the frozen one
                self.follower.reset_observer(np.mean([z for _, z in nb], axis=0))
        if mode == Mode.LEADER_LAND:
            self.request_stop("leader lost")
            return
        events: list[GainEvent] = []
        a_up = 0.0
        publish = True
        if self.leader is not None:
            if mode.flying:
                a_up, zeta = self.leader.step(meas, t, info.dt_s)
                self._report_clamps(self.leader.clamp_started, meas)
            else:
                zeta = np.array([meas.altitude_m, meas.climb_rate_mps])
                # a leader whose telemetry is stale has nothing true to tell its followers
                publish = mode != Mode.LINK_LOST
            role = Role.LEADER
            ref = self.leader.reference(t)[0]
            formation_error = meas.altitude_m - ref
            formation_error_raw = float("nan")
        else:
            assert self.follower is not None
            role = Role.FOLLOWER
            regular = info.skipped_before == 0 and abs(info.dt_s - self.pr.Ts) < 0.5 * self.pr.Ts
            if mode == Mode.LEADER_HOLD:
                self.follower.hold()
                nb, regular = [], False
            if mode.flying:
                out = self.follower.step(meas, info.dt_s, t, nb, regular and healthy)
                a_up = out.a_up_mps2
                zeta = out.zeta
                self._report_clamps(out.clamp_started, meas)
                if self.lag_id is not None:
                    self._identify_lag(t, a_up, meas, regular and healthy)
                else:
                    self._plant_watch(t, out, meas, regular and healthy)
            else:
                # passive (link lost / autopilot override): no command, no learning; the
                # leader observer keeps running on the neighbours' states so that the
                # formation point is current when control resumes
                zeta = self.follower.track_leader(nb, info.dt_s)
                out = None
            # the formation error is against the point we fly to: the observer's (checked)
            # leader estimate; the leader's raw state on the bus is unchecked (an injected one
            # showed 105 m) and its error is kept under its own name
            known = self.follower.zeta is not None
            ref = float(zeta[0]) + me.offset_m if known else float("nan")
            formation_error = meas.altitude_m - ref
            lead = bus.latest(cfg.leader.id)
            formation_error_raw = (meas.altitude_m - me.offset_m - lead[0].body.altitude_m
                                   if lead is not None else float("nan"))
            if self.worker is not None:
                if out is not None and out.sample is not None and self.lag_id is None:
                    self.worker.submit(*out.sample)
                events = self.worker.poll(t)
                for notice in self.worker.take_notices():  # gain saves failing / working again
                    self.log.write(notice.kind, **notice.fields)
                    self.progress(f"{me.id}: {notice.message}")
                for ev in events:
                    if ev.accepted:
                        self.follower.set_gain(np.array(ev.k_new))
                snap = self.worker.counters
                if snap.critic_restarts > self._critic_restarts_seen:
                    self._critic_restarts_seen = snap.critic_restarts
                    self.log.write("learner_restarted", relearns=snap.relearns_total,
                                   after="rejections_in_a_row")
                    self.progress(f"{me.id}: {cfg.learner.restart_after_rejections} candidates "
                                  "in a row rejected; a fresh critic starts (flying on "
                                  f"{np.round(self.follower.K, 4).tolist()})")
                if self._reported_frozen and not snap.frozen:
                    self._reported_frozen = False
                    why = self._frozen_reason
                    self.log.write("learner_restarted", relearns=snap.relearns_total,
                                   after=why)
                    if why != "plant_change":  # that one says so when identified
                        self.progress(f"{me.id}: learning restarted with a fresh critic "
                                      f"(restart {snap.relearns_total})")
                if snap.frozen and (not self._reported_frozen or (
                        snap.error and self._frozen_reason != "learner_error")):
                    self._reported_frozen = True
                    self._frozen_reason = snap.frozen_reason
                    why = snap.frozen_reason + (f": {snap.error}" if snap.error else "")
                    self.log.write("learner_frozen", reason=snap.frozen_reason,
                                   error=snap.error, K=self.follower.K.ravel().tolist())
                    self.progress(f"{me.id}: learning frozen ({why}); flying the "
                                  f"last accepted gain {np.round(self.follower.K, 4).tolist()}")
        if healthy:
            if mode.flying:
                try:
                    if link.send_accel_setpoint(a_n, a_e, a_up):
                        self.setpoints_sent += 1
                except SetpointError as e:  # a non-finite command: never sent, never raised
                    self.setpoints_refused += 1
                    if self.setpoints_refused == 1:
                        self.progress(f"{me.id}: setpoint refused ({e}); the autopilot's "
                                      "GUID_TIMEOUT brakes if it persists")
            if now - self.health.last_heartbeat_sent >= 1.0:
                link.send_heartbeat()
                self.health.last_heartbeat_sent = now
        self.last_formation_error = formation_error
        self.last_formation_error_raw = formation_error_raw
        try:
            if publish:
                bus.publish_state(State(role, tuple(float(v) for v in zeta), hops,
                                        meas.altitude_m, meas.climb_rate_mps))
        except SwarmError as e:
            self.health.events.append(f"state not published: {e}")
        for ev in events:
            self.gain_events["accepted" if ev.accepted else "rejected"] += 1
            if ev.accepted:
                self.last_update_t = now
            self.log.write("gain", **ev.run_log_fields())
            try:
                bus.publish_gain_event(ev)
            except SwarmError as e:
                self.health.events.append(f"gain event not published: {e}")
        k = self._tick_count
        period = cfg.timing.period_s
        if k % max(1, round(1 / (self.opts.log_hz * period))) == 0:
            self.log.write("telemetry", t_s=t, altitude_m=meas.altitude_m,
                           climb_rate_mps=meas.climb_rate_mps, reference_m=ref,
                           formation_error_m=formation_error,
                           formation_error_raw_leader_m=formation_error_raw, a_up_mps2=a_up,
                           zeta=[float(v) for v in zeta], exec_ms=self.loop.stats.exec_s[-1] * 1e3
                           if self.loop.stats.exec_s else 0.0,
                           lateness_ms=info.lateness_s * 1e3, healthy=healthy,
                           neighbour_age_s=ages, heartbeat_age_s=min(hb_age, 1e6),
                           heartbeat_requests=link.heartbeat_requests,
                           K=(self.follower.K.ravel().tolist() if self.follower else []),
                           **self._vehicle_model(), **self._counters())
        if k % max(1, round(1 / (self.opts.telemetry_hz * period))) == 0:
            try:
                bus.publish_telemetry(self.telemetry(ages, pos_age, hb_age, link))
            except SwarmError as e:
                self.health.events.append(f"telemetry not published: {e}")

    def _report_clamps(self, started: tuple[str, ...], meas: VerticalState) -> None:
        """One run-log line per envelope episode; the altitude and speed ones also on the
        console (acceleration and jerk episodes are routine and only counted)."""
        for reason in started:
            self.log.write("envelope", reason=reason, altitude_m=meas.altitude_m,
                           climb_rate_mps=meas.climb_rate_mps)
            if reason in ("ceiling", "floor", "climb_rate", "descent_rate", "formation_point"):
                env = self.envelope
                self.progress(f"{self.me.id}: envelope: {reason.replace('_', ' ')} limit at "
                              f"{meas.altitude_m:.2f} m, {meas.climb_rate_mps:+.2f} m/s "
                              f"(altitude {env.min_altitude_m:g}-{env.max_altitude_m:g} m "
                              f"± {env.margin_m:g} m, climb {env.climb_max_mps:g} / descent "
                              f"{env.descent_max_mps:g} m/s)")

    def _envelope_counts(self) -> dict[str, Any]:
        shaper = (self.follower.shaper if self.follower is not None
                  else self.leader.shaper if self.leader is not None else None)
        if shaper is None:
            return {}
        return {"envelope_clamps": {k: v for k, v in shaper.counts.items() if v},
                "envelope_episodes": {k: v for k, v in shaper.episodes.items() if v},
                "formation_clamps": self.follower.formation_clamps if self.follower else 0,
                "large_signal_episodes": (self.follower.large_signal_episodes
                                          if self.follower else 0)}

    def _reopen(self, link: Any, now: float) -> None:
        """The transport closed (TCP reset, autopilot reboot): try to reopen it, briefly.

        A success only re-opens the byte stream and re-requests the streams; the failsafe
        still waits for a HEARTBEAT to re-read mode and arming before control resumes.
        """
        self._last_reopen_s = now
        try:
            hb = self._link.reconnect(1.0)
        except SwarmError as e:
            self.health.events.append(f"reconnect failed: {e}")
            return
        self.log.write("link_reopened", autopilot_mode=hb.mode_name, armed=bool(hb.armed))
        self.progress(f"{self.me.id}: autopilot link re-opened (mode {hb.mode_name}, "
                      f"{'armed' if hb.armed else 'disarmed'})")

    def _measured_rate(self, now: float) -> float:
        """Ticks per second over the last ~2 s (measured, not the configured rate)."""
        hist = self._rate_hist
        hist.append((now, self.loop.stats.ticks))
        t0, n0 = hist[0]
        return (hist[-1][1] - n0) / (now - t0) if now > t0 else 1.0 / self.cfg.timing.period_s

    def _vehicle_model(self) -> dict[str, float]:
        """The filter's view of the vehicle: input gain and disturbance estimate."""
        est = self.follower.estimator if self.follower is not None else None
        if est is None:
            return {}
        return {"input_gain": est.beta, "disturbance_mps2": est.disturbance}

    def _counters(self) -> dict[str, Any]:
        w = self.worker.snapshot() if self.worker is not None else {}
        return {"deadline_misses": int(w.get("deadline_misses", 0)),
                "gain_updates_accepted": int(w.get("accepted", 0)),
                "rejected_by_reason": dict(w.get("rejected", {})),
                "learner_frozen": bool(w.get("frozen", False)),
                "learner_error": str(w.get("error", "")),
                "gain_save_errors": int(w.get("save_errors", 0)),
                "log_write_errors": self.log.write_errors,
                "overruns": self.loop.stats.overruns, "skipped": self.loop.stats.skipped,
                "setpoints_refused": self.setpoints_refused, "lag_s": self.lag_s,
                "lag_source": self.lag_source, **self._envelope_counts(),
                "implausible_states": dict(self.neighbour_filter.counts),
                "neighbour_quarantines": self.neighbour_filter.quarantines}

    def telemetry(self, ages: dict[str, float], pos_age: float, hb_age: float,
                  link: Any) -> dict[str, Any]:
        st = self.loop.stats
        hb = link.last_heartbeat
        w = self.worker.snapshot() if self.worker is not None else {}
        fe = self.last_formation_error
        now = self.clock()
        K = self.follower.K if self.follower is not None else None
        d: dict[str, Any] = {
            "role": self.me.role, "mode": hb.mode_name if hb else "?",
            "armed": bool(hb.armed) if hb else False,
            "altitude_m": link.last_position.altitude_m if link.last_position else 0.0,
            "formation_error_m": fe if fe is not None and math.isfinite(fe) else 0.0,
            "ticks": st.ticks, "overruns": st.overruns, "skipped": st.skipped,
            "tick_p50_ms": st.percentile("exec", 0.5) * 1e3,
            "tick_p99_ms": st.percentile("exec", 0.99) * 1e3,
            "tick_rate_hz": self._measured_rate(now),
            "deadline_misses": int(w.get("deadline_misses", 0)),
            "gain_updates_accepted": int(w.get("accepted", 0)),
            "gain_updates_rejected": int(sum(w.get("rejected", {}).values())),
            "rejected_by_reason": dict(w.get("rejected", {})),
            "learner_frozen": bool(w.get("frozen", False)),
            "learner_frozen_reason": str(w.get("frozen_reason", "")),
            "learner_error": str(w.get("error", "")),
            "gain_save_errors": int(w.get("save_errors", 0)),
            "log_write_errors": self.log.write_errors,
            "link_recoveries": self.link_recoveries,
            "learner_relearns": int(w.get("relearns", 0)),
            "learner_dropped_samples": int(w.get("dropped_samples", 0)),
            "last_update_age_s": (now - self.last_update_t) if self.last_update_t else -1.0,
            "neighbour_age_s": {k: round(v, 3) for k, v in ages.items()},
            "heartbeat_age_s": min(hb_age, 1e6), "position_age_s": min(pos_age, 1e6),
            "healthy": self.health.healthy, "learner": self.cfg.learner.kind,
            "bus_dropped": self._bus.counters().dropped_total,
            "mavlink_dropped": link.rx_dropped(), "mavlink_rx": link.counters(),
            "failsafe": self.failsafe.mode.name,
            "implausible_leader_states": self.neighbour_filter.by_sender.get(
                self.cfg.leader.id, 0),
            "implausible_states": dict(self.neighbour_filter.counts),
            "neighbour_quarantines": self.neighbour_filter.quarantines,
            "quarantined_neighbours": sorted(self.neighbour_filter.quarantined(now)),
            "zenoh_alive": sorted(self._bus.alive()),
            "lag_s": self.lag_s, "lag_source": self.lag_source,
            **self._envelope_counts(),
        }
        lc = link.counters()
        d["mavlink_signing"] = "sig_accepted" in lc
        if d["mavlink_signing"]:
            d["sig_rejected"] = {"unsigned": lc["sig_unsigned"], "bad": lc["sig_bad"],
                                 "replayed": lc["sig_replayed"],
                                 "stale": lc["sig_stale_new_stream"]}
            d["sig_ts_save_errors"] = lc["sig_ts_save_errors"]
        d.update(self._vehicle_model())
        fr = self.last_formation_error_raw
        if fr is not None and math.isfinite(fr):
            d["formation_error_raw_leader_m"] = fr
        if K is not None:
            d["K"] = K.ravel().tolist()
            d["gain_rel_err"] = float(np.linalg.norm(K - self.K_star)
                                      / np.linalg.norm(self.K_star))
        return d

    # ------------------------------------------------------------------ landing

    def _land(self, link: Any) -> None:
        me = self.me
        try:
            # the command goes out before anything is written: a progress line or a run-log
            # record on a full disk must never keep the drone in the air
            link.land()
            self.progress(f"{me.id}: landing ({self.health.land_reason or 'loop ended'})")
            self.log.write("land", reason=self.health.land_reason)
            hb = link.wait_disarmed(60.0)
            self.progress(f"{me.id}: landed and disarmed (mode {hb.mode_name})")
        except SwarmError as e:
            self.progress(f"{me.id}: landing not confirmed: {e}")
            self.log.write("land_failed", error=str(e))


def run_agent(cfg: SwarmConfig, opts: AgentOptions) -> int:
    """Entry point used by the CLI; progress goes to stderr."""

    def progress(s: str) -> None:
        if not opts.quiet:
            # stderr on a full disk (swarm launch's agents/<id>.log): the flight goes on;
            # the run log counts its own losses (log_write_errors)
            with contextlib.suppress(OSError):
                print(s, file=sys.stderr, flush=True)

    agent = Agent(cfg, opts, progress=progress)
    agent.install_signal_handlers()
    return agent.run()
