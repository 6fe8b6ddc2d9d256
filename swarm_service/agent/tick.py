"""The agent's tick, pure: what it knows now in, what it sends, publishes and logs out.

:meth:`Tick.step` takes a :class:`TickInputs` (the vehicle's newest position and HEARTBEAT
with their ages, the neighbours' latest states, the commands received, who is alive on the
bus, what the learner worker said, the monotonic and wall times) and returns a
:class:`TickOutputs` (the setpoint or none, our HEARTBEAT due, the state to publish or none,
gain events, run-log records, progress lines, a stop request, the sample for the learner).
No I/O, no clock, no threads: the process shell (:mod:`.runner`) performs the outputs.  What
each failsafe mode does is :data:`swarm_service.agent.failsafe.ACTIONS`, read here.

The learner's results enter the tick after the one that polled them (the shell polls the
worker after performing a tick's outputs); the gains they carry are set before this tick's
control step, so the controller flies them exactly when it did inside one monolithic tick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_service.agent.controller import FollowerController, LeaderController, VerticalState
from swarm_service.agent.envelope import VerticalEnvelope
from swarm_service.agent.failsafe import Failsafe, Mode, ModeActions, VehicleView
from swarm_service.agent.learning import GainEvent, LearnerResults
from swarm_service.agent.plausibility import NeighbourFilter
from swarm_service.agent.ports import HeartbeatView, PositionView, StateMessage
from swarm_service.agent.vehicle_model import Sink, VehicleModel
from swarm_service.config import AgentConfig, SwarmConfig, neighbours_at
from swarm_service.control.linalg import Array
from swarm_service.mavlink.setpoints import HorizontalHoldGains, horizontal_hold_accel

HOLD_KP_PER_S2 = 1.0
"""Horizontal position hold: acceleration per metre of position error [1/s²]."""
HOLD_KD_PER_S = 2.0
"""Horizontal position hold: acceleration per m/s of velocity [1/s] (kd² = 4 kp: critically
damped, no overshoot of the hold point)."""
HEARTBEAT_PERIOD_S = 1.0
"""Our HEARTBEAT to the autopilot, and the fastest we ask it for one [s]."""
CLAMPS_SAID = ("ceiling", "floor", "climb_rate", "descent_rate", "formation_point")
"""Envelope episodes also said on the console (acceleration and jerk ones are only counted)."""


@dataclass(frozen=True)
class TickInputs:
    now_s: float
    """Monotonic time of this tick's start [s]."""
    wall_s: float
    """Wall-clock time [s since the epoch] (switching topologies' phases)."""
    dt_s: float
    """Time since the previous tick started [s]."""
    skipped_before: int
    """Periods the loop skipped just before this tick."""
    lateness_s: float
    """How late this tick started [s]."""
    position: PositionView | None
    position_age_s: float
    heartbeat: HeartbeatView | None
    heartbeat_age_s: float
    guided: bool
    """Whether the newest HEARTBEAT says GUIDED (PX4: OFFBOARD)."""
    neighbours: Mapping[str, tuple[StateMessage, float]] = field(default_factory=dict)
    """The latest state of every agent this one reads, with its age [s]."""
    commands: Sequence[tuple[str, str]] = ()
    """Commands received since the last tick: ``(sender, name)``."""
    alive: frozenset[str] = frozenset()
    """Agents whose liveliness token is declared now."""
    learner: LearnerResults | None = None
    """What the learner worker said when polled after the previous tick."""


@dataclass(frozen=True)
class OwnState:
    """The consensus state to publish (a bus ``State``)."""

    role: str
    zeta: tuple[float, ...]
    hops_to_leader: int | None
    altitude_m: float
    vz_mps: float


