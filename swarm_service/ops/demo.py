"""``swarm demo`` and ``swarm launch``.

``demo`` needs nothing but this package: it writes a swarm config with free loopback ports
into a new run folder, starts ``sitl-mock`` and one ``swarm agent`` per drone under the
:class:`~swarm_service.ops.supervisor.Supervisor`, shows a live view from the agents' run
logs, lands everyone after ``--duration`` seconds and prints the summary.

``launch`` runs the agents of an existing config (and optionally the mock) under the same
supervisor until SIGINT/SIGTERM, then has every drone land.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from swarm_service.agent.runlog import read_records, strict_dumps
from swarm_service.errors import ConfigError
from swarm_service.ops.report import merge_events, one_time_base, render, summarise, write_plots
from swarm_service.ops.supervisor import MOCK_SWARM_PARAMS, Supervisor, agent_argv, mock_argv

if TYPE_CHECKING:
    from swarm_service.config import SwarmConfig


def _bindable(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def pick_ports(n_mock: int, n_zenoh: int, rng: random.Random) -> tuple[int, list[int]]:
    """Free loopback ports below the ephemeral range: a mock base (stride 10) and Zenoh ports."""
    for _ in range(1000):
        base = rng.randrange(20000, 30000 - 10 * n_mock, 10)
        if all(_bindable(base + 10 * i) for i in range(n_mock)):
            break
    else:
        raise ConfigError("no free block of loopback ports for the simulated autopilots")
    taken = {base + 10 * i for i in range(n_mock)}
    zen: list[int] = []
    while len(zen) < n_zenoh:
        p = rng.randrange(30000, 32700)
        if p not in taken and p not in zen and _bindable(p):
            zen.append(p)
    return base, zen


MAX_DRONES = 255
"""The most drones a demo can have: one MAVLink SYSID each, 1-255.  Their ports fit too: the
mock's TCP ports (stride 10) in 20000-29999 and one Zenoh port each in 30000-32699."""
DRONES_PER_CPU = 4
"""Above this many drones per CPU, a demo is not expected to keep its agents' loops in real
time on this machine (``swarm bench``'s scale sweep measures the real figure); it says so."""


def drones_note(drones: int, cpus: int | None) -> str | None:
    """A note when ``drones`` is more than this machine is expected to fly in real time."""
    n = cpus or 1
    if drones <= DRONES_PER_CPU * n:
        return None
    return (f"{drones} drones on {n} CPU(s) is above the ~{DRONES_PER_CPU * n} this machine is "
            "expected to fly in real time: expect deadline misses (swarm bench measures it)")


FORMATION_OFFSETS_M = (1.0, -1.0, 2.0, 0.5, -0.5, 1.5)
"""Followers' altitude offsets from the leader, cycled: the leader flies 2-3 m, so every
follower stays at or above 1 m whatever the swarm size (larger swarms repeat offsets; the
vehicles hold different horizontal positions)."""


def demo_config(n_drones: int, mock_base: int, zports: list[int], state_dir: Path,
                learner: str, period_s: float) -> str:
    """A swarm TOML for ``n_drones`` on the mock (pure; unit-tested)."""
    if n_drones < 2:
        raise ConfigError(f"--drones: need at least 2 (a leader and a follower), got {n_drones}")
    ids = ["leader"] + [f"f{i}" for i in range(1, n_drones)]
    lines = ["# written by swarm demo", "version = 1", "", "[swarm]", 'name = "demo"',
             f'state_dir = "{state_dir}"', "", "[timing]", f"period_s = {period_s}",
             # a neighbour's state is used for two periods at least (the default 0.5 s is
             # shorter than that from --period-s 0.25 on)
             f"neighbour_stale_s = {max(0.5, 2 * period_s)}", "",
             "[learner]", f'kind = "{learner}"', ""]
    for i, aid in enumerate(ids):
        off = 0.0 if i == 0 else FORMATION_OFFSETS_M[(i - 1) % len(FORMATION_OFFSETS_M)]
        lines += ["[[agents]]", f'id = "{aid}"', f'role = "{"leader" if i == 0 else "follower"}"',
                  f'mavlink = "tcp:127.0.0.1:{mock_base + 10 * i}"', f"sysid = {i + 1}",
                  f'zenoh_listen = ["tcp/127.0.0.1:{zports[i]}"]']
        if i:
            nbs = ["leader"] + ([ids[i - 1]] if i > 1 else [])
            lines += [f"offset_m = {off}", "neighbours = [" + ", ".join(f'"{n}"' for n in nbs)
                      + "]", "zenoh_connect = [" + ", ".join(
                          f'"tcp/127.0.0.1:{zports[j]}"' for j in range(max(0, i - 2), i)) + "]"]
            if i > 2:  # also reach the leader directly (explicit endpoints, no multicast)
                lines[-1] = lines[-1][:-1] + f', "tcp/127.0.0.1:{zports[0]}"]'
        lines.append("")
    return "\n".join(lines)


