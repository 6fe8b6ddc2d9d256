"""The agent's pure tick, driven on a fake clock with fake inputs: every branch of
:meth:`swarm_service.agent.tick.Tick.step` (no sockets, no threads, no sleeps)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from swarm_service import config
from swarm_service.agent.controller import VerticalState
from swarm_service.agent.failsafe import ACTIONS, Mode
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import GainEvent, LearnerCounters, LearnerResults, Notice
from swarm_service.agent.setup import FlightBuilder
from swarm_service.agent.tick import Tick, TickInputs, TickOutputs
from swarm_service.bus.telemetry import TELEMETRY_FIELDS, parse_telemetry
from swarm_service.ops.demo import demo_config

PERIOD = 0.05


@dataclass(frozen=True)
class Pos:
    altitude_m: float = 2.0
    climb_rate_mps: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    v_north_mps: float = 0.0
    v_east_mps: float = 0.0


@dataclass(frozen=True)
class Hb:
    armed: bool = True
    mode_name: str = "GUIDED"


@dataclass(frozen=True)
class Body:
    role: str
    zeta: tuple[float, ...]
    hops_to_leader: int | None
    altitude_m: float
    vz_mps: float


@dataclass(frozen=True)
class Msg:
    sender: str
    seq: int
    body: Body


class Sim:
    """One agent's tick on a fake clock; ``leader_alt`` None: no leader state on the bus."""

    def __init__(self, tmp_path: Path, agent: str = "f1", learner: str = "rls",
                 **tick_kw: float) -> None:
        p = tmp_path / "swarm.toml"
        p.write_text(demo_config(3, 21000, [31001, 31002, 31003], tmp_path / "state",
                                 learner, PERIOD))
        self.cfg = config.load(p)
        self.me = self.cfg.agent(agent)
        self.now = 100.0
        self.k = 0
        self.records: list[tuple[str, dict]] = []
        self.said: list[str] = []
        b = FlightBuilder(self.cfg, self.me, GainStore(tmp_path / "state" / agent, agent),
                          lambda: self.now, self.said.append,
                          lambda kind, **f: self.records.append((kind, f)))
        lim = self.cfg.limits
        from swarm_service.agent.envelope import VerticalEnvelope

        env = VerticalEnvelope(lim.accel_up_mps2, lim.accel_down_mps2, lim.min_altitude_m,
                               lim.max_altitude_m, climb_max_mps=lim.max_climb_mps,
                               descent_max_mps=lim.max_descent_mps,
                               margin_m=lim.envelope_margin_m)
        self.tick: Tick
        self.tick, self.worker = b.build(VerticalState(2.0 + self.me.offset_m, 0.0), env,
                                         (0.0, 0.0), **tick_kw)
        self.pos: Pos | None = Pos(altitude_m=2.0 + self.me.offset_m)
        self.pos_age = 0.01
        self.hb: Hb | None = Hb()
        self.hb_age = 0.2
        self.guided = True
        self.leader_alt: float | None = 2.0
        self.seq = 0
        self.alive = frozenset({"leader", "f1", "f2"})

    def inputs(self, **kw: object) -> TickInputs:
        nbs = {}
        if self.leader_alt is not None:
            self.seq += 1
            nbs["leader"] = (Msg("leader", self.seq, Body(
                "leader", (self.leader_alt, 0.0), 0, self.leader_alt, 0.0)), 0.02)
        inp = TickInputs(now_s=self.now, wall_s=1.7e9 + self.now, dt_s=PERIOD,
                         skipped_before=0, lateness_s=0.0, position=self.pos,
                         position_age_s=self.pos_age, heartbeat=self.hb,
                         heartbeat_age_s=self.hb_age, guided=self.guided, neighbours=nbs,
                         alive=self.alive)
        return replace(inp, **kw)  # type: ignore[arg-type]

    def step(self, **kw: object) -> TickOutputs:
        out = self.tick.step(self.inputs(**kw))
        self.k += 1
        self.now = 100.0 + self.k * PERIOD  # no drift from repeated sums
        return out

    def run(self, seconds: float, **kw: object) -> list[TickOutputs]:
        return [self.step(**kw) for _ in range(round(seconds / PERIOD))]


