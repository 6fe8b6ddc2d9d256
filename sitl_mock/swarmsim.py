"""The swarm on simulated time: the agents' own ticks against the mock's vehicles, in one process.

Each agent is built exactly as its process builds it once airborne
(:class:`swarm_service.agent.setup.FlightBuilder`: controller, vehicle model, lag
identification, failsafe, plausibility filter, learner, guard, gain store in the run's state
folder) and stepped by :meth:`swarm_service.agent.tick.Tick.step` every control period; its
learner runs in line with a modelled compute time
(:class:`~swarm_service.agent.learning.InlineLearnerWorker`: deadline misses, and
``--inject-learner-delay-ms``, are reproducible).  Its vehicle is a
:class:`sitl_mock.vehicle.Vehicle` (the vertical channel of ArduCopter's AC_PosControl, the
mock's sensor noise) stepped at ``physics_hz``; the vertical limits the agent flies within are
read from that vehicle's parameters by the agent's own autopilot profile.  The bus is
:class:`sitl_mock.simbus.SimBus` (latency, jitter, loss, partitions, liveliness).

Faults are named scenarios (:data:`FAULTS`, ``--fault NAME[@T][:AGENT][+D]``).  What it does
not exercise (issue #16 has the rest): MAVLink bytes (the tick's setpoint reaches the vehicle
as a call, its telemetry comes back as values), Zenoh itself and the bus codec, take-off (the
vehicles take off in GUIDED before the agents start), the process shell.  Use it for what it
is fast at: many seeded flights of the control, learning and failsafe code on the mock's
plant, e.g. ``python -m sitl_mock.swarmsim --seeds 8`` (about 10x real time per flight on one
core of this 2-core machine).  Same seed and flags, same output (but ``wall_s``/``speedup``).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_mock.params import ParamStore
from sitl_mock.simbus import BusModel, SimBus
from sitl_mock.vehicle import Frame, Mode, Result, Vehicle
from swarm_service.agent.controller import VerticalState
from swarm_service.agent.envelope import VerticalEnvelope
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import (
    InlineLearnerWorker,
    LearnerResults,
    LearnerWorker,
    learner_counters,
)
from swarm_service.agent.runner import envelope_within
from swarm_service.agent.setup import FlightBuilder
from swarm_service.agent.tick import Tick, TickInputs
from swarm_service.bus.codec import Role, State
from swarm_service.config import AgentConfig, SwarmConfig
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED
from swarm_service.mavlink.telemetry import LocalPosition

ACCEL_ONLY = 3135
"""SET_POSITION_TARGET_LOCAL_NED type_mask of the agent's acceleration-only target."""
CLIMB_S = 15.0
"""Seconds the vehicles climb to their start altitude before the agents start."""
HEARTBEAT_PERIOD_S = 1.0
"""The vehicle's HEARTBEAT period (ArduCopter: 1 Hz)."""
DEFAULT_FAULT_S = 5.0
"""How long a fault lasts unless its ``+D`` says."""

FAULTS: dict[str, str] = {
    "link_drop": "the agent's MAVLink link carries nothing (no position, no HEARTBEAT, no "
                 "setpoint reaches the vehicle) for D s",
    "heartbeat_loss": "the vehicle's HEARTBEATs stop reaching the agent for D s; positions "
                      "still flow",
    "partition": "the bus splits for D s: the agent (default: the leader) and the others hear "
                 "nothing of each other, liveliness included",
    "packet_loss": "30 % of the bus's copies are lost for D s",
    "jitter": "the bus's delay is 2-152 ms (uniform) for D s",
    "restart": "the agent's process dies and is back in control D s later (real kill -9: "
               "restarted after ~2 s, taking over ~3 s later), resuming from its gain store over "
               "the vehicle still flying",
    "leader_loss": "the leader's process dies for good (its state ages, its liveliness goes)",
    "payload": "the agent's vehicle loses 30 % of its mass (SIM_MASS_PCT = -30)",
}
"""Named fault scenarios: ``NAME[@T][:AGENT][+D]`` (T seconds into the formation flight,
default 30; AGENT default: the first follower, the leader for partition/leader_loss;
D default 5 s)."""
_BUS_FAULTS = {"partition", "packet_loss", "jitter"}