class LiveView:
    """A one-line-per-agent status view from the agents' run logs."""

    def __init__(self, run_dir: Path, ids: list[str], stream: Any = sys.stderr) -> None:
        self.run_dir, self.ids, self.stream = run_dir, ids, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self._lines = 0

    def rows(self) -> list[str]:
        out = [f"{'agent':<8}{'t [s]':>7}{'alt [m]':>9}{'ref [m]':>9}{'err [cm]':>10}"
               f"{'updates':>9}{'rejected':>9}{'misses':>8}"]
        for aid in self.ids:
            f = self.run_dir / "agents" / f"{aid}.jsonl"
            recs = one_time_base(read_records(f)) if f.exists() else []
            tel = [r for r in recs if r.get("type") == "telemetry"]
            if not tel:
                last = _last_line(self.run_dir / "agents" / f"{aid}.log")
                out.append(f"{aid:<8}  {last or '(starting)'}"[:100])
                continue
            r = tel[-1]
            rej = sum((r.get("rejected_by_reason") or {}).values())
            err = r.get("formation_error_m")
            ref = r.get("reference_m")
            out.append(f"{aid:<8}{r['t_s']:>7.1f}{r['altitude_m']:>9.2f}"
                       f"{(ref if ref is not None else float('nan')):>9.2f}"
                       f"{(100 * err if err is not None else float('nan')):>10.1f}"
                       f"{r.get('gain_updates_accepted', 0):>9}{rej:>9}"
                       f"{r.get('deadline_misses', 0):>8}")
        return out

    def show(self) -> None:
        rows = self.rows()
        if self.tty and self._lines:
            self.stream.write(f"\x1b[{self._lines}F\x1b[J")
        self.stream.write("\n".join(rows) + "\n")
        self.stream.flush()
        self._lines = len(rows)


def _progress(msg: str) -> None:
    # stderr redirected to a file on a full disk must not stop the supervisor: the drones
    # are flying under it
    with contextlib.suppress(OSError):
        print(f"swarm: {msg}", file=sys.stderr, flush=True)


def write_events(run_dir: Path, report: Callable[[str], None] = _progress) -> bool:
    """``events.jsonl`` of a finished run; a full or read-only disk is reported, not raised
    (the agents' own run logs stay where they are).  True if it was written."""
    try:
        merge_events(run_dir)
    except OSError as e:
        report(f"events.jsonl not written in {run_dir} ({e.strerror}); the agents' run logs "
               f"are in {run_dir / 'agents'}")
        return False
    return True


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT/SIGTERM set while the block runs, instead of killing this process:
    the supervision loop then ends and the supervisor lands every drone.  The previous
    handlers are back afterwards."""
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _add_agents(sup: Supervisor, cfg_path: str | Path, ids: list[str], run_dir: Path,
                extra: list[str]) -> None:
    """One supervised ``swarm agent`` per id, its run log and output in ``agents/``."""
    for aid in ids:
        sup.add(aid, agent_argv(cfg_path, aid, run_dir / "agents" / f"{aid}.jsonl", extra),
                run_dir / "agents" / f"{aid}.log")


def check_demo_args(drones: int, duration_s: float, learner: str, period_s: float,
                    inject_delay_ms: float | None) -> tuple[float, str]:
    """The demo's flags checked before anything is written: the agents' own bounds, named by
    the demo's flags (the config file is written after).  Returns ``(period_s, learner)``
    as the config parser has them."""
    if not 2 <= drones <= MAX_DRONES:
        raise ConfigError(f"--drones: need 2 (a leader and a follower) to {MAX_DRONES} (one "
                          f"MAVLink SYSID each), got {drones}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"--duration: must be > 0, got {duration_s}")
    from swarm_service import config

    period_s = config.check_value("timing.period_s", period_s, "--period-s")
    learner = config.check_value("learner.kind", learner, "--learner")
    if inject_delay_ms is not None:
        config.check_value("learner.inject_delay_ms", inject_delay_ms, "--inject-learner-delay-ms")
    return period_s, learner


@dataclass(frozen=True)
class DemoRun:
    """A demo's run folder with its config written and parsed."""

    run_dir: Path
    cfg_path: Path
    ids: list[str]
    """Agent ids, leader first."""
    mock_base: int
    """TCP port of the mock's first vehicle (the others at +10 each)."""


