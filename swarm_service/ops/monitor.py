"""``swarm monitor``: join the swarm over Zenoh and show every agent's figures live.

Three outputs of the same figures:

- a terminal table, one row per agent, redrawn in place with plain ANSI escapes when stdout is
  a terminal (colour unless ``NO_COLOR`` is set), printed as plain text blocks otherwise;
- ``--json``: one JSON line per received telemetry sample, gain event and liveliness change;
- ``--prometheus HOST:PORT``: the figures as Prometheus metrics (see
  :mod:`swarm_service.ops.metrics`).

The parts are pure and tested on their own: :func:`~swarm_service.bus.telemetry.parse_telemetry`
(validate one telemetry object field by field, against the one telemetry schema),
:class:`~swarm_service.ops.fleet.AgentRow` / :class:`~swarm_service.ops.fleet.SwarmModel` (the
row model, restart detection and restart-proof totals, shared with the metrics),
:func:`render_table` (fixed-width text) and :func:`telemetry_line` / :func:`gain_line` (JSON
lines).  :func:`run` is the thin shell around a :class:`~swarm_service.bus.SwarmWatcher`.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from types import FrameType
from typing import IO, TYPE_CHECKING, Any

from swarm_service.agent.runlog import strict_dumps
from swarm_service.bus.telemetry import for_operators
from swarm_service.bus.telemetry import is_number as _is_number
from swarm_service.errors import ConfigError, SwarmError
from swarm_service.ops.fleet import (
    TOTALS,
    AgentRow,
    SwarmModel,
)

if TYPE_CHECKING:
    from swarm_service.bus import BusConfig, Message, SwarmWatcher
    from swarm_service.ops.metrics import SwarmMetrics

Clock = Callable[[], float]

ONCE_WAIT_S = 5.0
"""``--once`` without ``--duration-s``: how long to wait for every member's first sample [s]."""
_MAX_TEXT = 16

# ------------------------------------------------------------------ table renderer

_RESET, _RED, _GREEN, _YELLOW, _DIM = "\x1b[0m", "\x1b[31m", "\x1b[32m", "\x1b[33m", "\x1b[2m"
STALE_S = 2.0
"""A row whose latest telemetry is older than this is shown as stale [s]."""


@dataclass(frozen=True)
class Column:
    title: str
    width: int
    left: bool = False
    keep: int = 0
    """Rank when the terminal is too narrow for every column: the lowest go first (0 = the
    first to go); the AGENT column is never dropped."""


COLUMNS = (
    Column("AGENT", 10, True, 99), Column("ROLE", 8, True, 3), Column("MODE", 10, True, 14),
    Column("ARMED", 5, True, 4), Column("ALT_M", 7, False, 15), Column("FERR_CM", 7, False, 16),
    Column("RATE_HZ", 7, False, 8), Column("P99_MS", 7, False, 9), Column("MISSES", 7, False, 13),
    Column("GAIN_OK", 7, False, 11), Column("GAIN_REJ", 8, False, 10),
    Column("UPD_AGE", 8, False, 1), Column("NBR_AGE", 7, False, 2), Column("HB_AGE", 7, False, 5),
    Column("DISK_ERR", 8, False, 0), Column("ZENOH", 5, True, 6),
    Column("HEALTH", 6, True, 7), Column("FAILSAFE", 11, True, 17), Column("SEEN", 6, False, 12),
)  # fmt: skip
"""Error in cm, as the demo's live view and summary show it."""


def fit_columns(width: int | None) -> list[int]:
    """Indices of the columns that fit in ``width`` characters (all when ``None``), in table
    order: the lowest-ranked are dropped first, so a narrow pane keeps who, where and how
    well (AGENT, MODE, ALT_M, FERR_CM, FAILSAFE, MISSES) before the diagnostics."""
    chosen = list(range(len(COLUMNS)))
    if width is None:
        return chosen

    def line(idx: list[int]) -> int:
        return sum(COLUMNS[i].width for i in idx) + len(idx) - 1

    for i in sorted(chosen, key=lambda i: COLUMNS[i].keep):
        if line(chosen) <= width or COLUMNS[i].keep >= 99:
            break
        chosen.remove(i)
    return chosen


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
        _num(100 * v["formation_error_m"] if _is_number(v.get("formation_error_m")) else None,
             ".1f"),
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
                 colour: bool = False, width: int | None = None) -> str:
    """A fixed-width table, one line per agent, after a header line.  ``now`` is the monotonic
    time the ages (SEEN) are computed at.  Cells too wide for their column are cut.  With a
    ``width`` [characters], columns are dropped (:func:`fit_columns`) until every line fits,
    and the title says how many are hidden."""

    def fit(text: str, col: Column) -> str:
        text = text[: col.width]
        return text.ljust(col.width) if col.left else text.rjust(col.width)

    shown = fit_columns(width)
    cols = [COLUMNS[i] for i in shown]
    lines = []
    hidden = len(COLUMNS) - len(shown)
    if width is not None:
        hint = f"{hidden} columns hidden (wider terminal or --json for all)" if hidden else ""
        room = width - len(hint) - 3 if hint else width
        title = " | ".join(t for t in (title[:max(room, 0)], hint) if t)[:width]
    if title:
        lines.append(title)
    head = " ".join(fit(c.title, c) for c in cols)
    lines.append(f"{_DIM}{head}{_RESET}" if colour else head)
    for row in rows:
        cells = []
        all_cells = row_cells(row, now)
        for col, text in zip(cols, (all_cells[i] for i in shown), strict=True):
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