def kinds(outs: list[TickOutputs] | TickOutputs) -> list[str]:
    outs = outs if isinstance(outs, list) else [outs]
    return [k for o in outs for k, _ in o.log]


# ------------------------------------------------------------------ the failsafe table


def test_every_failsafe_mode_has_a_row_of_actions():
    assert set(ACTIONS) == set(Mode)
    for mode in Mode:
        assert mode.flying == ACTIONS[mode].commands == mode.actions.commands
    assert [m for m in Mode if m.actions.lands] == [Mode.LEADER_LAND]
    assert [m for m in Mode if m.actions.learns] == [Mode.NOMINAL]
    assert [m for m in Mode if not m.actions.leader_publishes] == [Mode.LINK_LOST]


# ------------------------------------------------------------------ nominal flight


def test_a_healthy_follower_commands_publishes_and_beats_once_a_second(tmp_path):
    s = Sim(tmp_path)
    first = s.step()
    assert first.setpoint is not None and all(np.isfinite(first.setpoint))
    assert first.heartbeat and not first.request_heartbeat and first.stop is None
    assert first.state is not None and first.state.role == "follower"
    assert first.state.hops_to_leader == 1
    assert first.poll_learner_t_s == pytest.approx(0.0)
    later = s.run(0.95)
    assert not any(o.heartbeat for o in later)
    assert s.step().heartbeat  # 1 s after the first
    assert s.tick.failsafe.mode == Mode.NOMINAL


def test_a_leader_publishes_its_own_state_with_no_hops(tmp_path):
    s = Sim(tmp_path, agent="leader")
    s.leader_alt = None
    out = s.step()
    assert out.setpoint is not None and out.state is not None
    assert out.state.role == "leader" and out.state.hops_to_leader == 0
    assert out.poll_learner_t_s is None and out.sample is None  # no learner on the leader


def test_the_horizontal_hold_pulls_back_to_the_hold_point(tmp_path):
    s = Sim(tmp_path)
    s.pos = replace(s.pos, north_m=1.0, east_m=-1.0)
    a_n, a_e, _ = s.step().setpoint
    assert a_n < 0 < a_e


# ------------------------------------------------------------------ the link


def test_a_lost_link_withholds_setpoints_and_heartbeats_until_a_fresh_heartbeat(tmp_path):
    s = Sim(tmp_path)
    s.run(0.5)
    s.pos_age = 2.0  # no position for 2 s (> link_lost_s)
    lost = s.step()
    assert lost.setpoint is None and not lost.heartbeat
    assert ("link", {"healthy": False, "position_age_s": 2.0, "heartbeat_age_s": 0.2}) in lost.log
    assert any("autopilot link lost" in line for line in lost.progress)
    assert lost.notes == ["link lost"] and s.tick.failsafe.mode == Mode.LINK_LOST
    assert lost.state is not None  # a follower's estimate is still its estimate
    s.pos_age, s.hb_age = 0.01, 0.01  # back, with a HEARTBEAT received after the loss
    back = s.run(1.5)
    modes = [(k, f["mode"]) for o in back for k, f in o.log if k == "failsafe"]
    assert modes == [("failsafe", "OVERRIDE"), ("failsafe", "NOMINAL")]
    assert "resume_control" in kinds(back) and s.tick.link_recoveries == 1
    assert back[-1].setpoint is not None and back[0].notes == ["link ok"]


