"""``swarm monitor``: join the swarm over Zenoh and show every agent's figures live.

Three outputs of the same figures:

- a terminal table, one row per agent, redrawn in place with plain ANSI escapes when stdout is
  a terminal (colour unless ``NO_COLOR`` is set), printed as plain text blocks otherwise;
- ``--json``: one JSON line per received telemetry sample, gain event and liveliness change;
- ``--prometheus HOST:PORT``: the figures as Prometheus metrics (see
  :mod:`swarm_service.ops.metrics`).

The parts are pure and tested on their own: :func:`parse_telemetry` (validate one telemetry
object field by field), :class:`AgentRow` / :class:`SwarmModel` (the row model, restart
detection and restart-proof totals), :func:`render_table` (fixed-width text) and
:func:`telemetry_line` / :func:`gain_line` (JSON lines).  :func:`run` is the thin shell around
a :class:`~swarm_service.bus.SwarmWatcher`.

Restart-proof totals.  An agent's counters (deadline misses, gain updates) start at 0 in every
process.  The monitor keeps, per agent, an offset that absorbs each restart, so its totals
(and the Prometheus counters) never go down.  A sample is taken to come from a new process
when its ``ticks`` went down, when any cumulative counter went down, or when the process's
estimated loop start ``t_rx - (ticks + skipped) / tick_rate_hz`` moved by more than
:data:`RESTART_SHIFT_S` (plus 1 % of the gap since the previous sample).  The last rule catches
a restart hidden behind a liveliness leave/rejoin, where the new process may already have
counted past the old totals.  A liveliness rejoin alone is *not* taken as a restart: a link
that flaps (lease expiry on a loaded network) would otherwise count the same misses twice.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, TYPE_CHECKING, Any

from swarm_service.errors import ConfigError, SwarmError

if TYPE_CHECKING:
    from swarm_service.bus import BusConfig, Message, SwarmWatcher
    from swarm_service.ops.metrics import SwarmMetrics

Clock = Callable[[], float]

RESTART_SHIFT_S = 3.0
"""Shift of an agent's estimated loop start beyond which a sample is from a new process [s]."""
ONCE_WAIT_S = 5.0
"""``--once`` without ``--duration-s``: how long to wait for every member's first sample [s]."""
MAX_REASONS = 32
"""Bound on distinct rejection reasons tracked per agent (labels of a Prometheus counter)."""
_REASON_RE = re.compile(r"[A-Za-z0-9_.-]{1,32}")
_MAX_TEXT = 16

# ------------------------------------------------------------------ telemetry validation

_NUMBER = "number"
_COUNT = "count"
_BOOL = "bool"
_TEXT = "text"

# Field -> kind.  Mirrors swarm_service.agent.runner.Agent.telemetry().
TELEMETRY_FIELDS: Mapping[str, str] = {
    "role": _TEXT,
    "mode": _TEXT,
    "armed": _BOOL,
    "altitude_m": _NUMBER,
    "formation_error_m": _NUMBER,
    "formation_error_raw_leader_m": _NUMBER,
    "ticks": _COUNT,
    "overruns": _COUNT,
    "skipped": _COUNT,
    "tick_p50_ms": _NUMBER,
    "tick_p99_ms": _NUMBER,
    "tick_rate_hz": _NUMBER,
    "deadline_misses": _COUNT,
    "gain_updates_accepted": _COUNT,
    "gain_updates_rejected": _COUNT,
    "rejected_by_reason": "reasons",
    "learner_frozen": _BOOL,
    "learner_dropped_samples": _COUNT,
    "last_update_age_s": _NUMBER,
    "neighbour_age_s": "ages",
    "heartbeat_age_s": _NUMBER,
    "position_age_s": _NUMBER,
    "healthy": _BOOL,
    "learner": _TEXT,
    "bus_dropped": _COUNT,
    "zenoh_alive": "names",
    "K": "vector",
    "gain_rel_err": _NUMBER,
    "failsafe": _TEXT,
    "learner_frozen_reason": _TEXT,
    "learner_error": _TEXT,
    "gain_save_errors": _COUNT,
    "log_write_errors": _COUNT,
}
OPTIONAL_FIELDS = frozenset({"K", "gain_rel_err", "failsafe", "learner_frozen_reason",
                             "learner_error", "gain_save_errors", "log_write_errors",
                             "formation_error_raw_leader_m"})