def new_demo_run(run_dir: Path | None, drones: int, learner: str, period_s: float,
                 rng: random.Random) -> DemoRun:
    """Make a fresh run folder (default ``runs/demo-<time>``) and write its swarm config on
    free loopback ports; a folder that already holds a run is refused."""
    from swarm_service import config

    if run_dir is None:
        run_dir = Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    run_dir = run_dir.resolve()
    if (run_dir / "agents").exists():
        raise ConfigError(f"--run-dir: {run_dir} already holds a run")
    (run_dir / "agents").mkdir(parents=True)
    base, zports = pick_ports(drones, drones, rng)
    cfg_path = run_dir / "swarm.toml"
    cfg_path.write_text(demo_config(drones, base, zports, run_dir / "state", learner, period_s))
    cfg = config.load(cfg_path)  # the same parser as the agents: fail here, not in N children
    return DemoRun(run_dir, cfg_path, [a.id for a in cfg.agents], base)


INTERRUPTED = 130
"""Exit status of a demo stopped by SIGINT/SIGTERM (128 + SIGINT, as a shell reports it)."""

TAKEOFF_TIMEOUT_S = 180.0
"""The demo gives up when not every drone is airborne this long after the start."""


def fly_demo(sup: Supervisor, run: DemoRun, duration_s: float, stop: threading.Event,
             report: Callable[[str], None], view: LiveView | None) -> None:
    """Supervise the started children until ``duration_s`` after every drone is airborne
    (the flight clock starts then), every agent has ended, take-off took too long, or
    ``stop`` is set; the live view, if any, is refreshed once a second."""
    t_end: float | None = None
    t0 = time.monotonic()
    while not stop.is_set():
        sup.poll()
        if t_end is None and all(_last_t(run.run_dir, aid) is not None for aid in run.ids):
            t_end = time.monotonic() + duration_s
            report("all drones airborne; control loops running")
        if t_end is not None and time.monotonic() >= t_end:
            break
        if sup.agents_finished():
            report("every agent has ended before the flight time; stopping")
            break
        if t_end is None and time.monotonic() - t0 > TAKEOFF_TIMEOUT_S:
            report(f"not every drone got airborne within {TAKEOFF_TIMEOUT_S:.0f} s; stopping")
            break
        if view is not None:
            view.show()
        stop.wait(1.0)


def record_demo(run: DemoRun) -> dict[str, Any]:
    """Write the run records (``events.jsonl``, plots, ``summary.json``) and return the
    summary."""
    merge_events(run.run_dir)
    summary = summarise(run.run_dir)
    summary["plots"] = [str(p) for p in write_plots(run.run_dir)]
    summary["config"] = str(run.cfg_path)
    summary["events"] = str(run.run_dir / "events.jsonl")
    (run.run_dir / "summary.json").write_text(strict_dumps(summary, indent=1))
    return summary


def demo_verdict(summary: dict[str, Any], run_dir: Path, as_json: bool) -> int:
    """Print the summary; exit status 1 (and say so on stderr) unless every follower reached
    its formation."""
    if as_json:
        print(strict_dumps(summary))
    else:
        print(render(summary))
        print(f"plots: {run_dir / 'plots'}")
    if not summary["formation_reached"]:
        print("swarm demo: error: formation was not reached by every follower "
              "(see the summary above)", file=sys.stderr)
        return 1
    return 0