def telemetry_line(row: AgentRow, fields: Mapping[str, object], *, seq: int, sent_at_s: float,
                   received_at_s: float, bad_fields: Sequence[str]) -> str:
    """One ``--json`` line for a telemetry sample: who, when, all its fields as received, the
    monitor's liveliness view and its restart-proof totals."""
    return strict_dumps({
        "type": "telemetry",
        "agent": row.agent,
        "received_at_s": received_at_s,
        "sent_at_s": sent_at_s,
        "seq": seq,
        "alive": row.alive,
        "bad_fields": list(bad_fields),
        "restarts": row.restarts,
        "totals": {**{k: row.total(k) for k in TOTALS},
                   "rejected_by_reason": row.rejected_by_reason()},
        "fields": for_operators(fields),
    }, separators=(",", ":"))


def gain_line(agent: str, *, accepted: bool, reason: str, k_old: Sequence[float],
              k_new: Sequence[float] | None, compute_time_s: float | None, seq: int,
              sent_at_s: float, received_at_s: float) -> str:
    return strict_dumps({
        "type": "gain", "agent": agent, "received_at_s": received_at_s,
        "sent_at_s": sent_at_s, "seq": seq, "accepted": accepted, "reason": reason,
        "k_old": list(k_old), "k_new": None if k_new is None else list(k_new),
        "compute_time_s": compute_time_s,
    }, separators=(",", ":"))


def liveliness_line(agent: str, alive: bool, received_at_s: float) -> str:
    return strict_dumps({"type": "liveliness", "agent": agent, "alive": alive,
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
    headless: bool = False
    """Serve the metrics only: no table (an exporter under systemd would flood its journal)."""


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
    from swarm_service.bus import validate_name
    from swarm_service.bus.settings import OPERATOR, bus_config_for

    cfg = config.load(args.config) if args.config else None
    if cfg is not None:
        swarm = args.swarm or cfg.name
        members = _members(args.members) if args.members else tuple(a.id for a in cfg.agents)
    else:
        if not args.swarm or not args.members:
            raise ConfigError("give --config FILE, or both --swarm NAME and --members a,b,c")
        swarm = args.swarm
        members = _members(args.members)
    try:
        validate_name("--swarm", swarm)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    bus = bus_config_for(cfg, OPERATOR, password_file=getattr(args, "password_file", None),
                         connect=args.connect)
    return swarm, members, bus


def resolve_options(args: argparse.Namespace) -> MonitorOptions:
    """Turn parsed arguments (and the config file, if any) into validated options."""
    swarm, members, bus = resolve_connection(args)
    if not args.interval_s > 0 or not math.isfinite(args.interval_s):
        raise ConfigError(f"--interval-s: expected a number > 0, found {args.interval_s}")
    if args.duration_s is not None and not (args.duration_s > 0
                                            and math.isfinite(args.duration_s)):
        raise ConfigError(f"--duration-s: expected a number > 0, found {args.duration_s}")
    headless = bool(getattr(args, "headless", False))
    if headless and (not args.prometheus or args.json or args.once):
        raise ConfigError("--headless: only with --prometheus, and not with --json or --once")
    return MonitorOptions(
        swarm=swarm, members=members, bus=bus, json=args.json,
        prometheus=parse_host_port(args.prometheus) if args.prometheus else None,
        interval_s=args.interval_s, duration_s=args.duration_s, once=args.once,
        headless=headless,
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
    p.add_argument("--headless", action="store_true",
                   help="with --prometheus: an exporter only, no table on stdout (for systemd)")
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

    def width(self) -> int | None:
        """Columns to fit the table in: the terminal's (asked on every draw, so a resized
        pane is followed; ``$COLUMNS`` overrides it); ``None`` (every column) for a pipe or
        file, whatever ``$COLUMNS`` a parent process left in the environment."""
        if not self.tty:
            return None
        return shutil.get_terminal_size().columns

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
        if self.opts.json or self.opts.headless:
            return
        dropped = self.watcher.counters().dropped_total
        title = table_title(self.opts.swarm, self.model, dropped, self.wall_clock())
        self.screen.draw(render_table(list(self.model.rows.values()), now=self.clock(),
                                      title=title, colour=self.screen.colour,
                                      width=self.screen.width()))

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
    previous: dict[signal.Signals, Any] = {}
    main_thread = threading.current_thread() is threading.main_thread()
    try:
        with _maybe(metrics, opts.prometheus), watcher:
            mon = Monitor(opts, watcher, stream, metrics)

            def on_stop(signum: int, frame: FrameType | None) -> None:
                mon.stop.set()

            if main_thread:
                # Ctrl-C too stops the loop through the event, not as a KeyboardInterrupt: one
                # raised between a lock's acquire and its `with` block leaves the lock held,
                # and the Zenoh callback threads that need it then keep the session from
                # closing (CI, loaded: SIGINT, and the monitor never exited)
                for sig in (signal.SIGINT, signal.SIGTERM):
                    previous[sig] = signal.signal(sig, on_stop)
            return mon.loop()
    except KeyboardInterrupt:  # before the handler is in place
        return 0
    except BrokenPipeError:  # `swarm monitor --json | head`
        # Python's docs' recipe: point stdout at /dev/null so the exit flush stays quiet.
        with suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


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
