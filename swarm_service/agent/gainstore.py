"""The gain store: the last accepted gain and learner state, written so that a SIGKILL at any
moment loses nothing that was accepted before the last completed save.

Format: ``gain.json`` is a JSON object ``{"format": "swarm-gain", "version": 1, "agent",
"generation", "saved_unix_s", "payload": {...}, "sha256"}`` where ``sha256`` is over the
canonical JSON of the other fields.  A save writes ``gain.json.tmp`` (every byte: a short
write is continued, a failing one fails the save), fsyncs it and reads it back; only a record
known complete on disk moves the current ``gain.json`` to ``gain.json.prev`` and itself into
place (both ``os.replace``), then the directory is fsynced.  A failed save (``ENOSPC``,
``EROFS``, ...) raises ``OSError`` after removing the temporary file: both generations on disk
are left exactly as they were.  A ``gain.json`` that is not an intact record is never rotated
to ``.prev`` (it would push out the last good one).  A load verifies the checksum and falls
back to ``gain.json.prev`` when the newest file is torn, corrupt or from another agent.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm_service.durable import write_verified

FORMAT = "swarm-gain"
VERSION = 1


@dataclass(frozen=True)
class StoredGain:
    generation: int
    saved_unix_s: float
    payload: dict[str, Any]
    source: str
    """Which file it came from ("gain.json" or "gain.json.prev")."""


def _digest(obj: dict[str, Any]) -> str:
    body = {k: v for k, v in obj.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"),
                                     allow_nan=False).encode()).hexdigest()


def _finite(o: Any) -> bool:
    if isinstance(o, float):
        return math.isfinite(o)
    if isinstance(o, dict):
        return all(_finite(v) for v in o.values())
    if isinstance(o, list):
        return all(_finite(v) for v in o)
    return True


class GainStore:
    def __init__(self, directory: str | Path, agent_id: str,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.dir = Path(directory)
        self._wall_clock = wall_clock
        """``saved_unix_s`` of each record [s since the epoch]."""
        self.agent = agent_id
        self.path = self.dir / "gain.json"
        self.prev = self.dir / "gain.json.prev"
        self.generation = 0
        self.rejected_files: list[str] = []

    def save(self, payload: dict[str, Any]) -> int:
        """Atomically persist ``payload`` (JSON-able, finite); returns its generation.

        Raises ``OSError`` when the record could not be written completely (full or
        read-only disk); the files in place are then untouched and the generation is not
        used up.
        """
        if not _finite(payload):
            raise ValueError("gain store: refusing to save non-finite values")
        generation = self.generation + 1
        doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "agent": self.agent,
                               "generation": generation, "saved_unix_s": self._wall_clock(),
                               "payload": payload}
        doc["sha256"] = _digest(doc)
        data = json.dumps(doc, allow_nan=False).encode()
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.dir / "gain.json.tmp"
        try:
            write_verified(tmp, data)
            # the new record is complete and on disk: only now touch what is in place
            if self._intact(self.path):
                os.replace(self.path, self.prev)
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        self.generation = generation  # in place: the next save must not reuse its number
        dfd = os.open(self.dir, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
        return generation

    def _intact(self, p: Path) -> bool:
        try:
            return self._check(json.loads(p.read_bytes()))
        except (OSError, ValueError):
            return False

    def _check(self, doc: Any) -> bool:
        return (isinstance(doc, dict) and doc.get("format") == FORMAT
                and doc.get("version") == VERSION and doc.get("agent") == self.agent
                and isinstance(doc.get("payload"), dict) and doc.get("sha256") == _digest(doc)
                and isinstance(doc.get("generation"), int))

    def _read(self, p: Path) -> StoredGain | None:
        try:
            doc = json.loads(p.read_bytes())
        except (OSError, ValueError):
            if p.exists():
                self.rejected_files.append(f"{p.name}: unreadable or torn")
            return None
        if not self._check(doc):
            self.rejected_files.append(f"{p.name}: bad format, agent, version or checksum")
            return None
        return StoredGain(int(doc["generation"]), float(doc.get("saved_unix_s", 0.0)),
                          doc["payload"], p.name)

    def load(self) -> StoredGain | None:
        """The newest intact record, or None if there is none."""
        self.rejected_files = []
        for p in (self.path, self.prev):
            g = self._read(p)
            if g is not None:
                self.generation = max(self.generation, g.generation)
                return g
        return None

