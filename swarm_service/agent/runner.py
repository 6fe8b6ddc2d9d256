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

import logging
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

from swarm_service.agent.controller import VerticalState
from swarm_service.agent.design import (  # noqa: F401  (re-exported: the builders' old home)
    INITIAL_LAG_S,
    K0_DESIGN_LAG_S,
    MAX_ERROR_M,
    build_estimator,
    build_plant_monitor,
    build_problem,
    initial_gain,
    make_learner,
    model_with_input_gain,
    nominal_lag_s,
)
from swarm_service.agent.envelope import VerticalEnvelope
from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.learning import LearnerResults, LearnerWorker, learner_counters
from swarm_service.agent.loop import FixedRateLoop, TickInfo
from swarm_service.agent.ports import Clock, SwarmPort, VehiclePort
from swarm_service.agent.readiness import notify_ready
from swarm_service.agent.runlog import RunLog
from swarm_service.agent.setup import FlightBuilder
from swarm_service.agent.tick import Tick, TickInputs, TickOutputs
from swarm_service.config import AgentConfig, SwarmConfig, state_sources
from swarm_service.errors import SwarmError
from swarm_service.mavlink.errors import SetpointError

Progress = Callable[[str], None]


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


def read_autopilot_limits(link: VehiclePort, cfg: SwarmConfig,
                          me: AgentConfig, write: Callable[..., None],
                          progress: Progress) -> tuple[Any, VerticalEnvelope]:
    """Read what the autopilot enforces on a vertical acceleration target
    (the link's autopilot profile), build the envelope every command passes
    through from it and the config, and say once what could not be read or is unsafe:
    GUID_TIMEOUT / COM_OF_LOSS_T above 1 s, an autopilot fence below our ceiling, a GCS
    failsafe that does not count our HEARTBEAT.  Returns (the limits, the envelope)."""
    lim = cfg.limits
    ap = link.profile.read_limits(lambda n: link.read_param(n, timeout_s=0.5, attempts=2))
    write("autopilot_limits", source=ap.source, jerk_mps3=ap.jerk_mps3,
                   accel_up_mps2=ap.accel_up_mps2, accel_down_mps2=ap.accel_down_mps2,
                   climb_max_mps=ap.climb_max_mps, descent_max_mps=ap.descent_max_mps,
                   setpoint_timeout_s=ap.setpoint_timeout_s,
                   fence_alt_max_m=ap.fence_alt_max_m, gcs_failsafe=ap.gcs_failsafe,
                   gcs_sysid=ap.gcs_sysid, missing=list(ap.missing))
    if ap.source == "fallback":
        progress(f"{me.id}: warning: the autopilot's vertical limits could not be "
                      f"read; flying on conservative ones (jerk {ap.jerk_mps3:g} m/s³, "
                      f"±{ap.accel_up_mps2:g} m/s², climb {ap.climb_max_mps:g} / descent "
                      f"{ap.descent_max_mps:g} m/s)")
    name = link.profile.setpoint_timeout_param
    v = ap.setpoint_timeout_s
    write("autopilot_param", name=name, value=v)
    if v is not None and v > 1.0:
        progress(f"{me.id}: warning: {name} is {v:g} s; if this link dies the "
                      f"vehicle flies its last acceleration target for that long "
                      "(1 s is recommended for swarms)")
    ceiling = lim.max_altitude_m
    if ap.fence_alt_max_m is not None and ap.fence_alt_max_m < ceiling + lim.envelope_margin_m:
        ceiling = max(ap.fence_alt_max_m - lim.envelope_margin_m, lim.min_altitude_m + 0.1)
        progress(f"{me.id}: the autopilot's fence (FENCE_ALT_MAX "
                      f"{ap.fence_alt_max_m:g} m) is below limits.max_altitude_m "
                      f"{lim.max_altitude_m:g} m + margin: flying below {ceiling:g} m")
    if ap.gcs_failsafe and ap.gcs_sysid is not None and ap.gcs_sysid != me.sysid:
        progress(f"{me.id}: note: the GCS failsafe (FS_GCS_ENABLE) counts HEARTBEATs "
                      f"from system {ap.gcs_sysid} (MAV_GCS_SYSID) only, not this agent's "
                      f"(system {me.sysid}): it does not notice this agent dying")
    return ap, envelope_within(cfg, ap, ceiling)


