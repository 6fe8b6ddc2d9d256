"""The gain store: the last accepted gain and learner state, written so that a SIGKILL at any
moment loses nothing that was accepted before the last completed save.

Format: ``gain.json`` is a JSON object ``{"format": "swarm-gain", "version": 1, "agent",
"generation", "saved_unix_s", "payload": {...}, "sha256"}`` where ``sha256`` is over the
canonical JSON of the other fields.  A save writes ``gain.json.tmp``, fsyncs it, moves the
current ``gain.json`` to ``gain.json.prev`` and the new file into place (both ``os.replace``),
then fsyncs the directory.  A load verifies the checksum and falls back to ``gain.json.prev``
when the newest file is torn, corrupt or from another agent.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
    def __init__(self, directory: str | Path, agent_id: str) -> None:
        self.dir = Path(directory)
        self.agent = agent_id
        self.path = self.dir / "gain.json"
        self.prev = self.dir / "gain.json.prev"
        self.generation = 0
        self.rejected_files: list[str] = []

    def save(self, payload: dict[str, Any]) -> int:
        """Atomically persist ``payload`` (JSON-able, finite); returns its generation."""
        if not _finite(payload):
            raise ValueError("gain store: refusing to save non-finite values")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.generation += 1
        doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "agent": self.agent,
                               "generation": self.generation, "saved_unix_s": time.time(),
                               "payload": payload}
        doc["sha256"] = _digest(doc)
        tmp = self.dir / "gain.json.tmp"
        data = json.dumps(doc, allow_nan=False).encode()
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        if self.path.exists():
            os.replace(self.path, self.prev)
        os.replace(tmp, self.path)
        dfd = os.open(self.dir, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
        return self.generation

    def _read(self, p: Path) -> StoredGain | None:
        try:
            doc = json.loads(p.read_bytes())
        except (OSError, ValueError):
            if p.exists():
                self.rejected_files.append(f"{p.name}: unreadable or torn")
            return None
        ok = (isinstance(doc, dict) and doc.get("format") == FORMAT
              and doc.get("version") == VERSION and doc.get("agent") == self.agent
              and isinstance(doc.get("payload"), dict) and doc.get("sha256") == _digest(doc)
              and isinstance(doc.get("generation"), int))
        if not ok:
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