def test_overdue_heartbeats_on_a_fresh_position_are_asked_for_once_a_second(tmp_path):
    s = Sim(tmp_path)
    s.hb_age = 3.0  # over half heartbeat_lost_s (5 s), position fresh: a lossy link
    outs = s.run(1.5)
    asked = [i for i, o in enumerate(outs) if o.request_heartbeat]
    assert asked == [0, 20]
    assert all(o.setpoint is not None for o in outs)  # still healthy


def test_a_land_command_stops_the_flight_and_names_its_sender(tmp_path):
    s = Sim(tmp_path)
    s.step()
    out = s.step(commands=[("ops", "status"), ("ops", "land")])
    assert out.stop == "land command from ops" and out.setpoint is None and out.state is None
    assert out.progress == ["f1: land requested by ops"]


def test_a_vehicle_disarmed_under_us_ends_the_flight(tmp_path):
    s = Sim(tmp_path)
    s.step()
    s.hb = Hb(armed=False, mode_name="LAND")
    out = s.step()
    assert out.stop == "vehicle disarmed" and out.setpoint is None
    assert "disarmed (mode LAND)" in out.progress[0]


def test_no_position_yet_is_a_tick_that_does_nothing(tmp_path):
    s = Sim(tmp_path)
    s.pos = None
    out = s.step()
    assert out.setpoint is None and out.state is None and out.stop is None


# ------------------------------------------------------------------ failsafe modes


def test_an_override_is_passive_but_keeps_the_observer_running(tmp_path):
    s = Sim(tmp_path)
    s.run(0.5)
    s.guided = False  # a pilot took the vehicle
    s.leader_alt = 3.0
    outs = s.run(2.0)
    assert s.tick.failsafe.mode == Mode.OVERRIDE
    assert all(o.setpoint is None and o.sample is None for o in outs)
    assert all(o.state is not None for o in outs)
    assert s.tick.follower.zeta[0] > 2.2  # tracking the leader's new altitude


def test_a_leader_in_override_publishes_its_measured_state_and_in_link_lost_nothing(tmp_path):
    s = Sim(tmp_path, agent="leader")
    s.leader_alt = None
    s.guided = False
    out = s.step()
    assert s.tick.failsafe.mode == Mode.OVERRIDE and out.setpoint is None
    assert out.state is not None and out.state.zeta == (2.0, 0.0)
    s.pos_age = 5.0
    out = s.step()
    assert s.tick.failsafe.mode == Mode.LINK_LOST and out.state is None


def test_a_lost_leader_is_held_then_landed_on(tmp_path):
    s = Sim(tmp_path)
    s.run(1.0)
    s.leader_alt = None  # no leader state from now on
    fs = s.cfg.failsafe
    outs = s.run(fs.leader_lost_s + 0.2)
    assert s.tick.failsafe.mode == Mode.LEADER_HOLD
    held = s.tick.follower.zeta.copy()
    outs = s.run(1.0)
    assert all(o.setpoint is not None and o.sample is None for o in outs)  # flies, no learning
    np.testing.assert_allclose(s.tick.follower.zeta, held)  # the formation point is held
    outs = s.run(fs.leader_land_s - fs.leader_lost_s)
    stops = [o for o in outs if o.stop is not None]
    assert stops and all(o.stop == "leader lost" and o.setpoint is None for o in stops)
    assert [f["mode"] for k, f in stops[0].log if k == "failsafe"] == ["LEADER_LAND"]


def test_a_leader_back_after_a_hold_restarts_the_observer_at_the_neighbours_estimate(tmp_path):
    s = Sim(tmp_path)
    s.run(1.0)
    s.leader_alt = None
    s.run(s.cfg.failsafe.leader_lost_s + 0.2)
    s.leader_alt = 4.0  # it moved while we held
    outs = s.run(s.cfg.failsafe.clear_s + 0.2)
    assert s.tick.failsafe.mode == Mode.NOMINAL
    assert ("failsafe", "NOMINAL") in [(k, f.get("mode")) for o in outs for k, f in o.log]
    assert s.tick.follower.zeta[0] == pytest.approx(4.0, abs=0.05)


