"""The swarm on simulated time: the agents' own ticks against the mock's vehicles, in one process.

Each agent is built exactly as its process builds it once airborne
(:class:`swarm_service.agent.setup.FlightBuilder`: controller, vehicle model, lag
identification, failsafe, plausibility filter, learner, guard, gain store in a temporary
folder) and stepped by :meth:`swarm_service.agent.tick.Tick.step` every control period; its
learner runs in line (:class:`~swarm_service.agent.learning.InlineLearnerWorker`: a step's
compute time is zero on this clock, so no update is late).  Its vehicle is a
:class:`sitl_mock.vehicle.Vehicle` (the vertical channel of ArduCopter's AC_PosControl, the
mock's sensor noise) stepped at ``physics_hz``; the vertical limits the agent flies within are
read from that vehicle's parameters by the agent's own autopilot profile.  States published by
a tick reach the other agents at the next tick (one period of bus latency, no loss).

What it does not exercise (yet, issue #16): MAVLink bytes (the tick's setpoint goes to the
vehicle as a call, its telemetry comes back as values), the Zenoh bus and its codec, the
failsafes' link and liveliness inputs (always healthy), take-off (the vehicles take off in
GUIDED before the agents start).  Use it for what it is fast at: many seeded flights of the
control and learning code on the mock's plant, e.g. ``python -m sitl_mock.swarmsim --seeds 8``
(about 10x real time per flight on one core of a 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_mock.params import ParamStore
from sitl_mock.vehicle import Frame, Mode, Result, Vehicle
from swarm_service import config as swarm_config
from swarm_service.agent.controller import VerticalState
from swarm_service.agent.envelope import VerticalEnvelope
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import InlineLearnerWorker, LearnerResults, LearnerWorker
from swarm_service.agent.setup import FlightBuilder
from swarm_service.agent.tick import Tick, TickInputs
from swarm_service.bus.codec import Role, State
from swarm_service.config import AgentConfig, SwarmConfig
from swarm_service.errors import ConfigError
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED
from swarm_service.mavlink.telemetry import LocalPosition

ACCEL_ONLY = 3135
"""SET_POSITION_TARGET_LOCAL_NED type_mask of the agent's acceleration-only target."""
SETTLE_S = 10.0
"""Seconds after the agents start that the formation RMS leaves out (their first approach)."""
CLIMB_S = 15.0
"""Seconds the vehicles climb to their start altitude before the agents start."""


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
    tick: Tick
    worker: LearnerWorker | None
    records: list[tuple[str, float, dict[str, Any]]] = field(default_factory=list)
    learner: LearnerResults | None = None
    seq: int = 0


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
    the vehicle's parameters instead of PARAM_VALUE replies)."""
    ap = ARDUCOPTER_GUIDED.read_limits(lambda n: params.get(n) if n in params else None)
    lim = cfg.limits
    return VerticalEnvelope(
        accel_up_mps2=min(lim.accel_up_mps2, ap.accel_up_mps2),
        accel_down_mps2=min(lim.accel_down_mps2, ap.accel_down_mps2),
        min_altitude_m=lim.min_altitude_m, max_altitude_m=lim.max_altitude_m,
        climb_max_mps=min(lim.max_climb_mps, ap.climb_max_mps),
        descent_max_mps=min(lim.max_descent_mps, ap.descent_max_mps),
        jerk_mps3=ap.jerk_mps3, margin_m=lim.envelope_margin_m)


@dataclass(frozen=True)
class ParamChange:
    """A vehicle parameter set in flight (a SIM_* fault, a tuning change), as a ground station
    would set it."""

    t_s: float
    """Seconds into the formation flight."""
    agent: str
    name: str
    value: float


def simulate(cfg: SwarmConfig, seed: int, duration_s: float, physics_hz: float = 400.0,
             params: Mapping[str, Mapping[str, float]] | None = None,
             changes: Sequence[ParamChange] = ()) -> dict[str, Any]:
    """Fly ``cfg``'s swarm for ``duration_s`` of formation flight; the per-follower summary.

    ``seed`` seeds every vehicle's sensor noise and physics (instance i: ``(seed, i)``); the
    agents' own seeds (exploration) come from their ids as in flight.  ``params``: per agent
    id, vehicle parameters set before take-off; ``changes``: parameters set in flight.  Same
    arguments, same result.
    """
    params = params or {}
    unknown = ({*params} | {c.agent for c in changes}) - {a.id for a in cfg.agents}
    if unknown:
        raise ValueError(f"no such agent: {', '.join(sorted(unknown))}")
    sim = _Sim(cfg, 1.0 / physics_hz)
    vehicles = sim.take_off(seed, params)
    with tempfile.TemporaryDirectory(prefix="swarmsim-") as tmp:
        agents = sim.start_agents(vehicles, Path(tmp))
        t0 = sim.now
        sim.fly(agents, duration_s, sorted(changes, key=lambda c: c.t_s))
    return {"seed": seed, "duration_s": duration_s,
            "followers": {a.me.id: _summary(a, t0) for a in agents if a.me.role != "leader"}}