"""Fields only followers publish (the leader has no learned gain), or that older agents do
not publish yet."""


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_field(kind: str, v: object) -> Any:
    """The clean value of one field, or ``None`` if it has the wrong type or range."""
    if kind == _NUMBER:
        return float(v) if _is_number(v) else None  # type: ignore[arg-type]
    if kind == _COUNT:
        ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
        return v if ok else None
    if kind == _BOOL:
        return v if isinstance(v, bool) else None
    if kind == _TEXT:
        return v if isinstance(v, str) else None
    if kind == "reasons":
        if not isinstance(v, Mapping) or len(v) > MAX_REASONS:
            return None
        out: dict[str, int] = {}
        for r, n in v.items():
            if not (isinstance(r, str) and _REASON_RE.fullmatch(r)):
                return None
            if not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
                return None
            out[r] = n
        return out
    if kind == "ages":
        if not isinstance(v, Mapping) or not all(isinstance(k, str) and _is_number(a)
                                                 for k, a in v.items()):
            return None
        return {k: float(a) for k, a in v.items()}
    if kind == "names":
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            return None
        return list(v)
    if kind == "vector":
        if not isinstance(v, list) or not all(_is_number(x) for x in v):
            return None
        return [float(x) for x in v]
    raise AssertionError(kind)


def parse_telemetry(fields: Mapping[str, object]) -> tuple[dict[str, Any], list[str]]:
    """Validate one telemetry object field by field.

    Returns the clean values of the known fields that are present and well typed, and the
    names of the fields that are missing (required ones only) or badly typed, sorted.  Unknown
    fields are ignored here (``--json`` still passes them through).
    """
    clean: dict[str, Any] = {}
    bad: list[str] = []
    for name, kind in TELEMETRY_FIELDS.items():
        if name not in fields:
            if name not in OPTIONAL_FIELDS:
                bad.append(name)
            continue
        value = _check_field(kind, fields[name])
        if value is None:
            bad.append(name)
        else:
            clean[name] = value
    return clean, sorted(bad)


# ------------------------------------------------------------------ row model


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


_TOTALS = ("deadline_misses", "gain_updates_accepted", "gain_updates_rejected")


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
        default_factory=lambda: {k: MonotonicTotal() for k in _TOTALS})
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
        for name in _TOTALS:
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
        for name in _TOTALS:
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


# ------------------------------------------------------------------ table renderer

_RESET, _RED, _GREEN, _YELLOW, _DIM = "\x1b[0m", "\x1b[31m", "\x1b[32m", "\x1b[33m", "\x1b[2m"
STALE_S = 2.0
"""A row whose latest telemetry is older than this is shown as stale [s]."""


@dataclass(frozen=True)
class Column:
    title: str
    width: int
    left: bool = False


COLUMNS = (
    Column("AGENT", 10, True), Column("ROLE", 8, True), Column("MODE", 10, True),
    Column("ARMED", 5, True), Column("ALT_M", 7), Column("FERR_M", 7), Column("RATE_HZ", 7),
    Column("P99_MS", 7), Column("MISSES", 7), Column("GAIN_OK", 7), Column("GAIN_REJ", 8),
    Column("UPD_AGE", 8), Column("NBR_AGE", 7), Column("HB_AGE", 7), Column("DISK_ERR", 8),
    Column("ZENOH", 5, True),
    Column("HEALTH", 6, True), Column("FAILSAFE", 11, True), Column("SEEN", 6),
)  # fmt: skip


def _text(v: object, width: int) -> str:
    """Telemetry text made safe to print: no control characters (no escape injection)."""
    if not isinstance(v, str):
        return "-"
    s = "".join(c if c.isprintable() else "?" for c in v)
    return s[:width]


def _num(v: object, spec: str) -> str:
    return format(v, spec) if _is_number(v) else "-"


