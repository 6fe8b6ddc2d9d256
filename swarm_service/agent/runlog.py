"""The agent's run log: JSON lines, one object per line, line-buffered.

Each line is written with a single ``write`` of the whole line (a crash leaves at most a
final line without its newline, which readers skip), so ``swarm report`` never sees half a
record followed by another.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import IO, Any


def _clean(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


class RunLog:
    def __init__(self, path: str | Path, agent_id: str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.agent = agent_id
        self._f: IO[str] | None = open(self.path, "a", buffering=1, encoding="utf-8")  # noqa: SIM115
        if _ends_torn(self.path):
            # the previous process died mid-line: end that line, so that our first record
            # is not glued onto it (read_records skips the torn line, not ours)
            self._f.write("\n")

    def write(self, kind: str, **fields: Any) -> None:
        if self._f is None:
            return
        rec = {"t": time.time(), "agent": self.agent, "type": kind, **_clean(fields)}
        self._f.write(json.dumps(rec, separators=(",", ":"), allow_nan=False) + "\n")

    def close(self) -> None:
        f, self._f = self._f, None
        if f is not None:
            f.close()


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