class _Sim:
    """The simulated clock and the three phases of a flight: take-off, the agents' start,
    formation flight."""

    def __init__(self, cfg: SwarmConfig, physics_dt: float) -> None:
        self.cfg, self.physics_dt = cfg, physics_dt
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
        """Each agent's flight as its process builds it once airborne (gain store in
        ``state_dir``), its run-log records kept in memory."""
        agents = []
        for me, v in zip(self.cfg.agents, vehicles, strict=True):
            recs: list[tuple[str, float, dict[str, Any]]] = []

            def write(kind: str, _recs: list = recs, **fields: Any) -> None:
                _recs.append((kind, self.now, fields))

            builder = FlightBuilder(self.cfg, me, GainStore(state_dir / me.id, me.id),
                                    self.clock, lambda s: None, write,
                                    worker_class=InlineLearnerWorker)
            pos = _position(v, me.sysid)
            tick, worker = builder.build(VerticalState(pos.altitude_m, pos.climb_rate_mps),
                                         _envelope(self.cfg, v.params),
                                         (pos.north_m, pos.east_m))
            agents.append(_Agent(me, v, tick, worker, recs))
        return agents

    def fly(self, agents: Sequence[_Agent], duration_s: float,
            pending: list[ParamChange]) -> None:
        """Tick every agent each period (the states one publishes reach the others at the
        next tick), apply the parameter changes when due, step the vehicles in between."""
        t0, period = self.now, self.cfg.timing.period_s
        latest: dict[str, tuple[_Message, float]] = {}
        alive = frozenset(a.me.id for a in agents)
        by_id = {a.me.id: a for a in agents}
        vehicles = [a.vehicle for a in agents]
        for _ in range(round(duration_s / period)):
            while pending and self.now - t0 >= pending[0].t_s:
                c = pending.pop(0)
                by_id[c.agent].vehicle.params.set(c.name, c.value)
            published: dict[str, tuple[_Message, float]] = {}
            for a in agents:
                published.update(_step(a, self.now, period, latest, alive))
            latest.update(published)
            self.advance(vehicles, period)
        for a in agents:
            if a.worker is not None:
                a.worker.close()