def _age(v: float | None) -> str:
    if v is None or not math.isfinite(v) or v < 0:
        return "-"
    if v < 10:
        return f"{v:.2f}s"
    if v < 600:
        return f"{v:.0f}s"
    if v < 36000:
        return f"{v / 60:.0f}m"
    return f"{min(v / 3600, 999):.0f}h"


def _failsafe_cell(v: Mapping[str, Any]) -> str:
    """The agent's failsafe mode; ``FROZEN`` when its learning is frozen in NOMINAL,
    ``LEARN_ERR`` when it froze because the learner failed (``learner_error``)."""
    mode = v.get("failsafe")
    if not isinstance(mode, str):
        return "-"
    if mode == "NOMINAL" and v.get("learner_error"):
        return "LEARN_ERR"
    if mode == "NOMINAL" and v.get("learner_frozen"):
        return "FROZEN"
    return mode[:11]


def _disk_errors(v: Mapping[str, Any]) -> int | None:
    """Records the agent could not write plus gain saves that failed (a full or read-only
    disk: it flies on, see swarm_service/agent/runlog.py); None from older agents."""
    counts = [v[k] for k in ("log_write_errors", "gain_save_errors") if k in v]
    return sum(counts) if counts else None


def row_cells(row: AgentRow, now: float) -> list[str]:
    """The table cells of one row (plain text, untruncated)."""
    v = row.values
    seen = None if row.received_at_s is None else now - row.received_at_s
    rejected = row.total("gain_updates_rejected") if row.samples else None
    armed = v.get("armed")
    healthy = v.get("healthy")
    return [
        row.agent,
        _text(v.get("role"), 8),
        _text(v.get("mode"), 10),
        "-" if armed is None else ("yes" if armed else "no"),
        _num(v.get("altitude_m"), ".2f"),
        _num(v.get("formation_error_m"), ".3f"),
        _num(v.get("tick_rate_hz"), ".1f"),
        _num(v.get("tick_p99_ms"), ".2f"),
        str(row.total("deadline_misses")) if row.samples else "-",
        str(row.total("gain_updates_accepted")) if row.samples else "-",
        "-" if rejected is None else str(rejected),
        _age(v.get("last_update_age_s")),
        _age(row.neighbour_age_max_s()),
        _age(v.get("heartbeat_age_s")),
        "-" if (disk := _disk_errors(v)) is None else str(disk),
        "alive" if row.alive else "gone",
        "-" if healthy is None else ("ok" if healthy else "BAD"),
        _failsafe_cell(v),
        "never" if seen is None else _age(seen),
    ]


def _cell_colour(title: str, row: AgentRow, now: float) -> str:
    if title == "ZENOH":
        return _GREEN if row.alive else _RED
    if title == "HEALTH":
        h = row.values.get("healthy")
        return "" if h is None else (_GREEN if h else _RED)
    if title == "FAILSAFE":
        fs = row.values.get("failsafe")
        if fs == "NOMINAL" and row.values.get("learner_error"):
            return _RED
        return "" if fs in (None, "NOMINAL") and not row.values.get("learner_frozen") else (
            _RED if fs in ("LINK_LOST", "LEADER_LAND") else _YELLOW)
    if title == "DISK_ERR" and (_disk_errors(row.values) or 0) > 0:
        return _YELLOW
    if title == "SEEN":
        stale = row.received_at_s is None or now - row.received_at_s > STALE_S
        return _YELLOW if stale else ""
    if title == "MISSES" and row.total("deadline_misses") > 0:
        return _YELLOW
    return ""


def render_table(rows: Sequence[AgentRow], *, now: float, title: str = "",
                 colour: bool = False) -> str:
    """A fixed-width table, one line per agent, after a header line.  ``now`` is the monotonic
    time the ages (SEEN) are computed at.  Cells too wide for their column are cut."""

    def fit(text: str, col: Column) -> str:
        text = text[: col.width]
        return text.ljust(col.width) if col.left else text.rjust(col.width)

    lines = []
    if title:
        lines.append(title)
    head = " ".join(fit(c.title, c) for c in COLUMNS)
    lines.append(f"{_DIM}{head}{_RESET}" if colour else head)
    for row in rows:
        cells = []
        for col, text in zip(COLUMNS, row_cells(row, now), strict=True):
            cell = fit(text, col)
            tint = _cell_colour(col.title, row, now) if colour else ""
            cells.append(f"{tint}{cell}{_RESET}" if tint else cell)
        lines.append(" ".join(cells).rstrip() if not colour else " ".join(cells))
    return "\n".join(lines)