def test_a_gone_leader_token_is_a_lost_leader(tmp_path):
    s = Sim(tmp_path)
    s.run(0.5)
    s.alive = frozenset({"f1", "f2"})
    s.step()
    assert s.tick.failsafe.mode == Mode.LEADER_HOLD and "leader" in s.tick.gone


# ------------------------------------------------------------------ lag identification


def test_lag_identification_withholds_samples_until_its_window_is_full(tmp_path):
    s = Sim(tmp_path)
    model = s.tick.model
    assert model.lag_id is not None and model.lag_source == "initial"
    window = s.cfg.estimator.identify_s
    # a vehicle whose vertical acceleration follows the command with a 0.2 s lag
    alt, v, a = 3.0, 0.0, 0.0
    outs: list[TickOutputs] = []
    for _ in range(round((4 * window + 2) / PERIOD)):
        s.pos = Pos(altitude_m=alt, climb_rate_mps=v)
        out = s.step()
        outs.append(out)
        a_cmd = out.setpoint[2]
        a += (a_cmd - a) * PERIOD / 0.2
        v += a * PERIOD
        alt += v * PERIOD
        if model.lag_id is None:
            break
    during = outs[:round(window / PERIOD) - 1]
    assert all(o.sample is None and o.poll_learner_t_s is not None for o in during)
    rec = next(f for o in outs for k, f in o.log if k == "lag_identified")
    if rec["fitted"]:
        assert model.lag_source == "identified" and model.lag_s == rec["tau_s"]
        assert any("vertical response identified" in line for line in outs[-1].progress)
    else:
        assert model.lag_source == "initial (not identifiable)"
    assert model.lag_id is None
    assert any(o.sample is not None for o in s.run(0.5))  # learning starts


def test_a_skipped_tick_is_a_gap_for_the_lag_identifier(tmp_path):
    s = Sim(tmp_path)
    fed = []
    lid = s.tick.model.lag_id
    lid.gap = lambda: fed.append("gap")  # type: ignore[method-assign]
    s.step(skipped_before=1)
    s.step(dt_s=3 * PERIOD)
    assert fed == ["gap", "gap"]


# ------------------------------------------------------------------ envelope episodes


def test_an_envelope_episode_is_reported_once_with_its_limits(tmp_path):
    s = Sim(tmp_path)
    lim = s.cfg.limits
    s.pos = Pos(altitude_m=lim.max_altitude_m + lim.envelope_margin_m + 0.3,
                climb_rate_mps=0.5)
    outs = s.run(0.5)
    eps = [f for o in outs for k, f in o.log if k == "envelope" and f["reason"] == "ceiling"]
    assert len(eps) == 1
    said = [line for o in outs for line in o.progress if "envelope: ceiling limit" in line]
    assert len(said) == 1 and f"{lim.max_altitude_m:g} m" in said[0]
    assert s.tick.envelope_counts()["envelope_episodes"]["ceiling"] == 1
    assert all(o.setpoint[2] < 0 for o in outs)  # down, whatever the formation says


# ------------------------------------------------------------------ learner results


def event(accepted: bool, K: list[float], reason: str = "accepted") -> GainEvent:
    return GainEvent(accepted=accepted, reason=reason, k_old=tuple(K), k_new=tuple(K),
                     theta=(0.0,), p_diag=(1.0,), compute_time_s=1e-3, t_s=1.0, samples=10)


def test_an_accepted_gain_is_flown_counted_and_handed_on(tmp_path):
    s = Sim(tmp_path)
    s.step()
    K = (s.tick.follower.K * 0.95).ravel().tolist()
    evs = (event(True, K), event(False, K, "late"))
    notice = Notice("gain_save_failed", "the accepted gain could not be saved", {"x": 1})
    out = s.step(learner=LearnerResults(evs, (notice,), LearnerCounters()))
    np.testing.assert_allclose(s.tick.follower.K.ravel(), K)
    assert out.gain_events == list(evs)
    assert s.tick.gain_events == {"accepted": 1, "rejected": 1}
    assert s.tick.last_update_t == pytest.approx(s.now - PERIOD)
    assert ("gain_save_failed", {"x": 1}) in out.log
    assert "f1: the accepted gain could not be saved" in out.progress


