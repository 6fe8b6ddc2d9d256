"""Process supervision for ``swarm launch`` and ``swarm demo``.

* argv builders are pure functions (:func:`agent_argv`, :func:`mock_argv`);
* :class:`Supervisor` starts a set of processes all-or-none, restarts a child that exits
  unexpectedly with exponential backoff, gives up on a crash loop and reports it, and on
  shutdown stops them in order: agents first (SIGTERM → they land and exit), then the mock;
  anything still alive after its grace period gets SIGKILL.
* A crash loop is either too many exits in a window (``crash_loop``: a child dying at once),
  or, for an agent, ``failed_runs`` non-zero exits in a row of runs that never reached flight,
  however long each lasted (an agent pointed at the wrong autopilot times out after 30 s,
  again and again).  An agent says it reached flight by writing ``READY=1`` to the pipe it
  gets in ``SWARM_READY_FD`` (:mod:`swarm_service.agent.readiness`); such a run resets the
  count, whatever its exit status.
* A child's log that cannot be opened (a full or read-only disk) does not stop the
  supervisor: the child starts with its output discarded, and that is reported.
* An agent that exits with status 0 has *finished*: it landed (on a ``land`` command, after
  losing the leader, or because its vehicle disarmed under it) and is never restarted — a
  restarted agent over a landed vehicle would arm it and take off again.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from swarm_service.agent.readiness import READY_FD_ENV
from swarm_service.errors import SwarmError


class LaunchError(SwarmError, RuntimeError):
    """A process could not be started (or died at once); nothing was left running."""


def agent_argv(config_path: str | Path, agent_id: str, log_path: str | Path,
               extra: Sequence[str] = ()) -> list[str]:
    """``swarm agent`` command line for one drone (uses this interpreter)."""
    return [sys.executable, "-m", "swarm_service.cli", "agent", "--config", str(config_path),
            "--id", agent_id, "--log", str(log_path), *extra]


MOCK_SWARM_PARAMS: tuple[str, ...] = ("GUID_TIMEOUT=1",)
"""Parameters ``swarm demo`` and ``swarm launch --with-mock`` give the mock: what
deploy/README.md asks of a real ArduCopter in a swarm.  With ArduPilot's default
GUID_TIMEOUT of 3 s, a vehicle whose agent dies keeps flying the last acceleration target for
3 s (seen: a follower killed while commanding -0.7 m/s² came down from 1.6 m before its
restarted agent could take over)."""


def mock_argv(instances: int, base_port: int, sysid_base: int = 1, ready_delay_s: float = 2.0,
              seed: int | None = None, state_dir: str | Path | None = None,
              extra: Sequence[str] = (), params: Sequence[str] = MOCK_SWARM_PARAMS) -> list[str]:
    """``sitl-mock`` command line; ``params`` are ``[I:]NAME=V`` set at start (later ones
    win, so a caller's own values go after the defaults)."""
    argv = [sys.executable, "-m", "sitl_mock", "--instances", str(instances), "--base-port",
            str(base_port), "--sysid-base", str(sysid_base), "--ready-delay", str(ready_delay_s)]
    for p in params:
        argv += ["--param", p]
    if seed is not None:
        argv += ["--seed", str(seed)]
    if state_dir is not None:
        argv += ["--state-dir", str(state_dir)]
    return [*argv, *extra]


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    kind: str = "agent"
    """"agent" children are stopped first (they land); "mock" last."""
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    restart_times: deque[float] = field(default_factory=lambda: deque(maxlen=32))
    next_start_s: float | None = None
    gave_up: bool = False
    finished: bool = False
    """An agent that exited with status 0: its flight is over (it landed); not restarted."""
    exit_codes: list[int] = field(default_factory=list)
    ready_fd: int | None = None
    """Read end of the pipe the running agent writes ``READY=1`` to (agents only)."""
    reached_flight: bool = False
    """The current (or last) run said ``READY=1``."""
    failed_runs: int = 0
    """Non-zero exits in a row of runs that never reached flight."""


PROGRESS_S = 5.0
"""While agents land on stop: period of the "landing: waiting for ..." line [s]."""


class Supervisor:
    """Owns child processes; use as a context manager (always stops everything)."""

    def __init__(self, report: Callable[[str], None] | None = None,
                 backoff_s: tuple[float, float] = (1.0, 30.0),
                 crash_loop: tuple[int, float] = (5, 60.0),
                 agent_grace_s: float = 60.0, mock_grace_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic, failed_runs: int = 5) -> None:
        self.children: list[Child] = []
        self.report = report or (lambda s: None)
        self.backoff_s = backoff_s
        self.crash_loop = crash_loop
        self.failed_runs = failed_runs
        self.agent_grace_s = agent_grace_s
        self.mock_grace_s = mock_grace_s
        self.clock = clock
        self.stopping = False

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def add(self, name: str, argv: list[str], log_path: Path, kind: str = "agent") -> Child:
        c = Child(name, argv, Path(log_path), kind)
        self.children.append(c)
        return c

    def _open_log(self, c: Child) -> IO[bytes] | int:
        try:
            c.log_path.parent.mkdir(parents=True, exist_ok=True)
            return open(c.log_path, "ab")  # closed by _spawn once the child has it
        except OSError as e:
            self.report(f"{c.name}: log {c.log_path} cannot be opened ({e.strerror}); its "
                        "output is discarded")
            return subprocess.DEVNULL

    def _spawn(self, c: Child) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop(READY_FD_ENV, None)
        self._close_ready(c)
        c.reached_flight = False
        write_end: int | None = None
        if c.kind == "agent":
            c.ready_fd, write_end = os.pipe()
            os.set_blocking(c.ready_fd, False)
            env[READY_FD_ENV] = str(write_end)
        try:
            out = self._open_log(c)
            try:
                c.proc = subprocess.Popen(c.argv, stdout=out, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, start_new_session=True,
                                          env=env, pass_fds=() if write_end is None
                                          else (write_end,))
            finally:
                if not isinstance(out, int):
                    out.close()
        finally:
            if write_end is not None:
                os.close(write_end)  # the child holds it now; EOF when it closes it

    def _read_ready(self, c: Child) -> None:
        """Take what the agent wrote to its readiness pipe (never blocks)."""
        while c.ready_fd is not None:
            try:
                data = os.read(c.ready_fd, 256)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if b"READY=1" in data and not c.reached_flight:
                c.reached_flight = True
                c.failed_runs = 0
                self.report(f"{c.name} is flying (its control loop runs)")
            if not data:  # EOF: the agent closed it (after READY) or exited
                self._close_ready(c)

    @staticmethod
    def _close_ready(c: Child) -> None:
        fd, c.ready_fd = c.ready_fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def start_all(self, settle_s: float = 1.0) -> None:
        """Start every child; if any fails to start or dies within ``settle_s``, stop all."""
        try:
            for c in self.children:
                self._spawn(c)
                self.report(f"started {c.name} (pid {c.proc.pid if c.proc else '?'}), "
                            f"log {c.log_path}")
            deadline = self.clock() + settle_s
            while self.clock() < deadline:
                for c in self.children:
                    assert c.proc is not None
                    rc = c.proc.poll()
                    if rc is not None:
                        tail = _tail(c.log_path)
                        raise LaunchError(f"{c.name} exited with status {rc} at start-up: "
                                          f"{tail}")
                time.sleep(0.05)
        except BaseException:
            self.stop()
            raise

    def poll(self) -> None:
        """Restart children that died (with backoff); give up on crash loops."""
        if self.stopping:
            return
        now = self.clock()
        for c in self.children:
            if c.gave_up or c.finished or c.proc is None:
                if c.proc is None and c.next_start_s is not None and now >= c.next_start_s:
                    c.next_start_s = None
                    self._spawn(c)
                    self.report(f"restarted {c.name} (restart #{c.restarts}), log {c.log_path}")
                continue
            self._read_ready(c)
            rc = c.proc.poll()
            if rc is None:
                continue
            self._read_ready(c)  # what it wrote before it exited
            self._close_ready(c)
            c.exit_codes.append(rc)
            c.proc = None
            if rc == 0 and c.kind == "agent":
                c.finished = True
                self.report(f"{c.name} finished (status 0: its drone landed); not restarting")
                continue
            if c.kind == "agent" and not c.reached_flight:
                c.failed_runs += 1
            n, window = self.crash_loop
            c.restart_times.append(now)
            recent = [t for t in c.restart_times if now - t <= window]
            if len(recent) > n:
                c.gave_up = True
                self.report(f"{c.name}: crash loop ({len(recent)} exits in {window:.0f} s, last "
                            f"status {rc}); not restarting. Last output: {_tail(c.log_path)}")
                continue
            if c.failed_runs >= self.failed_runs:
                c.gave_up = True
                self.report(f"{c.name}: crash loop ({c.failed_runs} non-zero exits in a row "
                            f"without ever reaching flight, last status {rc}); not "
                            f"restarting. Last output: {_tail(c.log_path)}")
                continue
            delay = min(self.backoff_s[0] * 2 ** c.restarts, self.backoff_s[1])
            c.restarts += 1
            c.next_start_s = now + delay
            self.report(f"{c.name} exited with status {rc}; restarting in {delay:.1f} s")

    def agents_finished(self) -> bool:
        """Every agent has finished its flight (exited 0) or was given up on."""
        agents = [c for c in self.children if c.kind == "agent"]
        return bool(agents) and all(c.finished or c.gave_up for c in agents)

    def alive(self, name: str) -> bool:
        c = self.child(name)
        return c.proc is not None and c.proc.poll() is None

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    def stop(self) -> None:
        """Agents first (SIGTERM: they land), then the rest; SIGKILL after the grace period.
        While agents land it says which ended and, every :data:`PROGRESS_S`, which it still
        waits for (a landing takes seconds: silence there looks like a hang)."""
        self.stopping = True
        for kind, grace in (("agent", self.agent_grace_s), ("mock", self.mock_grace_s)):
            group = [c for c in self.children if c.kind == kind and c.proc is not None]
            running = [c for c in group if c.proc is not None and c.proc.poll() is None]
            for c in running:
                assert c.proc is not None
                c.proc.send_signal(signal.SIGTERM)
            for c in self._wait_ended(running, grace, progress=kind == "agent"):
                assert c.proc is not None
                self.report(f"{c.name} did not stop within {grace:.0f} s; killing it")
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(c.proc.pid, signal.SIGKILL)
                c.proc.wait(10)
            for c in group:
                assert c.proc is not None
                if c.proc.returncode is not None:
                    c.exit_codes.append(c.proc.returncode)
        for c in self.children:
            self._close_ready(c)

    def _wait_ended(self, pending: list[Child], grace_s: float, progress: bool) -> list[Child]:
        """Wait up to ``grace_s`` for ``pending`` to end; returns those still running."""
        start = self.clock()
        next_note = start + PROGRESS_S
        while pending and self.clock() - start < grace_s:
            first = pending[0].proc
            assert first is not None
            with contextlib.suppress(subprocess.TimeoutExpired):
                first.wait(max(0.01, min(0.2, grace_s - (self.clock() - start))))
            ended = [c for c in pending if c.proc is not None and c.proc.poll() is not None]
            pending = [c for c in pending if c not in ended]
            if progress:
                for c in ended:
                    assert c.proc is not None
                    self.report(f"{c.name} stopped (status {c.proc.returncode})")
                if pending and self.clock() >= next_note:
                    self.report(f"landing: waiting for {', '.join(c.name for c in pending)} "
                                f"({self.clock() - start:.0f} s of {grace_s:.0f} s)")
                    next_note += PROGRESS_S
        return pending


def _tail(path: Path, n: int = 400) -> str:
    try:
        data = path.read_bytes()[-n:]
    except OSError:
        return ""
    return data.decode("utf-8", "replace").strip().replace("\n", " | ")