def table_title(swarm: str, model: SwarmModel, dropped: int, wall_time: float) -> str:
    rows = model.rows.values()
    alive = sum(r.alive for r in rows)
    restarts = sum(r.restarts for r in rows)
    clock = time.strftime("%H:%M:%S", time.localtime(wall_time))
    return (f"swarm {swarm}: {len(model.rows)} agents, {alive} alive | {clock} | "
            f"bad telemetry {model.bad_samples} | bus drops {dropped} | restarts {restarts}")


# ------------------------------------------------------------------ JSON lines


def _json_safe(v: object) -> object:
    if isinstance(v, Mapping):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    return v


def telemetry_line(row: AgentRow, fields: Mapping[str, object], *, seq: int, sent_at_s: float,
                   received_at_s: float, bad_fields: Sequence[str]) -> str:
    """One ``--json`` line for a telemetry sample: who, when, all its fields as received, the
    monitor's liveliness view and its restart-proof totals."""
    return json.dumps({
        "type": "telemetry",
        "agent": row.agent,
        "received_at_s": received_at_s,
        "sent_at_s": sent_at_s,
        "seq": seq,
        "alive": row.alive,
        "bad_fields": list(bad_fields),
        "restarts": row.restarts,
        "totals": {**{k: row.total(k) for k in _TOTALS},
                   "rejected_by_reason": row.rejected_by_reason()},
        "fields": _json_safe(fields),
    }, allow_nan=False, separators=(",", ":"))


def gain_line(agent: str, *, accepted: bool, reason: str, k_old: Sequence[float],
              k_new: Sequence[float] | None, compute_time_s: float | None, seq: int,
              sent_at_s: float, received_at_s: float) -> str:
    return json.dumps({
        "type": "gain", "agent": agent, "received_at_s": received_at_s,
        "sent_at_s": sent_at_s, "seq": seq, "accepted": accepted, "reason": reason,
        "k_old": list(k_old), "k_new": None if k_new is None else list(k_new),
        "compute_time_s": compute_time_s,
    }, allow_nan=False, separators=(",", ":"))


def liveliness_line(agent: str, alive: bool, received_at_s: float) -> str:
    return json.dumps({"type": "liveliness", "agent": agent, "alive": alive,
                       "received_at_s": received_at_s}, separators=(",", ":"))


# ------------------------------------------------------------------ options


@dataclass(frozen=True)
class MonitorOptions:
    swarm: str
    members: tuple[str, ...]
    bus: BusConfig
    json: bool = False
    prometheus: tuple[str, int] | None = None
    interval_s: float = 0.5
    duration_s: float | None = None
    once: bool = False


def parse_host_port(text: str, what: str = "--prometheus") -> tuple[str, int]:
    """``0.0.0.0:9108``, ``localhost:9108``, ``[::]:9108`` -> (host, port)."""
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT with a port in 1..65535")
    return host, int(port)


def _members(text: str) -> tuple[str, ...]:
    from swarm_service.bus import validate_name

    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise ConfigError("--members: expected a comma-separated list of agent ids")
    for n in names:
        try:
            validate_name("--members", n)
        except ValueError as e:  # InvalidNameError: a bad argument, said as a config error
            raise ConfigError(str(e)) from None
    if len(set(names)) != len(names):
        raise ConfigError(f"--members: duplicate agent id in {text!r}")
    return names