def test_a_frozen_learner_is_reported_once_and_its_restart_after(tmp_path):
    s = Sim(tmp_path)
    frozen = LearnerCounters(frozen=True, frozen_reason="rejections")
    outs = [s.step(learner=LearnerResults(counters=frozen)) for _ in range(3)]
    assert kinds(outs).count("learner_frozen") == 1
    assert any("learning frozen (rejections)" in line for line in outs[0].progress)
    err = replace(frozen, error="ValueError: boom")
    out = s.step(learner=LearnerResults(counters=err))  # an error is news, said again
    assert kinds(out).count("learner_frozen") == 1
    back = s.step(learner=LearnerResults(counters=LearnerCounters(relearns_total=1)))
    assert ("learner_restarted", {"relearns": 1, "after": "rejections"}) in back.log
    assert "restart 1" in back.progress[0]


def test_a_critic_restart_after_rejections_is_reported(tmp_path):
    s = Sim(tmp_path)
    c = LearnerCounters(critic_restarts=1, relearns_total=1)
    out = s.step(learner=LearnerResults(counters=c))
    assert ("learner_restarted", {"relearns": 1, "after": "rejections_in_a_row"}) in out.log
    assert not kinds(s.step(learner=LearnerResults(counters=c)))  # said once


def test_no_learner_results_is_no_learner_news(tmp_path):
    s = Sim(tmp_path)
    out = s.step()
    assert not out.gain_events and "learner_frozen" not in kinds(out)


# ------------------------------------------------------------------ rates


def test_the_run_log_and_the_bus_telemetry_each_keep_their_rate(tmp_path):
    s = Sim(tmp_path, log_hz=10.0, telemetry_hz=5.0)  # every 2nd and every 4th tick
    outs = s.run(1.0)
    logged = [i for i, o in enumerate(outs) if o.telemetry_log is not None]
    published = [i for i, o in enumerate(outs) if o.publish_telemetry]
    assert logged == list(range(1, 20, 2)) and published == list(range(3, 20, 4))
    rec = outs[1].telemetry_log
    assert rec["formation_error_m"] == pytest.approx(rec["altitude_m"] - rec["reference_m"])
    assert rec["lag_source"] == "initial" and len(rec["K"]) == s.tick.model.pr.n
    st = s.tick.status(s.now)
    assert st["failsafe"] == "NOMINAL" and st["healthy"] and "gain_rel_err" in st


# ------------------------------------------------------------------ the telemetry schema


class _Link:
    """The vehicle link as the shell's telemetry reads it: the Sim's HEARTBEAT and position."""

    def __init__(self, sim: Sim) -> None:
        self.sim = sim
        self.last_heartbeat, self.last_position = sim.hb, sim.pos

    def counters(self) -> dict[str, int]:
        return {"rx": 100}

    def heartbeat_age_s(self) -> float:
        return self.sim.hb_age

    def position_age_s(self) -> float:
        return self.sim.pos_age

    def rx_dropped(self) -> int:
        return 0


class _Bus:
    def __init__(self, alive: frozenset[str]) -> None:
        self._alive = alive

    def counters(self) -> Any:
        return SimpleNamespace(dropped_total=0)

    def alive(self) -> frozenset[str]:
        return self._alive