@dataclass(frozen=True)
class ParamChange:
    """A vehicle parameter set in flight (a SIM_* fault, a tuning change), as a ground station
    would set it."""

    t_s: float
    """Seconds into the formation flight."""
    agent: str
    name: str
    value: float


@dataclass(frozen=True)
class Fault:
    name: str
    t_s: float
    agent: str
    duration_s: float = DEFAULT_FAULT_S


def parse_fault(text: str, cfg: SwarmConfig) -> Fault:
    """``NAME[@T][:AGENT][+D]`` for ``cfg``'s swarm (errors name the part that is wrong)."""
    rest, plus, dur = text.partition("+")
    rest, colon, agent = rest.partition(":")
    name, at, t = rest.partition("@")
    if name not in FAULTS:
        raise ValueError(f"--fault {text!r}: no such fault {name!r} (one of "
                         f"{', '.join(sorted(FAULTS))})")
    ids = [a.id for a in cfg.agents]
    followers = [a.id for a in cfg.agents if a.role != "leader"]
    default = cfg.leader.id if name in ("partition", "leader_loss") else followers[0]
    who = agent if colon else default
    if who not in ids:
        raise ValueError(f"--fault {text!r}: no such agent {who!r}")
    if name == "leader_loss" and who != cfg.leader.id:
        raise ValueError(f"--fault {text!r}: leader_loss is the leader's")
    try:
        t_s = float(t) if at else 30.0
        d_s = float(dur) if plus else DEFAULT_FAULT_S
    except ValueError:
        raise ValueError(f"--fault {text!r}: T and D are seconds") from None
    if not (math.isfinite(t_s) and t_s >= 0 and math.isfinite(d_s) and d_s > 0):
        raise ValueError(f"--fault {text!r}: expected T >= 0 and D > 0 seconds")
    return Fault(name, t_s, who, d_s)


@dataclass(frozen=True)
class _Heartbeat:
    armed: bool
    mode_name: str


@dataclass(frozen=True)
class _Message:
    sender: str
    seq: int
    body: State


@dataclass
class _Agent:
    me: AgentConfig
    vehicle: Vehicle
    builder: FlightBuilder
    envelope: VerticalEnvelope
    tick: Tick | None = None
    worker: LearnerWorker | None = None
    records: list[tuple[str, float, dict[str, Any]]] = field(default_factory=list)
    learner: LearnerResults | None = None
    seq: int = 0
    dead_until: float = -math.inf
    """Its process is down until then (inf: for good)."""
    link_down_until: float = -math.inf
    hb_down_until: float = -math.inf
    last_pos: LocalPosition | None = None
    last_pos_t: float = 0.0
    last_hb_t: float = 0.0
    starts: int = 0


def _vehicle(seed: int, instance: int, physics_dt: float,
             params_set: Mapping[str, float]) -> Vehicle:
    """A mock vehicle with its default parameters (and ``params_set``), EKF ready, GUIDED
    and armed."""
    params = ParamStore()
    params.set("FS_GCS_ENABLE", 0.0)  # no ground station heartbeats in here
    for name, value in params_set.items():
        params.set(name, value)
    v = Vehicle(params, seed=seed, instance=instance)
    for _ in range(round(60.0 / physics_dt)):
        if v.ekf_ready:
            break
        v.step(physics_dt)
    if v.set_mode(Mode.GUIDED) != Result.ACCEPTED or v.arm() != Result.ACCEPTED:
        raise RuntimeError("the mock refused GUIDED or arming")
    return v