def resolve_connection(args: argparse.Namespace) -> tuple[str, tuple[str, ...], BusConfig]:
    """Swarm name, members and the operator's Zenoh session settings from the connection
    options (:func:`add_connection_args`) and the config file, if any."""
    from swarm_service import config
    from swarm_service.bus import BusConfig, Mode, parse_endpoints, validate_name

    lease_s: float | None = None
    mode = Mode.PEER
    connect: list[str] = []
    password_file: str | None = getattr(args, "password_file", None)
    tls = None
    if args.config:
        cfg = config.load(args.config)
        z = cfg.zenoh
        # The monitor is the zenoh user "operator"; a {id} path template gives its own file.
        if password_file is None and z.user_password_file and "{id}" in z.user_password_file:
            password_file = z.path(z.user_password_file, "operator")
        if z.tls_root_ca:
            from swarm_service.bus import TlsConfig

            cert = z.path(z.tls_cert, "operator")
            key = z.path(z.tls_key, "operator")
            tls = TlsConfig(Path(z.tls_root_ca), Path(cert) if cert else None,
                            Path(key) if key else None, mtls=z.tls_mtls,
                            verify_name_on_connect=z.tls_verify_name)
        swarm = args.swarm or cfg.name
        members = _members(args.members) if args.members else tuple(a.id for a in cfg.agents)
        for a in cfg.agents:  # every agent's listener, then the shared connect list
            connect.extend(e for e in a.zenoh_listen if e not in connect)
        connect.extend(e for e in cfg.zenoh.connect if e not in connect)
        lease_s = cfg.zenoh.lease_s
        if cfg.zenoh.mode == "client":
            mode = Mode.CLIENT  # the swarm goes through routers; so do we
    else:
        if not args.swarm or not args.members:
            raise ConfigError("give --config FILE, or both --swarm NAME and --members a,b,c")
        swarm = args.swarm
        members = _members(args.members)
    try:
        validate_name("--swarm", swarm)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if args.connect:
        connect = list(args.connect)  # explicit endpoints replace the config's
    from swarm_service.bus import UserPasswordAuth

    auth = UserPasswordAuth("operator", Path(password_file)) if password_file else None
    bus = BusConfig(mode=mode, connect=tuple(parse_endpoints(connect)),
                    multicast_scouting=False, lease_s=lease_s, auth=auth, tls=tls)
    return swarm, members, bus


def resolve_options(args: argparse.Namespace) -> MonitorOptions:
    """Turn parsed arguments (and the config file, if any) into validated options."""
    swarm, members, bus = resolve_connection(args)
    if not args.interval_s > 0 or not math.isfinite(args.interval_s):
        raise ConfigError(f"--interval-s: expected a number > 0, found {args.interval_s}")
    if args.duration_s is not None and not (args.duration_s > 0
                                            and math.isfinite(args.duration_s)):
        raise ConfigError(f"--duration-s: expected a number > 0, found {args.duration_s}")
    return MonitorOptions(
        swarm=swarm, members=members, bus=bus, json=args.json,
        prometheus=parse_host_port(args.prometheus) if args.prometheus else None,
        interval_s=args.interval_s, duration_s=args.duration_s, once=args.once,
    )


def add_connection_args(p: argparse.ArgumentParser, what: str = "watch") -> None:
    """How an operator's tool finds the swarm (``swarm monitor``, ``swarm land``)."""
    p.add_argument("--config", metavar="FILE",
                   help="swarm TOML file: swarm name, members, and the agents' Zenoh listen "
                        "endpoints to connect to")
    p.add_argument("--swarm", metavar="NAME", help="swarm name (default: the config's)")
    p.add_argument("--members", metavar="A,B,C",
                   help=f"agent ids to {what} (required without --config)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7450 (repeatable; "
                        "replaces the endpoints taken from --config)")
    p.add_argument("--password-file", metavar="FILE",
                   help="zenoh password of the user 'operator' (one line, chmod 600); default "
                        "with --config: zenoh.user_password_file with {id} = operator")