@dataclass
class TickOutputs(Sink):
    setpoint: tuple[float, float, float] | None = None
    """Acceleration (north, east, up) [m/s²] to send, or None."""
    heartbeat: bool = False
    """Our HEARTBEAT is due."""
    request_heartbeat: bool = False
    """Ask the autopilot for a HEARTBEAT (position fresh, HEARTBEATs overdue)."""
    state: OwnState | None = None
    gain_events: list[GainEvent] = field(default_factory=list)
    """Gain events to log and publish."""
    telemetry_log: dict[str, Any] | None = None
    """The tick's fields of a run-log ``telemetry`` record, when one is due."""
    publish_telemetry: bool = False
    sample: tuple[Array, Array, Array] | None = None
    """``(ξ, u, ξ')`` for the learner worker."""
    poll_learner_t_s: float | None = None
    """Flight time [s] to poll the learner worker at after this tick (None: not this tick)."""
    stop: str | None = None
    """Why the flight ends now (None: it goes on)."""
    notes: list[str] = field(default_factory=list)
    """Health notes (link ok / lost)."""


@dataclass
class _Flight:
    """One tick's working values between the helpers."""

    inp: TickInputs
    out: TickOutputs
    meas: VerticalState
    t: float
    healthy: bool
    mode: Mode = Mode.NOMINAL
    nb: list[tuple[float, Array]] = field(default_factory=list)
    hops: int | None = 0