def run_demo(drones: int, duration_s: float, learner: str, period_s: float,
             inject_delay_ms: float | None, run_dir: Path | None, as_json: bool,
             seed: int | None, live: bool = True) -> int:
    """``swarm demo``: set up a run folder, fly the mock swarm, land, record, judge."""
    period_s, learner = check_demo_args(drones, duration_s, learner, period_s, inject_delay_ms)
    t_start = time.monotonic()
    run = new_demo_run(run_dir, drones, learner, period_s, random.Random(seed))
    extra: list[str] = []  # agents' progress goes to agents/<id>.log, shown while starting
    if inject_delay_ms is not None:
        extra += ["--inject-learner-delay-ms", str(inject_delay_ms)]
    report = _progress if not as_json else (lambda s: print(f"swarm: {s}", file=sys.stderr))
    note = drones_note(drones, os.cpu_count())
    if note:
        report(f"note: {note}")
    with _stop_on_signals() as stop:
        with Supervisor(report=report) as sup:
            sup.add("sitl-mock", mock_argv(drones, run.mock_base, ready_delay_s=2.0,
                                           seed=seed if seed is not None else 1),
                    run.run_dir / "mock.log", kind="mock")
            _add_agents(sup, run.cfg_path, run.ids, run.run_dir, extra)
            report(f"run folder {run.run_dir}; flying {drones} drones for {duration_s:.0f} s "
                   f"(learner {learner}, {1 / period_s:.0f} Hz)")
            sup.start_all()
            view = LiveView(run.run_dir, run.ids) if live and not as_json else None
            fly_demo(sup, run, duration_s, stop, report, view)
            report("landing every drone")
        summary = record_demo(run)
        if stop.is_set():
            # a flight cut short proves nothing about formation: no verdict, the shell's 130
            report(f"interrupted after {time.monotonic() - t_start:.0f} s; every drone landed; "
                   f"records in {run.run_dir}")
            return INTERRUPTED
    return demo_verdict(summary, run.run_dir, as_json)


def _last_line(path: Path) -> str:
    """Last progress line an agent printed (connecting, EKF/arming waits, take-off)."""
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1].split(": ", 1)[-1] if lines else ""


def _last_t(run_dir: Path, aid: str) -> float | None:
    f = run_dir / "agents" / f"{aid}.jsonl"
    if not f.exists():
        return None
    tel = [r for r in one_time_base(read_records(f)) if r.get("type") == "telemetry"]
    return float(tel[-1]["t_s"]) if tel else None


def mock_signing_args(cfg: SwarmConfig) -> list[str]:
    """``sitl-mock`` arguments giving it the swarm's MAVLink signing key file (one key for
    every vehicle it serves); ``[]`` when signing is off."""
    files = {f.replace("{id}", a.id) if f is not None else None
             for a in cfg.agents for f in [a.signing_key_file or cfg.mavlink.signing_key_file]}
    if files == {None}:
        return []
    if len(files) > 1:
        raise ConfigError("--with-mock: sitl-mock signs with one key for all its vehicles, but "
                          "the agents use different signing_key_file values (or some none)")
    return ["--signing-key-file", str(files.pop())]


def check_mock_params(specs: list[str], instances: int | None = None) -> list[str]:
    """``--mock-param`` values checked before anything starts, by sitl-mock itself
    (``sitl-mock --check-params``, its own parser), so that a typo is a clear error now, not
    a mock that dies under the supervisor."""
    import subprocess

    if not specs:
        return specs
    argv = [*mock_argv(instances or 1, 5760)[:3], "--instances", str(instances or 10**6),
            *(a for spec in specs for a in ("--param", spec)), "--check-params"]
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        raise ConfigError(f"--mock-param: cannot ask sitl-mock to check them ({e})") from None
    if r.returncode != 0:
        lines = r.stderr.strip().splitlines() or ["sitl-mock refused them"]
        why = lines[-1].split("error: ", 1)[-1].removeprefix("argument --param: ")
        raise ConfigError(why.replace("--param", "--mock-param"))
    return specs