def _configure(p: argparse.ArgumentParser) -> None:
    add_connection_args(p)
    p.add_argument("--json", action="store_true",
                   help="one JSON line per telemetry sample, gain event and liveliness change "
                        "instead of the table")
    p.add_argument("--prometheus", metavar="HOST:PORT",
                   help="serve Prometheus metrics on http://HOST:PORT/metrics")
    p.add_argument("--interval-s", type=float, default=0.5, metavar="S",
                   help="table refresh period (default 0.5)")
    p.add_argument("--duration-s", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")
    p.add_argument("--once", action="store_true",
                   help="wait for one sample of every member (at most --duration-s, default "
                        f"{ONCE_WAIT_S:g} s), print, exit; status 1 if an agent was not seen")


DESCRIPTION = ("Join the swarm over Zenoh and show one row per agent: role, mode, altitude, "
               "formation error, tick rate and p99, deadline misses, gain updates, ages of the "
               "last update and of neighbour states, link health (MAVLink heartbeat age, "
               "Zenoh liveliness).")


def add_parser(subparsers: Any) -> None:
    """Add ``monitor`` to the ``swarm`` subcommands."""
    p = subparsers.add_parser(
        "monitor", help="watch the swarm live (terminal table, JSON lines, Prometheus)",
        description=DESCRIPTION)
    _configure(p)


# ------------------------------------------------------------------ the shell


class MonitorError(SwarmError, RuntimeError):
    """The monitor could not start (e.g. the Prometheus port is taken)."""


@contextmanager
def _prometheus_server(metrics: SwarmMetrics, host: str, port: int) -> Iterator[None]:
    from prometheus_client import start_http_server

    try:
        server, thread = start_http_server(port, addr=host, registry=metrics.registry)
    except OSError as e:
        raise MonitorError(f"--prometheus {host}:{port}: cannot listen ({e.strerror or e})"
                           ) from None
    try:
        yield
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=2.0)


class _Screen:
    """Redraws the table in place on a terminal; prints blocks otherwise."""

    def __init__(self, out: IO[str]) -> None:
        self.out = out
        self.tty = bool(getattr(out, "isatty", lambda: False)())
        self.colour = self.tty and not os.environ.get("NO_COLOR")
        self._drawn = False

    def draw(self, text: str) -> None:
        if self.tty:
            body = "\n".join(line + "\x1b[K" for line in text.split("\n"))
            prefix = "\x1b[H" if self._drawn else "\x1b[2J\x1b[H"
            self.out.write(prefix + body + "\n\x1b[J")
        else:
            self.out.write(text + "\n\n")
        self.out.flush()
        self._drawn = True


