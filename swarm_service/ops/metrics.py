"""Prometheus metrics of ``swarm monitor --prometheus`` on their own registry (never the
process-global one, so tests and embedders can hold several).

Counters are the monitor's restart-proof totals (see :mod:`swarm_service.ops.monitor`): they
never go down when an agent process restarts.  ``swarm_tick_seconds`` is honest about what it
is: agents publish a rolling median (p50) and p99 of their tick execution time, not single
ticks, so the histogram holds **one observation of the reported p50 per telemetry sample**
(5 Hz per agent).  Its quantiles are quantiles of the agents' median over time, good for
seeing drift and spikes; the per-tick tail is ``swarm_tick_p99_seconds``.

Names carry their unit (``_seconds``, ``_meters``, ``_hertz``, ``_ratio``, ``_total``).  The
agent's failsafe mode and its autopilot's flight mode are state gauges: one series per agent,
``swarm_failsafe_state{agent, state}`` and ``swarm_flight_mode{agent, mode}``, value 1, whose
label is the current state (the previous state's series is removed when it changes), so
Grafana can show LEADER_HOLD or OVERRIDE on a state timeline.  A scrape holds no ``*_created``
series (:class:`_WithoutCreated`): they are the counters' creation times, noise on a
dashboard.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.registry import Collector

from swarm_service.ops.fleet import AgentRow

TICK_BUCKETS_S = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.015, 0.02, 0.025, 0.035, 0.05, 0.075,
                  0.1, 0.25)  # fmt: skip
"""Histogram buckets [s]: dense around the default 50 ms period and its 25 ms learner budget."""

COUNTERS = (
    "swarm_deadline_misses_total",
    "swarm_gain_updates_accepted_total",
    "swarm_gain_updates_rejected_total",
    "swarm_agent_restarts_total",
    "swarm_telemetry_samples_total",
    "swarm_bad_telemetry_total",
    "swarm_monitor_dropped_payloads_total",
)
GAUGES = (
    "swarm_altitude_meters",
    "swarm_formation_error_meters",
    "swarm_formation_error_raw_leader_meters",
    "swarm_tick_p50_seconds",
    "swarm_tick_p99_seconds",
    "swarm_tick_rate_hertz",
    "swarm_heartbeat_age_seconds",
    "swarm_position_age_seconds",
    "swarm_neighbour_age_max_seconds",
    "swarm_last_gain_update_age_seconds",
    "swarm_telemetry_age_seconds",
    "swarm_agent_alive",
    "swarm_agent_healthy",
    "swarm_agent_armed",
    "swarm_learner_frozen",
    "swarm_gain_rel_err_ratio",
    "swarm_failsafe_state",
    "swarm_flight_mode",
)
STATE_LABEL_MAX = 16
"""A state label value is cut to this many characters (telemetry text is bounded too)."""
HISTOGRAMS = ("swarm_tick_seconds",)


def exported_names() -> frozenset[str]:
    """Every series name a scrape can contain (counters with ``_total``, histograms with
    ``_bucket``, ``_sum``, ``_count``)."""
    hist = {f"{h}{s}" for h in HISTOGRAMS for s in ("_bucket", "_sum", "_count")}
    return frozenset((*COUNTERS, *GAUGES, *hist))


class _WithoutCreated(Collector):
    """``registry``'s metrics without the ``*_created`` samples.  prometheus_client only
    offers a process-wide switch for them (``disable_created_metrics()``, an environment
    flag); this keeps our own registry's choice to ourselves."""

    def __init__(self, registry: CollectorRegistry) -> None:
        self._registry = registry

    def collect(self) -> Iterable[Any]:
        for family in self._registry.collect():
            family.samples = [s for s in family.samples if not s.name.endswith("_created")]
            yield family


def _state_label(v: object) -> str | None:
    if not isinstance(v, str) or not v:
        return None
    return "".join(c if c.isprintable() else "?" for c in v)[:STATE_LABEL_MAX]