class Tick:
    """The per-flight state of one agent and its pure step."""

    def __init__(self, cfg: SwarmConfig, me: AgentConfig, model: VehicleModel,
                 failsafe: Failsafe, neighbour_filter: NeighbourFilter,
                 envelope: VerticalEnvelope, hold: tuple[float, float], t_start_s: float,
                 follower: FollowerController | None = None,
                 leader: LeaderController | None = None, *, log_hz: float = 10.0,
                 telemetry_hz: float = 5.0) -> None:
        self.cfg, self.me, self.model = cfg, me, model
        self.failsafe, self.neighbour_filter, self.envelope = failsafe, neighbour_filter, envelope
        self.hold, self.t_start = hold, t_start_s
        self.follower, self.leader = follower, leader
        self.log_hz, self.telemetry_hz = log_hz, telemetry_hz
        self.ticks = 0
        self.healthy = False
        self.last_heartbeat_sent = -math.inf
        self.heartbeat_asked_s = -math.inf
        self.ever_alive: set[str] = set()
        self.gone: frozenset[str] = frozenset()
        self.reported_frozen = False
        self.frozen_reason = ""
        self.critic_restarts_seen = 0
        self.gain_events = {"accepted": 0, "rejected": 0}
        self.last_update_t: float | None = None
        self.link_recoveries = 0
        self.last_formation_error: float | None = None
        """Altitude minus the formation point flown to (observer estimate + offset) [m]."""
        self.last_formation_error_raw: float | None = None
        """Altitude minus the leader's raw bus state + offset (unchecked) [m]."""
        self.neighbour_ages: dict[str, float] = {}
        self.reference_m = float("nan")
        """The altitude flown to [m] (leader: its profile; follower: the formation point)."""

    # ------------------------------------------------------------------ the step

    def step(self, inp: TickInputs) -> TickOutputs:
        out = TickOutputs()
        self.ticks += 1
        self._learner_said(inp, out)
        healthy, link_age = self._link_health(inp, out)
        self.ever_alive |= inp.alive
        self.gone = frozenset(self.ever_alive - inp.alive)
        land = next((s for s, name in inp.commands if name == "land"), None)
        if land is not None:
            out.say(f"{self.me.id}: land requested by {land}")
            out.stop = f"land command from {land}"
            return out
        pos = inp.position
        if pos is None:
            return out
        f = _Flight(inp, out, VerticalState(pos.altitude_m, pos.climb_rate_mps),
                    inp.now_s - self.t_start, healthy)
        hb = inp.heartbeat
        vehicle = (VehicleView(bool(hb.armed), inp.guided, inp.now_s - inp.heartbeat_age_s)
                   if hb is not None else None)
        if vehicle is not None and not vehicle.armed:
            # disarmed under us (landed by the autopilot's failsafe, or by a pilot): never
            # re-arm on our own; the agent's flight is over
            out.say(f"{self.me.id}: the vehicle disarmed (mode {hb.mode_name if hb else '?'});"
                    " stopping")
            out.stop = "vehicle disarmed"
            return out
        if self.follower is not None:
            f.nb, f.hops, self.neighbour_ages = self._neighbours(inp, out)
        f.mode = self._failsafe(f, link_age, vehicle)
        act = f.mode.actions
        if act.lands:
            out.stop = "leader lost"
            return out
        a_up, zeta, publish = (self._lead(f, act) if self.leader is not None
                               else self._follow(f, act))
        if healthy and act.commands:
            out.setpoint = (*self._hold_accel(pos), a_up)
        if healthy and inp.now_s - self.last_heartbeat_sent >= HEARTBEAT_PERIOD_S:
            out.heartbeat = True
            self.last_heartbeat_sent = inp.now_s
        if publish:
            out.state = OwnState("leader" if self.leader is not None else "follower",
                                 tuple(float(v) for v in zeta), f.hops, f.meas.altitude_m,
                                 f.meas.climb_rate_mps)
        self._rates(f, a_up, zeta)
        return out

    # ------------------------------------------------------------------ helpers

    def _link_health(self, inp: TickInputs, out: TickOutputs) -> tuple[bool, float]:
        """Healthy: fresh position and HEARTBEAT.  Returns (healthy, the link's age [s])."""
        tm = self.cfg.timing
        pos_age, hb_age = inp.position_age_s, inp.heartbeat_age_s
        hb_fresh = hb_age <= tm.heartbeat_lost_s
        if (inp.position is not None and pos_age <= tm.link_lost_s
                and hb_age > 0.5 * tm.heartbeat_lost_s
                and inp.now_s - self.heartbeat_asked_s >= HEARTBEAT_PERIOD_S):
            # position fresh, HEARTBEATs overdue: a lossy link, not a lost one; ask for one
            self.heartbeat_asked_s = inp.now_s
            out.request_heartbeat = True
        healthy = inp.position is not None and pos_age <= tm.link_lost_s and hb_fresh
        if healthy != self.healthy:
            out.notes.append("link ok" if healthy else "link lost")
            out.write("link", healthy=healthy, position_age_s=pos_age, heartbeat_age_s=hb_age)
            if not healthy:
                out.say(f"{self.me.id}: autopilot link lost (position {pos_age:.1f} s old); "
                        "HEARTBEAT withheld")
        self.healthy = healthy
        return healthy, (pos_age if hb_fresh else max(pos_age, tm.link_lost_s))

    def _hold_accel(self, pos: PositionView) -> tuple[float, float]:
        """The horizontal hold's acceleration (north, east) [m/s²]."""
        return horizontal_hold_accel(
            pos.north_m, pos.east_m, pos.v_north_mps, pos.v_east_mps,
            hold_north_m=self.hold[0], hold_east_m=self.hold[1],
            gains=HorizontalHoldGains(HOLD_KP_PER_S2, HOLD_KD_PER_S,
                                      max(self.cfg.limits.horizontal_accel_mps2, 0.01)))

    def _neighbours(self, inp: TickInputs, out: TickOutputs) -> tuple[
            list[tuple[float, Array]], int | None, dict[str, float]]:
        """The fresh, plausible neighbour states (observer weight, ζ), the hops to the leader
        through them (None: no path) and every neighbour's state age [s]."""
        cfg, now = self.cfg, inp.now_s
        nbs: list[tuple[float, Array]] = []
        ages: dict[str, float] = {}
        hops: int | None = None
        max_hops = len(cfg.agents) - 1  # no simple path is longer: beyond it, a stale loop
        fz = self.follower.zeta if self.follower is not None else None
        own = float(fz[0]) if fz is not None else None  # the leader altitude we fly on
        for nb in neighbours_at(cfg, self.me.id, inp.wall_s):
            got = None if nb in self.gone else inp.neighbours.get(nb)  # gone: out of weights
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
            nbs.append((cfg.topology.observer_gain, np.array(st.zeta)))
            if st.hops_to_leader is not None and st.hops_to_leader + 1 <= max_hops:
                h = st.hops_to_leader + 1
                hops = h if hops is None else min(hops, h)
        for q in self.neighbour_filter.take_events():
            out.write("neighbour_quarantined", sender=q.sender, for_s=q.until_s - q.at_s,
                      reasons=q.reasons)
            out.say(f"{self.me.id}: {q.sender}'s states are implausible ({q.reasons}); "
                    f"ignored for {q.until_s - q.at_s:.0f} s")
        return nbs, hops, ages

    def _failsafe(self, f: _Flight, link_age: float, vehicle: VehicleView | None) -> Mode:
        """Advance the failsafe; on a change, say so and do what entering the mode does."""
        before = self.failsafe.mode
        mode = self.failsafe.update(f.inp.now_s, link_age, f.hops is not None,
                                    self.cfg.leader.id in self.gone and self.follower is not None,
                                    vehicle)
        if mode == before:
            return mode
        hb = f.inp.heartbeat
        f.out.write("failsafe", mode=mode.name, previous=before.name,
                    armed=vehicle.armed if vehicle else None,
                    guided=vehicle.guided if vehicle else None,
                    autopilot_mode=hb.mode_name if hb else None)
        f.out.say(f"{self.me.id}: failsafe {before.name} -> {mode.name}"
                  + (f" (autopilot {hb.mode_name}, {'armed' if hb.armed else 'disarmed'})"
                     if hb else ""))
        if mode.actions.commands and not before.actions.commands:
            # control resumes only after mode and arming were re-read from a HEARTBEAT
            # received after the loss; the controller restarts bumplessly from here
            self.link_recoveries += 1
            if self.follower is not None:
                self.follower.resume(f.meas)
            if self.model.monitor is not None:
                self.model.monitor.restart(f.t)
            f.out.write("resume_control", altitude_m=f.meas.altitude_m,
                        autopilot_mode=hb.mode_name if hb else None)
        a = mode.actions
        if (before.actions.holds_formation_point and a.commands and a.observer_runs and f.nb
                and self.follower is not None):
            # the leader moved while we held: start the observer at the neighbours' fresh
            # estimate (a clean step of the formation point) instead of letting it chase
            # from the frozen one
            self.follower.reset_observer(np.mean([z for _, z in f.nb], axis=0))
        return mode

    def _lead(self, f: _Flight, act: ModeActions) -> tuple[float, Array, bool]:
        """The leader's command, its state ζ_0 = v and whether to publish it."""
        ld = self.leader
        assert ld is not None
        if act.commands:
            a_up, zeta = ld.step(f.meas, f.t, f.inp.dt_s)
            self._report_clamps(ld.clamp_started, f)
        else:
            a_up, zeta = 0.0, np.array([f.meas.altitude_m, f.meas.climb_rate_mps])
        self._formation_errors(f.meas.altitude_m, ld.reference(f.t)[0], float("nan"))
        return a_up, zeta, act.leader_publishes

    def _follow(self, f: _Flight, act: ModeActions) -> tuple[float, Array, bool]:
        """The follower's command and leader estimate ζ_i; always published."""
        fc, model = self.follower, self.model
        assert fc is not None
        Ts = model.pr.Ts
        regular = f.inp.skipped_before == 0 and abs(f.inp.dt_s - Ts) < 0.5 * Ts and act.learns
        if act.holds_formation_point:
            fc.hold()
            f.nb = []
        fo = None
        a_up = 0.0
        if act.commands:
            fo = fc.step(f.meas, f.inp.dt_s, f.t, f.nb, regular and f.healthy)
            a_up, zeta = fo.a_up_mps2, fo.zeta
            self._report_clamps(fo.clamp_started, f)
            if model.lag_id is not None:
                model.identify_lag(f.t, a_up, f.meas, regular and f.healthy, fc, f.out)
            else:
                model.watch_plant(f.t, fo, f.meas, regular and f.healthy, fc, f.out)
        else:
            zeta = fc.track_leader(f.nb if act.observer_runs else [], f.inp.dt_s)
        # the formation error is against the point we fly to: the observer's (checked)
        # leader estimate; the leader's raw state on the bus is unchecked (an injected one
        # showed 105 m) and its error is kept under its own name
        ref = float(zeta[0]) + self.me.offset_m if fc.zeta is not None else float("nan")
        lead = f.inp.neighbours.get(self.cfg.leader.id)
        self._formation_errors(f.meas.altitude_m, ref,
                               f.meas.altitude_m - self.me.offset_m - lead[0].body.altitude_m
                               if lead is not None else float("nan"))
        if model.learning:
            if fo is not None and fo.sample is not None and model.lag_id is None:
                f.out.sample = fo.sample
            f.out.poll_learner_t_s = f.t
        return a_up, zeta, True

    def _formation_errors(self, altitude_m: float, ref_m: float, raw_m: float) -> None:
        self.reference_m = ref_m
        self.last_formation_error = altitude_m - ref_m
        self.last_formation_error_raw = raw_m

    def _report_clamps(self, started: tuple[str, ...], f: _Flight) -> None:
        """One run-log line per envelope episode; the altitude and speed ones also on the
        console (acceleration and jerk episodes are routine and only counted)."""
        meas = f.meas
        for reason in started:
            f.out.write("envelope", reason=reason, altitude_m=meas.altitude_m,
                        climb_rate_mps=meas.climb_rate_mps)
            if reason in CLAMPS_SAID:
                env = self.envelope
                f.out.say(f"{self.me.id}: envelope: {reason.replace('_', ' ')} limit at "
                          f"{meas.altitude_m:.2f} m, {meas.climb_rate_mps:+.2f} m/s "
                          f"(altitude {env.min_altitude_m:g}-{env.max_altitude_m:g} m "
                          f"± {env.margin_m:g} m, climb {env.climb_max_mps:g} / descent "
                          f"{env.descent_max_mps:g} m/s)")

    def _learner_said(self, inp: TickInputs, out: TickOutputs) -> None:
        """Notices, gains and freeze / restart reports of the learner worker's last poll."""
        res = inp.learner
        if res is None:
            return
        for notice in res.notices:  # gain saves failing / working again
            out.write(notice.kind, **notice.fields)
            out.say(f"{self.me.id}: {notice.message}")
        fc = self.follower
        for ev in res.events:
            if ev.accepted and fc is not None:
                fc.set_gain(np.array(ev.k_new))
            self.gain_events["accepted" if ev.accepted else "rejected"] += 1
            if ev.accepted:
                self.last_update_t = inp.now_s
        out.gain_events.extend(res.events)
        if fc is not None:
            self._learner_restarts(res, fc.K, out)

    def _learner_restarts(self, res: LearnerResults, K: Array, out: TickOutputs) -> None:
        snap, me = res.counters, self.me.id
        K_said = np.round(K, 4).tolist()
        if snap.critic_restarts > self.critic_restarts_seen:
            self.critic_restarts_seen = snap.critic_restarts
            out.write("learner_restarted", relearns=snap.relearns_total,
                      after="rejections_in_a_row")
            out.say(f"{me}: {self.cfg.learner.restart_after_rejections} candidates in a row "
                    f"rejected; a fresh critic starts (flying on {K_said})")
        if self.reported_frozen and not snap.frozen:
            self.reported_frozen = False
            why = self.frozen_reason
            out.write("learner_restarted", relearns=snap.relearns_total, after=why)
            if why != "plant_change":  # that one says so when identified
                out.say(f"{me}: learning restarted with a fresh critic "
                        f"(restart {snap.relearns_total})")
        if snap.frozen and (not self.reported_frozen or (
                snap.error and self.frozen_reason != "learner_error")):
            self.reported_frozen = True
            self.frozen_reason = snap.frozen_reason
            why = snap.frozen_reason + (f": {snap.error}" if snap.error else "")
            out.write("learner_frozen", reason=snap.frozen_reason, error=snap.error,
                      K=K.ravel().tolist())
            out.say(f"{me}: learning frozen ({why}); flying the last accepted gain {K_said}")

    def _rates(self, f: _Flight, a_up: float, zeta: Array) -> None:
        """The run-log telemetry record and the bus telemetry, each at its own rate."""
        period = self.cfg.timing.period_s
        if self.ticks % max(1, round(1 / (self.log_hz * period))) == 0:
            inp = f.inp
            f.out.telemetry_log = {
                "t_s": f.t, "altitude_m": f.meas.altitude_m,
                "climb_rate_mps": f.meas.climb_rate_mps,
                "reference_m": self.reference_m,
                "formation_error_m": self.last_formation_error,
                "formation_error_raw_leader_m": self.last_formation_error_raw,
                "a_up_mps2": a_up, "zeta": [float(v) for v in zeta],
                "lateness_ms": inp.lateness_s * 1e3, "healthy": f.healthy,
                "neighbour_age_s": self.neighbour_ages if self.follower is not None else {},
                "heartbeat_age_s": min(inp.heartbeat_age_s, 1e6),
                "K": self.follower.K.ravel().tolist() if self.follower else [],
                **self.vehicle_fields(), **self.counters()}
        f.out.publish_telemetry = (
            self.ticks % max(1, round(1 / (self.telemetry_hz * period))) == 0)

    # ------------------------------------------------------------------ reporting

    def envelope_counts(self) -> dict[str, Any]:
        shaper = (self.follower.shaper if self.follower is not None
                  else self.leader.shaper if self.leader is not None else None)
        if shaper is None:
            return {}
        return {"envelope_clamps": {k: v for k, v in shaper.counts.items() if v},
                "envelope_episodes": {k: v for k, v in shaper.episodes.items() if v},
                "formation_clamps": self.follower.formation_clamps if self.follower else 0,
                "large_signal_episodes": (self.follower.large_signal_episodes
                                          if self.follower else 0)}

    def vehicle_fields(self) -> dict[str, float]:
        """The filter's view of the vehicle: input gain and disturbance estimate."""
        est = self.follower.estimator if self.follower is not None else None
        if est is None:
            return {}
        return {"input_gain": est.beta, "disturbance_mps2": est.disturbance}

    def counters(self) -> dict[str, Any]:
        """The tick's counters of a run-log telemetry record."""
        nf = self.neighbour_filter
        return {**self.model.fields(), **self.envelope_counts(),
                "implausible_states": dict(nf.counts), "neighbour_quarantines": nf.quarantines}

    def status(self, now_s: float) -> dict[str, Any]:
        """The tick's fields of the telemetry published on the bus."""
        fe, fr, nf = self.last_formation_error, self.last_formation_error_raw, self.neighbour_filter
        d: dict[str, Any] = {
            "formation_error_m": fe if fe is not None and math.isfinite(fe) else 0.0,
            "link_recoveries": self.link_recoveries,
            "last_update_age_s": (now_s - self.last_update_t) if self.last_update_t else -1.0,
            "healthy": self.healthy, "failsafe": self.failsafe.mode.name,
            "implausible_leader_states": nf.by_sender.get(self.cfg.leader.id, 0),
            "implausible_states": dict(nf.counts), "neighbour_quarantines": nf.quarantines,
            "quarantined_neighbours": sorted(nf.quarantined(now_s)),
            **self.model.fields(), **self.envelope_counts(), **self.vehicle_fields()}
        if fr is not None and math.isfinite(fr):
            d["formation_error_raw_leader_m"] = fr
        K = self.follower.K if self.follower is not None else None
        if K is not None:
            d["K"] = K.ravel().tolist()
            d["gain_rel_err"] = float(np.linalg.norm(K - self.model.K_star)
                                      / np.linalg.norm(self.model.K_star))
        return d