class Monitor:
    """Drains a watcher into the model, the metrics and the outputs."""

    def __init__(self, opts: MonitorOptions, watcher: SwarmWatcher, out: IO[str],
                 metrics: SwarmMetrics | None, clock: Clock = time.monotonic,
                 wall_clock: Clock = time.time) -> None:
        self.opts = opts
        self.watcher = watcher
        self.out = out
        self.metrics = metrics
        self.clock = clock
        self.wall_clock = wall_clock
        self.model = SwarmModel(opts.members)
        self.screen = _Screen(out)
        self.stop = threading.Event()

    def _emit(self, line: str) -> None:
        self.out.write(line + "\n")
        self.out.flush()

    def step(self) -> int:
        """Take liveliness changes and queued samples; returns how many samples were taken."""
        from swarm_service.bus import GainEvent, Telemetry

        now, wall = self.clock(), self.wall_clock()
        for ev in self.watcher.take_membership_events():
            self.model.set_alive(ev.agent, ev.joined)
            if self.opts.json:
                self._emit(liveliness_line(ev.agent, ev.joined, wall))
        self.model.sync_alive(self.watcher.alive())
        msgs: list[Message[Any]] = self.watcher.drain()
        for msg in msgs:
            if msg.sender not in self.model.rows:
                continue  # the watcher accepts members only; belt and braces
            row = self.model.row(msg.sender)
            body = msg.body
            if isinstance(body, Telemetry):
                bad = row.apply_telemetry(body.fields, now)
                if self.metrics is not None:
                    self.metrics.observe(row, bad)
                if self.opts.json:
                    self._emit(telemetry_line(row, body.fields, seq=msg.seq,
                                              sent_at_s=msg.sent_at_s, received_at_s=wall,
                                              bad_fields=bad))
            elif isinstance(body, GainEvent) and self.opts.json:
                self._emit(gain_line(msg.sender, accepted=body.accepted, reason=body.reason,
                                     k_old=body.k_old, k_new=body.k_new,
                                     compute_time_s=body.compute_time_s, seq=msg.seq,
                                     sent_at_s=msg.sent_at_s, received_at_s=wall))
        if self.metrics is not None:
            self.metrics.refresh(self.model.rows.values(), now,
                                 self.watcher.counters().dropped)
        return len(msgs)

    def render(self) -> None:
        if self.opts.json:
            return
        dropped = self.watcher.counters().dropped_total
        title = table_title(self.opts.swarm, self.model, dropped, self.wall_clock())
        self.screen.draw(render_table(list(self.model.rows.values()), now=self.clock(),
                                      title=title, colour=self.screen.colour))

    def _wait(self, timeout_s: float) -> None:
        if timeout_s <= 0:
            return
        if not self.opts.json:
            self.stop.wait(timeout_s)
            return
        # JSON lines go out as samples arrive: wake on the next accepted telemetry/gain sample.
        def seen() -> int:
            acc = self.watcher.counters().accepted
            return acc.get("telemetry", 0) + acc.get("gain", 0)

        before = seen()
        self.watcher.wait_for(lambda: self.stop.is_set() or seen() != before,
                              timeout_s=min(timeout_s, 0.1))

    def loop(self) -> int:
        """Run until the duration ends, ``stop`` is set or (``--once``) every member was seen."""
        start = self.clock()
        limit = self.opts.duration_s
        if limit is None and self.opts.once:
            limit = ONCE_WAIT_S
        end = math.inf if limit is None else start + limit
        next_draw = start
        while not self.stop.is_set():
            self.step()
            now = self.clock()
            if self.opts.once and self.model.seen_all():
                break
            if now >= end:
                break
            if now >= next_draw and not self.opts.once:
                self.render()
                next_draw = max(next_draw + self.opts.interval_s, now)
            self._wait(min(next_draw, end) - self.clock() if not self.opts.once
                       else min(self.opts.interval_s, end - self.clock()))
        self.render()
        if self.opts.once and not self.model.seen_all():
            missing = [a for a, r in self.model.rows.items() if r.samples == 0]
            print(f"swarm monitor: no telemetry from {', '.join(missing)} within "
                  f"{limit:g} s", file=sys.stderr)
            return 1
        return 0


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    """``swarm monitor``.  Raises :class:`SwarmError` for bad options (the CLI prints it);
    Ctrl-C and SIGTERM stop it with status 0."""
    from swarm_service.bus import SwarmWatcher

    opts = resolve_options(args)
    stream = out if out is not None else sys.stdout
    metrics = None
    if opts.prometheus is not None:
        from swarm_service.ops.metrics import SwarmMetrics

        metrics = SwarmMetrics(opts.members)
    watcher = SwarmWatcher(opts.bus, swarm=opts.swarm, members=opts.members)
    previous: Any = None
    main_thread = threading.current_thread() is threading.main_thread()
    try:
        with _maybe(metrics, opts.prometheus), watcher:
            mon = Monitor(opts, watcher, stream, metrics)

            def on_term(signum: int, frame: FrameType | None) -> None:
                mon.stop.set()

            if main_thread:
                previous = signal.signal(signal.SIGTERM, on_term)
            return mon.loop()
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # `swarm monitor --json | head`
        # Python's docs' recipe: point stdout at /dev/null so the exit flush stays quiet.
        with suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        if main_thread and previous is not None:
            signal.signal(signal.SIGTERM, previous)


@contextmanager
def _maybe(metrics: SwarmMetrics | None, where: tuple[str, int] | None) -> Iterator[None]:
    if metrics is None or where is None:
        yield
        return
    with _prometheus_server(metrics, *where):
        yield


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m swarm_service.ops.monitor``: the same options as ``swarm monitor``."""
    p = argparse.ArgumentParser(prog="swarm monitor", description=DESCRIPTION)
    _configure(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except SwarmError as e:
        print(f"swarm monitor: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