class SwarmMetrics:
    """The metric updater: feed it rows after each telemetry sample and on each refresh."""

    def __init__(self, members: Iterable[str] = ()) -> None:
        r = self.source = CollectorRegistry(auto_describe=True)
        self.registry = CollectorRegistry(auto_describe=False)
        """What ``/metrics`` serves: :attr:`source` without ``*_created`` series."""
        self.registry.register(_WithoutCreated(r))
        a = ("agent",)

        def counter(name: str, doc: str, labels: tuple[str, ...] = a) -> Counter:
            return Counter(name.removesuffix("_total"), doc, labels, registry=r)

        def gauge(name: str, doc: str) -> Gauge:
            return Gauge(name, doc, a, registry=r)

        self.deadline_misses = counter(
            "swarm_deadline_misses_total",
            "Learner results that missed their deadline (the previous gain was kept).")
        self.accepted = counter("swarm_gain_updates_accepted_total",
                                "Gain updates accepted and swapped in.")
        self.rejected = counter("swarm_gain_updates_rejected_total",
                                "Gain updates rejected, by reason.", ("agent", "reason"))
        self.restarts = counter("swarm_agent_restarts_total",
                                "Agent process restarts detected by the monitor.")
        self.samples = counter("swarm_telemetry_samples_total",
                               "Telemetry samples received by the monitor.")
        self.bad = counter("swarm_bad_telemetry_total",
                           "Telemetry samples with missing or badly typed fields (skipped).")
        self.bus_dropped = Counter(
            "swarm_monitor_dropped_payloads", "Payloads the monitor's bus dropped, by reason.",
            ("reason",), registry=r)
        self.altitude = gauge("swarm_altitude_meters", "Altitude above home [m, up].")
        self.formation_error = gauge(
            "swarm_formation_error_meters",
            "Altitude minus the formation point the agent flies to (its checked leader "
            "estimate + offset) [m, signed: positive above it; abs() for a distance].")
        self.formation_error_raw = gauge(
            "swarm_formation_error_raw_leader_meters",
            "Altitude minus the leader's raw, unchecked bus state + offset [m]; far from "
            "swarm_formation_error_meters: the leader's state and the estimate disagree.")
        self.tick_p50 = gauge("swarm_tick_p50_seconds", "Median tick execution time [s].")
        self.tick_p99 = gauge("swarm_tick_p99_seconds", "99th percentile tick execution time [s].")
        self.tick_rate = gauge("swarm_tick_rate_hertz", "Control loop rate [Hz].")
        self.heartbeat_age = gauge("swarm_heartbeat_age_seconds",
                                   "Age of the autopilot's last MAVLink HEARTBEAT [s].")
        self.position_age = gauge("swarm_position_age_seconds",
                                  "Age of the autopilot's last position [s].")
        self.neighbour_age = gauge("swarm_neighbour_age_max_seconds",
                                   "Age of the oldest neighbour state the agent holds [s].")
        self.update_age = gauge("swarm_last_gain_update_age_seconds",
                                "Time since the agent's last accepted gain update [s].")
        self.telemetry_age = gauge("swarm_telemetry_age_seconds",
                                   "Time since the monitor last received the agent's telemetry.")
        self.alive = gauge("swarm_agent_alive", "Zenoh liveliness token present (1) or gone (0).")
        self.healthy = gauge("swarm_agent_healthy", "Agent reports itself healthy (1) or not.")
        self.armed = gauge("swarm_agent_armed", "Vehicle armed (1) or not.")
        self.frozen = gauge("swarm_learner_frozen", "Learning frozen after repeated rejections.")
        self.gain_rel_err = gauge("swarm_gain_rel_err_ratio",
                                  "||K - K*|| / ||K*|| against the nominal Riccati gain [1].")
        self.failsafe = Gauge("swarm_failsafe_state",
                              "The agent's failsafe mode (label state; value 1): NOMINAL, "
                              "LEADER_HOLD, LEADER_LAND, OVERRIDE, LINK_LOST.",
                              ("agent", "state"), registry=r)
        self.flight_mode = Gauge("swarm_flight_mode",
                                 "The autopilot's flight mode as the agent reads it (label "
                                 "mode; value 1), e.g. GUIDED, LAND.", ("agent", "mode"),
                                 registry=r)
        self._states: dict[tuple[int, str], str] = {}
        self.tick = Histogram(
            "swarm_tick_seconds",
            "Agents' reported median tick execution time, one observation per telemetry "
            "sample (agents publish p50/p99, not single ticks) [s].",
            a, buckets=TICK_BUCKETS_S, registry=r)
        self._pushed: dict[tuple[str, ...], int] = {}
        for m in members:  # every member shows up (as gone) before its first sample
            self.alive.labels(m).set(0)
            for c in (self.deadline_misses, self.accepted, self.restarts, self.samples, self.bad):
                c.labels(m)

    def _advance(self, counter: Counter, key: tuple[str, ...], total: int) -> None:
        """Move a Prometheus counter up to a restart-proof total (totals never go down)."""
        ident = (str(id(counter)), *key)
        delta = total - self._pushed.get(ident, 0)
        if delta > 0:
            counter.labels(*key).inc(delta)
            self._pushed[ident] = total
        elif ident not in self._pushed:
            counter.labels(*key)
            self._pushed[ident] = total

    def observe(self, row: AgentRow, bad_fields: Iterable[str] = ()) -> None:
        """After ``row`` took a telemetry sample whose ``bad_fields`` were skipped."""
        a, v = row.agent, row.values
        self._advance(self.deadline_misses, (a,), row.total("deadline_misses"))
        self._advance(self.accepted, (a,), row.total("gain_updates_accepted"))
        for reason, n in row.rejected_by_reason().items():
            self._advance(self.rejected, (a, reason), n)
        self._advance(self.restarts, (a,), row.restarts)
        self._advance(self.samples, (a,), row.samples)
        self._advance(self.bad, (a,), row.bad_samples)
        for gauge, key, scale in (
            (self.altitude, "altitude_m", 1.0),
            (self.formation_error, "formation_error_m", 1.0),
            (self.formation_error_raw, "formation_error_raw_leader_m", 1.0),
            (self.tick_p50, "tick_p50_ms", 1e-3),
            (self.tick_p99, "tick_p99_ms", 1e-3),
            (self.tick_rate, "tick_rate_hz", 1.0),
            (self.heartbeat_age, "heartbeat_age_s", 1.0),
            (self.position_age, "position_age_s", 1.0),
            (self.gain_rel_err, "gain_rel_err", 1.0),
        ):
            if key in v:
                gauge.labels(a).set(v[key] * scale)
        for gauge, key in ((self.healthy, "healthy"), (self.armed, "armed"),
                           (self.frozen, "learner_frozen")):
            if key in v:
                gauge.labels(a).set(1.0 if v[key] else 0.0)
        self._set_state(self.failsafe, a, v.get("failsafe"))
        self._set_state(self.flight_mode, a, v.get("mode"))
        nbr = row.neighbour_age_max_s()
        if nbr is not None:
            self.neighbour_age.labels(a).set(nbr)
        age = v.get("last_update_age_s")
        if age is not None and age >= 0:  # -1: never updated; leave the series absent
            self.update_age.labels(a).set(age)
        if "tick_p50_ms" not in set(bad_fields):  # this sample's own p50, not a stale one
            p50 = v.get("tick_p50_ms")
            if p50 is not None and p50 >= 0:
                self.tick.labels(a).observe(p50 * 1e-3)

    def _set_state(self, gauge: Gauge, agent: str, value: object) -> None:
        """One series per agent whose label is the current state."""
        label = _state_label(value)
        if label is None:
            return
        key = (id(gauge), agent)
        old = self._states.get(key)
        if old == label:
            return
        if old is not None:
            gauge.remove(agent, old)
        gauge.labels(agent, label).set(1.0)
        self._states[key] = label

    def refresh(self, rows: Iterable[AgentRow], now: float,
                dropped: Mapping[str, int] | None = None) -> None:
        """On every monitor step: liveliness, telemetry ages and the bus's drop counters."""
        for row in rows:
            self.alive.labels(row.agent).set(1.0 if row.alive else 0.0)
            if row.received_at_s is not None:
                self.telemetry_age.labels(row.agent).set(max(0.0, now - row.received_at_s))
        for reason, n in (dropped or {}).items():
            self._advance(self.bus_dropped, (reason,), n)
