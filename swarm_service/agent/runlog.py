"""The agent's run log: JSON lines, one object per line.

Each line is written with a single ``write`` of the whole line to a file opened for appending
(a crash leaves at most a final line without its newline, which readers skip), so
``swarm report`` never sees half a record followed by another.

A full or read-only disk never stops the agent: the log degrades instead.  A record that
cannot be written (``ENOSPC``, ``EROFS``, ``EIO``, ...) is dropped and counted in
``write_errors`` (the agent's ``log_write_errors``); the first failure of a streak is reported
once through ``warn``; every later record tries again, and the first one that gets through is
preceded by a ``log_gap`` record saying how many were lost.  A log that cannot even be opened
(a read-only state directory) is retried every ``retry_s``.  A short write is continued; a
partial line left by a failing one is ended by the next write, so readers skip it.
"""

from __future__ import annotations

import errno
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


def json_safe(o: Any) -> Any:
    """``o`` as strict JSON can hold it: non-finite floats become ``None`` (null), tuples
    lists, recursively.  Run-log records and ``summary.json`` are written through it."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, Mapping):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if hasattr(o, "tolist") and hasattr(o, "dtype"):  # numpy scalars and arrays
        return json_safe(o.tolist())
    return o


def strict_dumps(o: Any, **kw: Any) -> str:
    """``o`` as strict JSON (RFC 8259): non-finite numbers as ``null``, never ``NaN`` or
    ``Infinity``, which strict parsers (JavaScript's, jq's) reject.  Raises ``ValueError``
    for anything :func:`json_safe` did not make finite."""
    return json.dumps(json_safe(o), allow_nan=False, **kw)


class RunLog:
    def __init__(self, path: str | Path, agent_id: str,
                 warn: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, retry_s: float = 5.0,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.agent = agent_id
        self.write_errors = 0
        """Records dropped because they could not be written (telemetry: log_write_errors)."""
        self.last_error = ""
        self._warn = warn or (lambda s: None)
        self._clock = clock
        self._wall_clock = wall_clock
        """The records' ``t`` [s since the epoch]."""
        self._retry_s = retry_s
        self._fd: int | None = None
        self._closed = False
        self._next_open_s = -math.inf
        self._torn = False
        """The file ends inside a line (a crash, or a write that failed half-way)."""
        self._lost_in_streak = 0
        self._failing = False
        self._open()

    def _open(self) -> bool:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC,
                         0o644)
        except OSError as e:
            self._next_open_s = self._clock() + self._retry_s
            self._failed("cannot be opened", e)
            return False
        self._fd = fd
        # the previous process died mid-line: end that line, so that our first record is
        # not glued onto it (read_records skips the torn line, not ours)
        self._torn = _ends_torn(self.path)
        return True

    def _failed(self, what: str, e: OSError) -> None:
        self.last_error = e.strerror or str(e)
        if not self._failing:
            self._failing = True
            self._warn(f"run log {self.path} {what} ({self.last_error}); flying on with "
                       "logging degraded: records are dropped and counted "
                       "(log_write_errors) until it can be written again")

    def _append(self, line: bytes) -> None:
        """Append one whole line (after a newline ending a torn one); raises ``OSError``."""
        assert self._fd is not None
        data = (b"\n" + line) if self._torn else line
        done = 0
        try:
            while done < len(data):
                n = os.write(self._fd, data[done:])
                if n <= 0:
                    raise OSError(errno.ENOSPC, "write made no progress")
                done += n
        finally:
            if done:
                self._torn = data[done - 1] != 0x0A  # '\n'

    def _encode(self, kind: str, fields: dict[str, Any]) -> bytes:
        rec = {"t": self._wall_clock(), "agent": self.agent, "type": kind, **json_safe(fields)}
        return (json.dumps(rec, separators=(",", ":"), allow_nan=False) + "\n").encode()

    def write(self, kind: str, **fields: Any) -> None:
        """Append one record; never raises ``OSError`` (see the module docstring)."""
        if self._closed:
            return
        line = self._encode(kind, fields)
        if self._fd is None and (self._clock() < self._next_open_s or not self._open()):
            self._lost()
            return
        if self._failing:  # one write: the gap record and the first record after it
            line = self._encode("log_gap", {"lost_records": self._lost_in_streak,
                                            "error": self.last_error}) + line
        try:
            self._append(line)
        except OSError as e:
            self._lost()
            self._failed("cannot be written", e)
            return
        if self._failing:
            self._failing = False
            self._warn(f"run log {self.path} is written again ({self._lost_in_streak} "
                       "records were lost)")
            self._lost_in_streak = 0

    def _lost(self) -> None:
        self.write_errors += 1
        self._lost_in_streak += 1

    def close(self) -> None:
        self._closed = True
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def _ends_torn(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            if f.tell() == 0:
                return False
            f.seek(-1, 2)
            return f.read(1) != b"\n"
    except OSError:
        return False


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """Read a run log; a torn last line (no newline / bad JSON) is skipped, not fatal."""
    out: list[dict[str, Any]] = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if not line.endswith("\n"):
                break
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if isinstance(rec, dict):
                out.append(rec)
    return out