def mock_layout(cfg: SwarmConfig) -> tuple[int, int, int]:
    """``(instances, base port, first sysid)`` of the one sitl-mock that can serve every agent
    of ``cfg`` (``--with-mock``): loopback TCP on ports BASE+10*i with consecutive sysids, as
    sitl-mock serves them; anything else is a :class:`ConfigError`."""
    from swarm_service.mavlink.endpoints import EndpointKind, parse_endpoint

    eps = [parse_endpoint(a.mavlink) for a in cfg.agents]
    if not all(e.kind is EndpointKind.TCP and e.host in ("127.0.0.1", "localhost") for e in eps):
        raise ConfigError("--with-mock: every agent's mavlink must be tcp:127.0.0.1:PORT")
    ports = sorted((e.port, a.sysid) for e, a in zip(eps, cfg.agents, strict=True))
    base, sys0 = ports[0]
    for i, (p, sid) in enumerate(ports):
        if p != base + 10 * i or sid != sys0 + i:
            raise ConfigError("--with-mock: agents' ports must be BASE+10*i and their "
                              "sysids consecutive, like sitl-mock serves them")
    return len(ports), base, sys0


def new_launch_run(config_path: str, name: str, run_dir: Path | None) -> Path:
    """The run folder (default ``runs/<name>-<time>``) with ``agents/`` and a copy of the
    config; one that cannot be written is a :class:`ConfigError` now, while nothing flies."""
    run_dir = (run_dir or Path("runs") / time.strftime(f"{name}-%Y%m%d-%H%M%S")).resolve()
    try:
        (run_dir / "agents").mkdir(parents=True, exist_ok=True)
        (run_dir / "swarm.toml").write_text(Path(config_path).read_text())
    except OSError as e:
        raise ConfigError(f"--run-dir {run_dir}: cannot write the run folder "
                          f"({e.strerror})") from None
    return run_dir


def _report_logs(sup: Supervisor) -> None:
    """Where each child writes its output (and each agent its run log)."""
    for c in sup.children:
        runlog = c.log_path.with_suffix(".jsonl") if c.kind == "agent" else None
        _progress(f"{c.name}: log {c.log_path}"
                  + (f", run log {runlog}" if runlog is not None else ""))


def supervise_until_stopped(sup: Supervisor, stop: threading.Event) -> None:
    """Poll the children (restarting crashed agents) until ``stop`` is set or every agent
    has ended."""
    while not stop.is_set():
        sup.poll()
        if sup.agents_finished():
            _progress("every agent has ended (landed, or given up on); stopping")
            break
        stop.wait(0.5)


def run_launch(config_path: str, with_mock: bool, run_dir: Path | None,
               extra_agent_args: list[str], mock_params: list[str] | None = None) -> int:
    """``swarm launch``: supervise the config's agents until SIGINT/SIGTERM."""
    from swarm_service import config

    cfg = config.load(config_path)
    mock_params = mock_params or []
    if mock_params and not with_mock:
        raise ConfigError("--mock-param needs --with-mock")
    check_mock_params(mock_params, len(cfg.agents))
    run_dir = new_launch_run(config_path, cfg.name, run_dir)
    layout = mock_layout(cfg) if with_mock else None
    with _stop_on_signals() as stop, Supervisor(report=_progress) as sup:
        if layout is not None:
            instances, base, sys0 = layout
            sup.add("sitl-mock", mock_argv(instances, base, sys0,
                                           state_dir=run_dir / "mock-state",
                                           extra=mock_signing_args(cfg),
                                           params=[*MOCK_SWARM_PARAMS, *mock_params]),
                    run_dir / "mock.log", kind="mock")
        _add_agents(sup, config_path, [a.id for a in cfg.agents], run_dir, extra_agent_args)
        sup.start_all()
        _report_logs(sup)
        supervise_until_stopped(sup, stop)
        _progress("stopping: every drone lands first")
    if write_events(run_dir):
        _progress(f"run records in {run_dir} (swarm report {run_dir})")
    return 0