def _position(v: Vehicle, sysid: int) -> LocalPosition:
    """What the vehicle's LOCAL_POSITION_NED would say now, as the agent's link decodes it."""
    t = v.telemetry()
    return LocalPosition(sysid, 1, t.time_boot_ms / 1e3, t.pos_ned_m[0], t.pos_ned_m[1],
                         -t.pos_ned_m[2], t.vel_ned_m_s[0], t.vel_ned_m_s[1],
                         -t.vel_ned_m_s[2])


def _envelope(cfg: SwarmConfig, params: ParamStore) -> VerticalEnvelope:
    """The envelope the agent builds at start-up from the limits it reads (same profile code,
    the vehicle's parameters instead of PARAM_VALUE replies; the mock's fence is off)."""
    ap = ARDUCOPTER_GUIDED.read_limits(lambda n: params.get(n) if n in params else None)
    return envelope_within(cfg, ap, cfg.limits.max_altitude_m)


@dataclass
class Flight:
    """One simulated flight's outcome: every agent's run-log records (``(type, t, fields)``,
    ``t`` on the simulated clock), when formation flight began, the bus's counters."""

    cfg: SwarmConfig
    records: dict[str, list[tuple[str, float, dict[str, Any]]]]
    t0: float
    bus_lost: int
    bus_delivered: int
    starts: dict[str, int]


def simulate(cfg: SwarmConfig, seed: int, duration_s: float, physics_hz: float = 400.0,
             params: Mapping[str, Mapping[str, float]] | None = None,
             changes: Sequence[ParamChange] = (), faults: Sequence[Fault] = (),
             bus: BusModel | None = None, state_dir: Path | None = None) -> Flight:
    """Fly ``cfg``'s swarm for ``duration_s`` of formation flight.

    ``seed`` seeds every vehicle's sensor noise and physics (instance i: ``(seed, i)``) and the
    bus; the agents' own seeds (exploration) come from their ids as in flight.  ``params``:
    per agent id, vehicle parameters set before take-off; ``changes``: parameters set in
    flight; ``faults``: named scenarios.  ``state_dir``: where the gain stores live (a
    temporary folder if None).  Same arguments, same flight.
    """
    params = params or {}
    ids = {a.id for a in cfg.agents}
    unknown = ({*params} | {c.agent for c in changes} | {f.agent for f in faults}) - ids
    if unknown:
        raise ValueError(f"no such agent: {', '.join(sorted(unknown))}")
    sim = _Sim(cfg, 1.0 / physics_hz, SimBus(ids, bus or BusModel(), seed))
    vehicles = sim.take_off(seed, params)
    with tempfile.TemporaryDirectory(prefix="swarmsim-") as tmp:
        agents = sim.start_agents(vehicles, state_dir or Path(tmp))
        t0 = sim.now
        sim.fly(agents, duration_s, sorted(changes, key=lambda c: c.t_s),
                sorted(faults, key=lambda f: f.t_s))
    return Flight(cfg, {a.me.id: a.records for a in agents}, t0, sim.bus.lost,
                  sim.bus.delivered, {a.me.id: a.starts for a in agents})