PASSED_THROUGH = frozenset({
    "envelope_clamps", "envelope_episodes", "formation_clamps", "large_signal_episodes",
    "implausible_leader_states", "implausible_states", "neighbour_quarantines",
    "quarantined_neighbours", "lag_s", "lag_source", "learner_relearns", "link_recoveries",
    "mavlink_dropped", "mavlink_rx", "mavlink_signing",
})
"""Fields the agent publishes beyond :data:`TELEMETRY_FIELDS`: no operator tool reads them,
``swarm monitor --json`` passes them through (see :mod:`swarm_service.bus.telemetry`).  A new
field goes in the schema (a tool reads it) or here (it is only passed through)."""
FOLLOWER_ONLY = frozenset({"input_gain", "disturbance_mps2"})
"""Passed through by followers only: their vehicle estimator's input gain and disturbance."""


def published_telemetry(tmp_path: Path, agent: str) -> dict[str, Any]:
    """Fly ``agent``'s tick 3 s on the fake clock and build the bus telemetry the shell sends
    when the tick says it is due (:meth:`Agent.telemetry`, the tick's fields included)."""
    from swarm_service.agent.runner import Agent, AgentOptions

    s = Sim(tmp_path, agent)
    outs = s.run(3.0)
    assert outs[-1].publish_telemetry or any(o.publish_telemetry for o in outs[-5:])
    shell = Agent(s.cfg, AgentOptions(agent, log_path=tmp_path / "run.jsonl",
                                      state_dir=tmp_path / "shell"), clock=lambda: s.now)
    shell.tick, shell.worker = s.tick, s.worker
    shell.loop.stats.ticks = len(outs)
    shell.loop.stats.exec_s.extend([0.002] * len(outs))
    return shell.telemetry(_Link(s), _Bus(s.alive), s.now)  # type: ignore[arg-type]


@pytest.mark.parametrize("agent", ["leader", "f1"])
def test_published_telemetry_has_the_schemas_fields_with_the_schemas_kinds(tmp_path, agent):
    tel = published_telemetry(tmp_path, agent)
    schema = {f.name: f for f in TELEMETRY_FIELDS}
    followers_only = {"K", "gain_rel_err", "formation_error_raw_leader_m"}
    expected = set(schema) | PASSED_THROUGH
    if agent == "leader":
        expected -= followers_only
        assert followers_only <= {n for n, f in schema.items() if f.optional}
    else:
        expected |= FOLLOWER_ONLY
    assert sorted(set(tel) - expected) == [], "published but in neither the schema nor the list"
    assert sorted(expected - set(tel)) == [], "in the schema but not published"
    clean, bad = parse_telemetry(tel)
    assert bad == [], {n: tel[n] for n in bad}
    assert set(clean) == set(schema) & set(tel)


class _Reads(dict):  # type: ignore[type-arg]
    """A dict that notes every key looked up in it."""

    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        self.read: set[str] = set()

    def __getitem__(self, k: str) -> Any:
        self.read.add(k)
        return super().__getitem__(k)

    def get(self, k: str, default: Any = None) -> Any:
        self.read.add(k)
        return super().get(k, default)

    def __contains__(self, k: object) -> bool:
        self.read.add(str(k))
        return super().__contains__(k)


@pytest.mark.parametrize("agent", ["leader", "f1"])
def test_the_monitor_and_its_metrics_read_only_schema_fields_the_agent_sends(tmp_path, agent):
    """What ``swarm monitor`` shows and exports comes from the schema's fields of a real
    tick's telemetry: a name it looks up that the schema does not have would stay blank."""
    from swarm_service.ops.fleet import AgentRow
    from swarm_service.ops.metrics import SwarmMetrics
    from swarm_service.ops.monitor import render_table

    tel = published_telemetry(tmp_path, agent)
    row = AgentRow(agent)
    assert row.apply_telemetry(tel, 10.0) == []
    row.values = _Reads(row.values)
    render_table([row], now=10.5)
    SwarmMetrics([agent]).observe(row)
    schema = {f.name for f in TELEMETRY_FIELDS}
    assert row.values.read - schema == set()
    assert {"altitude_m", "formation_error_m", "healthy", "tick_p99_ms"} <= row.values.read