def envelope_within(cfg: SwarmConfig, ap: Any, ceiling_m: float) -> VerticalEnvelope:
    """The envelope every command passes through: the swarm's limits within the autopilot's
    (``ap``: what its profile read), below ``ceiling_m``."""
    lim = cfg.limits
    return VerticalEnvelope(
        accel_up_mps2=min(lim.accel_up_mps2, ap.accel_up_mps2),
        accel_down_mps2=min(lim.accel_down_mps2, ap.accel_down_mps2),
        min_altitude_m=lim.min_altitude_m, max_altitude_m=ceiling_m,
        climb_max_mps=min(lim.max_climb_mps, ap.climb_max_mps),
        descent_max_mps=min(lim.max_descent_mps, ap.descent_max_mps),
        jerk_mps3=ap.jerk_mps3, margin_m=lim.envelope_margin_m)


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
    land_reason: str = ""
    events: deque[str] = field(default_factory=lambda: deque(maxlen=20))


class Agent:
    """One drone's process shell; ``run()`` blocks until landed (or the link is gone).

    Each loop iteration drains the link, builds the :class:`~.tick.TickInputs`, calls
    :meth:`~.tick.Tick.step` and performs its outputs (:meth:`_perform`).
    """

    def __init__(self, cfg: SwarmConfig, opts: AgentOptions,
                 clock: Clock = time.monotonic, progress: Progress | None = None,
                 wall_clock: Clock = time.time, warn: Progress | None = None) -> None:
        self.cfg = cfg
        self.opts = opts
        self.me: AgentConfig = cfg.agent(opts.agent_id)
        self.clock = clock
        self.wall_clock = wall_clock
        self.progress = progress or (lambda s: None)
        base = opts.state_dir or Path(cfg.state_dir)
        self.state_dir = base / self.me.id
        self.log = RunLog(opts.log_path or (self.state_dir / "agent.jsonl"), self.me.id,
                          warn=warn or self.progress, clock=clock,
                          wall_clock=wall_clock)  # a full disk degrades, never stops
        self.store = GainStore(self.state_dir, self.me.id, wall_clock=wall_clock)
        self.health = Health()
        self.loop = FixedRateLoop(cfg.timing.period_s, clock, time.sleep)
        self._stop_requested = threading.Event()
        self.builder = FlightBuilder(cfg, self.me, self.store, clock, self.progress,
                                     self.log.write)
        self.tick: Tick | None = None
        """The flight's pure tick (built once airborne)."""
        self.worker: LearnerWorker | None = None
        self._learner: LearnerResults | None = None
        self.setpoints_sent = 0
        self.setpoints_refused = 0
        self._rate_hist: deque[tuple[float, int]] = deque(maxlen=11)
        self._last_reopen_s = -float("inf")
        self._sources = state_sources(cfg, self.me.id)
        lim = cfg.limits
        self.envelope = VerticalEnvelope(
            lim.accel_up_mps2, lim.accel_down_mps2, lim.min_altitude_m, lim.max_altitude_m,
            climb_max_mps=lim.max_climb_mps, descent_max_mps=lim.max_descent_mps,
            margin_m=lim.envelope_margin_m)
        """The vertical envelope (re-built from the autopilot's limits once they are read)."""
        self.ap_limits: Any = None
        self.hold = (0.0, 0.0)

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
                       offset_m=me.offset_m,
                       K_star=self.builder.model.K_star.ravel().tolist())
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
                self.ap_limits, self.envelope = read_autopilot_limits(
                    link, cfg, me, self.log.write, self.progress)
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
                self.prepare_flight(VerticalState(pos.altitude_m, pos.climb_rate_mps))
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

    def _airborne_already(self, link: VehiclePort) -> Any:
        """The current position if the vehicle is armed, in GUIDED and above the minimum
        altitude (re-read from fresh telemetry, never assumed), else None."""
        t_end = self.clock() + 3.0
        while link.last_position is None and self.clock() < t_end:
            link.poll(0.1)
        hb, pos = link.last_heartbeat, link.last_position
        if hb is None or pos is None or not hb.armed or not link.in_guided_mode():
            return None
        return pos if pos.altitude_m > self.cfg.limits.min_altitude_m else None

    def prepare_flight(self, meas: VerticalState) -> Tick:
        """Build the flight's tick (and learner worker) at ``meas``, airborne."""
        self.tick, self.worker = self.builder.build(
            meas, self.envelope, self.hold, log_hz=self.opts.log_hz,
            telemetry_hz=self.opts.telemetry_hz)
        return self.tick

    # ------------------------------------------------------------------ flight

    def _fly(self, link: VehiclePort, bus: SwarmPort) -> None:
        self._link, self._bus = link, bus
        try:
            self.loop.run(self._iterate)
        finally:  # per-tick timings for bench/ (one record per flight)
            self.log.write("timing", period_s=self.cfg.timing.period_s, **self.loop.stats.record(),
                           position_to_setpoint_s=[[round(a, 6), round(b, 7)] for a, b
                                                   in link.position_to_setpoint_s])

    def _iterate(self, info: TickInfo) -> None:
        """One loop iteration: drain the link, build the tick's inputs, step, perform."""
        link, bus, tick = self._link, self._bus, self.tick
        assert tick is not None
        now = info.start_s
        if not link.connected and now - self._last_reopen_s >= 2.0:
            self._reopen(link, now)
        link.drain()
        latest = {nb: got for nb in self._sources if (got := bus.latest(nb)) is not None}
        out = tick.step(TickInputs(
            now_s=now, wall_s=self.wall_clock(), dt_s=info.dt_s,
            skipped_before=info.skipped_before, lateness_s=info.lateness_s,
            position=link.last_position, position_age_s=link.position_age_s(),
            heartbeat=link.last_heartbeat, heartbeat_age_s=link.heartbeat_age_s(),
            guided=link.last_heartbeat is not None and link.in_guided_mode(),
            neighbours=latest, alive=bus.alive(),
            commands=[(c.sender, c.body.name.value) for c in bus.take_commands()],
            learner=self._learner))
        self._learner = None
        self._perform(out, link, bus, now)

    def _perform(self, out: TickOutputs, link: VehiclePort, bus: SwarmPort,
                 now: float) -> None:
        """Do what the tick decided, in the order the decisions were made."""
        me = self.me
        if out.request_heartbeat:
            link.request_heartbeat()
        self.health.events.extend(out.notes)
        for kind, fields in out.log:
            self.log.write(kind, **fields)
        for line in out.progress:
            self.progress(line)
        if out.stop is not None:
            self.request_stop(out.stop)
        self._learn(out)
        if out.setpoint is not None:
            try:
                if link.send_accel_setpoint(*out.setpoint):
                    self.setpoints_sent += 1
            except SetpointError as e:  # a non-finite command: never sent, never raised
                self.setpoints_refused += 1
                if self.setpoints_refused == 1:
                    self.progress(f"{me.id}: setpoint refused ({e}); the autopilot's "
                                  "GUID_TIMEOUT brakes if it persists")
        if out.heartbeat:
            link.send_heartbeat()
        self._publish(out, bus)
        if out.telemetry_log is not None:
            st = self.loop.stats
            self.log.write("telemetry", **out.telemetry_log,
                           exec_ms=st.exec_s[-1] * 1e3 if st.exec_s else 0.0,
                           heartbeat_requests=link.heartbeat_requests, **self._shell_counters())
        if out.publish_telemetry:
            try:
                bus.publish_telemetry(self.telemetry(link, bus, now))
            except SwarmError as e:
                self.health.events.append(f"telemetry not published: {e}")

    def _learn(self, out: TickOutputs) -> None:
        """The tick's learner commands, its sample, then the worker's results for the next
        tick (never waits: the worker runs in its own thread)."""
        w = self.worker
        if w is None or out.poll_learner_t_s is None:
            return
        for cmd in out.learner:
            w.apply(cmd)
        if out.sample is not None:
            w.submit(*out.sample)
        self._learner = w.results(out.poll_learner_t_s)

    def _publish(self, out: TickOutputs, bus: SwarmPort) -> None:
        from swarm_service.bus import Role, State

        try:
            if out.state is not None:
                s = out.state
                bus.publish_state(State(Role(s.role), s.zeta, s.hops_to_leader, s.altitude_m,
                                        s.vz_mps))
        except SwarmError as e:
            self.health.events.append(f"state not published: {e}")
        for ev in out.gain_events:
            self.log.write("gain", **ev.run_log_fields())
            try:
                bus.publish_gain_event(ev)
            except SwarmError as e:
                self.health.events.append(f"gain event not published: {e}")

    def _reopen(self, link: VehiclePort, now: float) -> None:
        """The transport closed (TCP reset, autopilot reboot): try to reopen it, briefly.

        A success only re-opens the byte stream and re-requests the streams; the failsafe
        still waits for a HEARTBEAT to re-read mode and arming before control resumes.
        """
        self._last_reopen_s = now
        try:
            hb = link.reconnect(1.0)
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

    def _worker_snapshot(self) -> dict[str, Any]:
        return self.worker.snapshot() if self.worker is not None else {}

    def _counters(self) -> dict[str, Any]:
        """The counters of a run-log telemetry record: the shell's and the tick's."""
        return {**self._shell_counters(),
                **(self.tick.counters() if self.tick is not None else {})}

    def _shell_counters(self) -> dict[str, Any]:
        st = self.loop.stats
        return {**learner_counters(self._worker_snapshot()),
                "log_write_errors": self.log.write_errors,
                "overruns": st.overruns, "skipped": st.skipped,
                "setpoints_refused": self.setpoints_refused}

    def telemetry(self, link: VehiclePort, bus: SwarmPort, now: float) -> dict[str, Any]:
        """The telemetry published on the bus: the loop's, the link's, the bus's, the
        learner's and the tick's fields."""
        st, tick = self.loop.stats, self.tick
        assert tick is not None
        hb, pos = link.last_heartbeat, link.last_position
        w = self._worker_snapshot()
        lc = link.counters()
        d: dict[str, Any] = {
            "role": self.me.role, "mode": hb.mode_name if hb else "?",
            "armed": bool(hb.armed) if hb else False,
            "altitude_m": pos.altitude_m if pos else 0.0,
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
            "learner_relearns": int(w.get("relearns", 0)),
            "learner_dropped_samples": int(w.get("dropped_samples", 0)),
            "neighbour_age_s": {k: round(v, 3) for k, v in tick.neighbour_ages.items()},
            "heartbeat_age_s": min(link.heartbeat_age_s(), 1e6),
            "position_age_s": min(link.position_age_s(), 1e6),
            "learner": self.cfg.learner.kind,
            "bus_dropped": bus.counters().dropped_total,
            "mavlink_dropped": link.rx_dropped(), "mavlink_rx": lc,
            "zenoh_alive": sorted(bus.alive()),
            **tick.status(now),
        }
        d["mavlink_signing"] = "sig_accepted" in lc
        if d["mavlink_signing"]:
            d["sig_rejected"] = {"unsigned": lc["sig_unsigned"], "bad": lc["sig_bad"],
                                 "replayed": lc["sig_replayed"],
                                 "stale": lc["sig_stale_new_stream"]}
            d["sig_ts_save_errors"] = lc["sig_ts_save_errors"]
        return d

    # ------------------------------------------------------------------ landing

    def _land(self, link: VehiclePort) -> None:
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


