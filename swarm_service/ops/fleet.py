"""The monitor's row model: one :class:`AgentRow` per agent, restart detection and
restart-proof totals, fed by validated telemetry (:mod:`swarm_service.bus.telemetry`).
``swarm monitor``'s table and JSON lines (:mod:`swarm_service.ops.monitor`) and its Prometheus
metrics (:mod:`swarm_service.ops.metrics`) both read it.

Restart-proof totals.  An agent's counters (deadline misses, gain updates) start at 0 in every
process.  The model keeps, per agent, an offset that absorbs each restart, so its totals
(and the Prometheus counters) never go down.  A sample is taken to come from a new process
when its ``ticks`` went down, when any cumulative counter went down, or when the process's
estimated loop start ``t_rx - (ticks + skipped) / tick_rate_hz`` moved by more than
:data:`RESTART_SHIFT_S` (plus 1 % of the gap since the previous sample).  The last rule catches
a restart hidden behind a liveliness leave/rejoin, where the new process may already have
counted past the old totals.  A liveliness rejoin alone is *not* taken as a restart: a link
that flaps (lease expiry on a loaded network) would otherwise count the same misses twice.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from swarm_service.bus.telemetry import MAX_REASONS, parse_telemetry

RESTART_SHIFT_S = 3.0
"""Shift of an agent's estimated loop start beyond which a sample is from a new process [s]."""

@dataclass
class MonotonicTotal:
    """A restart-proof total of a counter that restarts from 0 with its process."""

    offset: int = 0
    last_raw: int = 0

    @property
    def value(self) -> int:
        return self.offset + self.last_raw

    def update(self, raw: int) -> int:
        """Take the agent's current count; a lower count than before means it restarted."""
        if raw < self.last_raw:
            self.offset += self.last_raw
        self.last_raw = raw
        return self.value

    def restart(self) -> None:
        """The agent restarted: its count begins again at 0."""
        self.offset += self.last_raw
        self.last_raw = 0


TOTALS = ("deadline_misses", "gain_updates_accepted", "gain_updates_rejected")


@dataclass
class AgentRow:
    """Everything the monitor knows about one agent."""

    agent: str
    values: dict[str, Any] = field(default_factory=dict)
    """The latest well-typed value of every known telemetry field (kept across bad samples)."""
    received_at_s: float | None = None
    """Receive time of the latest telemetry sample on the monitor's monotonic clock [s]."""
    alive: bool = False
    """Zenoh liveliness token present."""
    samples: int = 0
    bad_samples: int = 0
    """Telemetry samples with at least one missing or badly typed field (those were skipped)."""
    restarts: int = 0
    """New agent processes detected (see the module docstring)."""
    joins: int = 0
    leaves: int = 0
    totals: dict[str, MonotonicTotal] = field(
        default_factory=lambda: {k: MonotonicTotal() for k in TOTALS})
    rejected_totals: dict[str, MonotonicTotal] = field(default_factory=dict)
    start_estimate_s: float | None = None
    """``t_rx - (ticks + skipped) / tick_rate_hz`` of the latest sample [s, monitor clock]."""

    def total(self, name: str) -> int:
        """Restart-proof total of ``deadline_misses``, ``gain_updates_accepted`` or
        ``gain_updates_rejected``."""
        return self.totals[name].value

    def rejected_by_reason(self) -> dict[str, int]:
        """Restart-proof rejected gain updates by reason."""
        return {r: t.value for r, t in sorted(self.rejected_totals.items())}

    def neighbour_age_max_s(self) -> float | None:
        ages = self.values.get("neighbour_age_s")
        return max(ages.values()) if ages else None

    def _looks_restarted(self, clean: Mapping[str, Any], now: float) -> tuple[bool, float | None]:
        start = None
        ticks, skipped, rate = clean.get("ticks"), clean.get("skipped"), clean.get("tick_rate_hz")
        if ticks is not None and skipped is not None and rate is not None and rate > 0:
            start = now - (ticks + skipped) / rate
        if self.samples == 0 or self.received_at_s is None:
            return False, start
        old = self.values
        if ticks is not None and "ticks" in old and ticks < old["ticks"]:
            return True, start
        for name in TOTALS:
            if name in clean and clean[name] < self.totals[name].last_raw:
                return True, start
        reasons = clean.get("rejected_by_reason")
        if reasons is not None:
            for r, t in self.rejected_totals.items():
                if reasons.get(r, 0) < t.last_raw:
                    return True, start
        if start is not None and self.start_estimate_s is not None:
            gap = now - self.received_at_s
            if abs(start - self.start_estimate_s) > RESTART_SHIFT_S + 0.01 * gap:
                return True, start
        return False, start

    def apply_telemetry(self, fields: Mapping[str, object], now: float) -> list[str]:
        """Update from one telemetry object received at ``now`` (monotonic [s]).

        Well-typed fields replace the old values; bad ones are skipped and returned (the
        sample is then counted in :attr:`bad_samples`).  Never raises on any field content.
        """
        clean, bad = parse_telemetry(fields)
        restarted, start = self._looks_restarted(clean, now)
        if restarted:
            self.restarts += 1
            for t in (*self.totals.values(), *self.rejected_totals.values()):
                t.restart()
        for name in TOTALS:
            if name in clean:
                self.totals[name].update(clean[name])
        reasons = clean.get("rejected_by_reason")
        if reasons is not None:
            for r, n in reasons.items():
                if r not in self.rejected_totals and len(self.rejected_totals) >= MAX_REASONS:
                    continue  # bounded label set; the sum stays in gain_updates_rejected
                self.rejected_totals.setdefault(r, MonotonicTotal()).update(n)
        self.values.update(clean)
        if start is not None:
            self.start_estimate_s = start
        self.received_at_s = now
        self.samples += 1
        if bad:
            self.bad_samples += 1
        return bad

    def set_alive(self, alive: bool) -> None:
        if alive and not self.alive:
            self.joins += 1
        elif not alive and self.alive:
            self.leaves += 1
        self.alive = alive


class SwarmModel:
    """One :class:`AgentRow` per configured member, in configuration order."""

    def __init__(self, members: Iterable[str]) -> None:
        self.rows: dict[str, AgentRow] = {m: AgentRow(m) for m in members}

    def row(self, agent: str) -> AgentRow:
        return self.rows[agent]

    def apply_telemetry(self, agent: str, fields: Mapping[str, object], now: float) -> list[str]:
        return self.rows[agent].apply_telemetry(fields, now)

    def set_alive(self, agent: str, alive: bool) -> None:
        if agent in self.rows:
            self.rows[agent].set_alive(alive)

    def sync_alive(self, alive: Iterable[str]) -> None:
        """Take the watcher's current liveliness set."""
        present = set(alive)
        for name, row in self.rows.items():
            row.set_alive(name in present)

    def seen_all(self) -> bool:
        return all(r.samples > 0 for r in self.rows.values())

    @property
    def bad_samples(self) -> int:
        return sum(r.bad_samples for r in self.rows.values())