def _step(a: _Agent, now: float, period: float, latest: dict[str, tuple[_Message, float]],
          alive: frozenset[str]) -> dict[str, tuple[_Message, float]]:
    """One tick of one agent, its outputs performed as the process shell performs them."""
    neighbours = {s: (m, now - t) for s, (m, t) in latest.items() if s != a.me.id}
    out = a.tick.step(TickInputs(
        now_s=now, wall_s=now, dt_s=period, skipped_before=0, lateness_s=0.0,
        position=_position(a.vehicle, a.me.sysid), position_age_s=0.0,
        heartbeat=_Heartbeat(a.vehicle.armed, "GUIDED"), heartbeat_age_s=0.0,
        guided=a.vehicle.mode == Mode.GUIDED, neighbours=neighbours, alive=alive,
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
    if out.telemetry_log is not None:
        a.records.append(("telemetry", now, out.telemetry_log))
    if out.setpoint is not None:
        n, e, up = out.setpoint
        a.vehicle.set_position_target(Frame.LOCAL_NED, ACCEL_ONLY, (0.0, 0.0, 0.0),
                                      (0.0, 0.0, 0.0), (n, e, -up), 0.0, 0.0)
    if out.state is None:
        return {}
    s = out.state
    a.seq += 1
    return {a.me.id: (_Message(a.me.id, a.seq, State(Role(s.role), s.zeta, s.hops_to_leader,
                                                     s.altitude_m, s.vz_mps)), now)}


def _summary(a: _Agent, t0: float) -> dict[str, Any]:
    lag = next((f for kind, _, f in a.records if kind == "lag_identified"), None)
    return {
        "plant_changes": [round(t - t0, 2) for kind, t, _ in a.records if kind == "plant_change"],
        **_gain_figures([f for kind, _, f in a.records if kind == "gain"]),
        **_formation_figures([f for kind, t, f in a.records
                              if kind == "telemetry" and t - t0 >= SETTLE_S]),
        "lag_s": lag["tau_s"] if lag else None,
    }


def _gain_figures(gains: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Updates accepted, the first one's time, rejections by reason, the gain flown last."""
    accepted = [g for g in gains if g["accepted"]]
    rejected: dict[str, int] = {}
    for g in gains:
        if not g["accepted"]:
            rejected[g["reason"]] = rejected.get(g["reason"], 0) + 1
    flown = [g["new_K"] for g in accepted] or [g["old_K"] for g in gains[:1]] or [[]]
    K = flown[-1]
    return {"updates_accepted": len(accepted),
            "first_update_s": round(accepted[0]["t_s"], 2) if accepted else None,
            "rejected": dict(sorted(rejected.items())), "K": [round(k, 4) for k in K]}


def _formation_figures(tel: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Formation RMS [cm] and the lowest altitude [m] over the telemetry records given."""
    if not tel:
        return {"formation_rms_cm": None, "lowest_altitude_m": None}
    err = [f["formation_error_m"] for f in tel]
    return {"formation_rms_cm": round(100 * math.sqrt(sum(e * e for e in err) / len(err)), 3),
            "lowest_altitude_m": round(min(f["altitude_m"] for f in tel), 3)}


def _one(args: tuple[str, int, float, dict[str, dict[str, float]], list[ParamChange]]
         ) -> dict[str, Any]:
    path, seed, duration, params, changes = args
    return simulate(swarm_config.load(path), seed, duration, params=params, changes=changes)


def parse_assignment(text: str) -> tuple[str, str, float]:
    """``AGENT.NAME=VALUE`` (e.g. ``f1.PSC_ACCZ_I=0``) as ``(agent, name, value)``."""
    target, sep, value = text.partition("=")
    agent, dot, name = target.partition(".")
    if not (sep and dot and agent and name):
        raise ValueError(f"{text!r}: expected AGENT.NAME=VALUE")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{text!r}: the value must be finite")
    return agent, name, v


def parse_change(text: str) -> ParamChange:
    """``T:AGENT.NAME=VALUE``: set the parameter ``T`` seconds into the formation flight."""
    t, sep, rest = text.partition(":")
    if not sep:
        raise ValueError(f"{text!r}: expected T:AGENT.NAME=VALUE")
    t_s = float(t)
    if not (math.isfinite(t_s) and t_s >= 0):
        raise ValueError(f"{text!r}: the time must be >= 0 s")
    return ParamChange(t_s, *parse_assignment(rest))


def distribution(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per follower: how many flights learned (>= 1 accepted update), and the median and
    range of the first-update time and the formation RMS."""
    out: dict[str, Any] = {}
    for fid in runs[0]["followers"]:
        rs = [r["followers"][fid] for r in runs]
        firsts = [r["first_update_s"] for r in rs if r["first_update_s"] is not None]
        rms = [r["formation_rms_cm"] for r in rs if r["formation_rms_cm"] is not None]
        out[fid] = {
            "learned": f"{sum(r['updates_accepted'] > 0 for r in rs)}/{len(rs)}",
            "first_update_s": [min(firsts), statistics.median(firsts), max(firsts)]
            if firsts else None,
            "formation_rms_cm": [min(rms), statistics.median(rms), max(rms)] if rms else None,
        }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sitl_mock.swarmsim",
        description="Fly a swarm config on simulated time against the mock's vehicles (the "
                    "agents' own ticks and learners, no MAVLink or Zenoh) and print each "
                    "follower's learning and formation figures, one JSON line per seed.")
    p.add_argument("--config", default="deploy/swarm.toml", help="the swarm config (TOML)")
    p.add_argument("--duration", type=float, default=90.0,
                   help="seconds of formation flight (default 90)")
    p.add_argument("--seed", type=int, default=1, help="first vehicle seed (default 1)")
    p.add_argument("--seeds", type=int, default=1, help="number of seeded flights")
    p.add_argument("--jobs", type=int, default=0, help="processes (default: the cores)")
    p.add_argument("--set", action="append", default=[], metavar="AGENT.NAME=VALUE",
                   help="a vehicle parameter before take-off, e.g. f1.PSC_ACCZ_I=0")
    p.add_argument("--at", action="append", default=[], metavar="T:AGENT.NAME=VALUE",
                   help="a vehicle parameter set T s into the formation flight, e.g. "
                        "35:f1.SIM_MASS_PCT=-30")
    a = p.parse_args(argv)
    if not (a.duration > 0 and a.seeds >= 1):
        p.error("--duration must be > 0 and --seeds >= 1")
    try:
        params: dict[str, dict[str, float]] = {}
        for text in a.set:
            agent, name, value = parse_assignment(text)
            params.setdefault(agent, {})[name] = value
        changes = [parse_change(text) for text in a.at]
    except ValueError as e:
        p.error(str(e))
    try:
        cfg = swarm_config.load(a.config)
    except (OSError, ConfigError) as e:
        print(f"swarmsim: {e}", file=sys.stderr)
        return 2
    unknown = ({*params} | {c.agent for c in changes}) - {ag.id for ag in cfg.agents}
    if unknown:
        p.error(f"no such agent in {a.config}: {', '.join(sorted(unknown))}")
    jobs = [(a.config, s, a.duration, params, changes)
            for s in range(a.seed, a.seed + a.seeds)]
    if a.seeds == 1:
        runs = [_one(jobs[0])]
    else:
        with ProcessPoolExecutor(a.jobs or None) as ex:
            runs = list(ex.map(_one, jobs))
    for r in runs:
        print(json.dumps(r, sort_keys=True))
    if len(runs) > 1:
        print(json.dumps({"distribution": distribution(runs)}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