LOG_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)s %(message)s"
LOG_DATEFMT = "%Y-%m-%d %H:%M:%S"


class _FlightFirstHandler(logging.StreamHandler):
    """A stream handler that never interrupts the flight: on a full disk under ``swarm
    launch``'s ``agents/<id>.log`` a line is lost (the run log counts its own losses,
    ``log_write_errors``) instead of logging's "--- Logging error ---" traceback."""

    def handleError(self, record: logging.LogRecord) -> None:
        return


def progress_logger(stream: Any, agent_id: str) -> logging.Logger:
    """The agent's progress log: ``2026-12-17 18:59:01.123 INFO f1: ...`` lines on
    ``stream``.  A logger of its own, outside logging's process-wide tree (no global
    configuration, nothing propagates to the root logger)."""
    log = logging.Logger(f"swarm.agent.{agent_id}", logging.INFO)
    handler = _FlightFirstHandler(stream)
    handler.setFormatter(logging.Formatter(LOG_FORMAT, LOG_DATEFMT))
    log.addHandler(handler)
    return log


def run_agent(cfg: SwarmConfig, opts: AgentOptions) -> int:
    """Entry point used by the CLI; progress goes to stderr through :func:`progress_logger`
    (INFO; the run log's write problems as WARNING)."""
    log = progress_logger(sys.stderr, opts.agent_id)
    if opts.quiet:
        log.setLevel(logging.WARNING)
    agent = Agent(cfg, opts, progress=log.info, warn=log.warning)
    agent.install_signal_handlers()
    return agent.run()