class _Sim:
    """The simulated clock and the phases of a flight: take-off, the agents' start,
    formation flight (with its faults)."""

    def __init__(self, cfg: SwarmConfig, physics_dt: float, bus: SimBus) -> None:
        self.cfg, self.physics_dt, self.bus = cfg, physics_dt, bus
        self.now = 0.0

    def clock(self) -> float:
        return self.now

    def advance(self, vehicles: Sequence[Vehicle], seconds: float) -> None:
        for _ in range(max(1, round(seconds / self.physics_dt))):
            for v in vehicles:
                v.step(self.physics_dt)
            self.now += self.physics_dt

    def take_off(self, seed: int, params: Mapping[str, Mapping[str, float]]) -> list[Vehicle]:
        """Every vehicle armed in GUIDED and climbed for :data:`CLIMB_S` to its start altitude
        (as ``swarm agent``'s flight preparation leaves it)."""
        vehicles = []
        for i, me in enumerate(self.cfg.agents):
            v = _vehicle(seed, i, self.physics_dt, params.get(me.id, {}))
            if v.takeoff(self.cfg.limits.start_altitude_m + me.offset_m) != Result.ACCEPTED:
                raise RuntimeError(f"{me.id}: the mock refused the take-off")
            vehicles.append(v)
        self.advance(vehicles, CLIMB_S)
        return vehicles

    def start_agents(self, vehicles: Sequence[Vehicle], state_dir: Path) -> list[_Agent]:
        """Each agent's process, its run-log records kept in memory, its gain store in
        ``state_dir``."""
        agents = []
        for me, v in zip(self.cfg.agents, vehicles, strict=True):
            recs: list[tuple[str, float, dict[str, Any]]] = []

            def write(kind: str, _recs: list = recs, **fields: Any) -> None:
                _recs.append((kind, self.now, fields))

            builder = FlightBuilder(self.cfg, me, GainStore(state_dir / me.id, me.id),
                                    self.clock, lambda s: None, write,
                                    worker_class=InlineLearnerWorker)
            a = _Agent(me, v, builder, _envelope(self.cfg, v.params), records=recs)
            self.boot(a)
            agents.append(a)
        return agents

    def boot(self, a: _Agent) -> None:
        """The agent's flight built over its airborne vehicle (a restart: from its store)."""
        pos = _position(a.vehicle, a.me.sysid)
        me, cfg = a.me, self.cfg
        a.records.append(("start", self.now, {  # what the agent's process writes first
            "role": me.role, "mavlink": "sim", "sysid": me.sysid, "learner": cfg.learner.kind,
            "period_s": cfg.timing.period_s, "offset_m": me.offset_m,
            "K_star": a.builder.model.K_star.ravel().tolist()}))
        if a.starts:
            a.records.append(("takeover", self.now, {"altitude_m": pos.altitude_m}))
        a.tick, a.worker = a.builder.build(VerticalState(pos.altitude_m, pos.climb_rate_mps),
                                           a.envelope, (pos.north_m, pos.east_m))
        a.learner, a.seq, a.starts = None, 0, a.starts + 1
        a.last_pos, a.last_pos_t, a.last_hb_t = pos, self.now, self.now
        a.dead_until = -math.inf

    def kill(self, a: _Agent, until: float) -> None:
        """The agent's process ends (the vehicle flies its last target on, as a real one
        does until GUID_TIMEOUT)."""
        if a.worker is not None:
            a.worker.close()
        a.records.append(("stop", self.now, {"reason": "killed"}))
        a.tick, a.worker, a.dead_until = None, None, until
        self.bus.forget(a.me.id)

    def start_fault(self, f: Fault, by_id: Mapping[str, _Agent]) -> None:
        a, end = by_id[f.agent], self.now + f.duration_s
        if f.name == "link_drop":
            a.link_down_until = end
        elif f.name == "heartbeat_loss":
            a.hb_down_until = end
        elif f.name == "partition":
            self.bus.partition(self.now, end, [f.agent])
        elif f.name == "packet_loss":
            self.bus.degrade(self.now, end, BusModel(self.bus.model.latency_s,
                                                     self.bus.model.jitter_s, 0.3))
        elif f.name == "jitter":
            self.bus.degrade(self.now, end, BusModel(self.bus.model.latency_s, 0.15,
                                                     self.bus.model.loss))
        elif f.name == "restart":
            self.kill(a, end)
        elif f.name == "leader_loss":
            self.kill(a, math.inf)
        elif f.name == "payload":
            a.vehicle.params.set("SIM_MASS_PCT", -30.0)

    def fly(self, agents: Sequence[_Agent], duration_s: float,
            changes: list[ParamChange], faults: list[Fault]) -> None:
        """Tick every running agent each period, apply the parameter changes and start the
        faults when due, step the vehicles in between."""
        t0, period = self.now, self.cfg.timing.period_s
        by_id = {a.me.id: a for a in agents}
        vehicles = [a.vehicle for a in agents]
        for _ in range(round(duration_s / period)):
            while changes and self.now - t0 >= changes[0].t_s - 1e-9:
                c = changes.pop(0)
                by_id[c.agent].vehicle.params.set(c.name, c.value)
            while faults and self.now - t0 >= faults[0].t_s - 1e-9:
                self.start_fault(faults.pop(0), by_id)
            self.bus.deliver(self.now)
            for a in agents:
                if a.tick is None and self.now >= a.dead_until:
                    self.boot(a)
                    self.bus.rejoin(a.me.id)
            running = [a.me.id for a in agents if a.tick is not None]
            for a in agents:
                if a.tick is not None:
                    self.step(a, period, running)
            self.advance(vehicles, period)
        for a in agents:
            if a.worker is not None:
                a.worker.close()

    def step(self, a: _Agent, period: float, running: Sequence[str]) -> None:
        """One tick of one agent, its outputs performed as the process shell performs them."""
        now, me = self.now, a.me.id
        link_up = now >= a.link_down_until
        if link_up:
            a.last_pos, a.last_pos_t = _position(a.vehicle, a.me.sysid), now
            if now >= a.hb_down_until and now - a.last_hb_t >= HEARTBEAT_PERIOD_S:
                a.last_hb_t = now
        assert a.tick is not None
        out = a.tick.step(TickInputs(
            now_s=now, wall_s=now, dt_s=period, skipped_before=0, lateness_s=0.0,
            position=a.last_pos, position_age_s=now - a.last_pos_t,
            heartbeat=_Heartbeat(a.vehicle.armed, "GUIDED" if a.vehicle.mode == Mode.GUIDED
                                 else a.vehicle.mode.name),
            heartbeat_age_s=now - a.last_hb_t, guided=a.vehicle.mode == Mode.GUIDED,
            neighbours=self.bus.view(me, now), alive=self.bus.alive(me, running, now),
            learner=a.learner))
        a.learner = None
        a.records.extend((kind, now, fields) for kind, fields in out.log)
        w = a.worker
        if w is not None and out.poll_learner_t_s is not None:
            for cmd in out.learner:
                w.apply(cmd)
            if out.sample is not None:
                w.submit(*out.sample)
            a.learner = w.results(out.poll_learner_t_s)
        a.records.extend(("gain", now, ev.run_log_fields()) for ev in out.gain_events)
        if out.telemetry_log is not None:  # with the shell's fields (no I/O here: 0)
            a.records.append(("telemetry", now, {
                **out.telemetry_log, "exec_ms": 0.0, "heartbeat_requests": 0,
                **learner_counters(w.snapshot() if w is not None else {}),
                "log_write_errors": 0, "overruns": 0, "skipped": 0, "setpoints_refused": 0}))
        if out.setpoint is not None and link_up:
            n, e, up = out.setpoint
            a.vehicle.set_position_target(Frame.LOCAL_NED, ACCEL_ONLY, (0.0, 0.0, 0.0),
                                          (0.0, 0.0, 0.0), (n, e, -up), 0.0, 0.0)
        if out.state is not None:
            s = out.state
            a.seq += 1
            self.bus.publish(now, _Message(me, a.seq, State(
                Role(s.role), s.zeta, s.hops_to_leader, s.altitude_m, s.vz_mps)))
        if out.stop is not None:
            a.records.append(("land", now, {"reason": out.stop}))
            a.vehicle.land()
            self.kill(a, math.inf)


if __name__ == "__main__":
    import sys

    from sitl_mock.simcli import main

    sys.exit(main(prog="python -m sitl_mock.swarmsim"))
