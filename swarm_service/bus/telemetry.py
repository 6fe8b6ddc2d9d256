"""The telemetry schema: which fields an agent's ``telemetry`` message carries and of what
kind, written once.  The agent publishes them (``Agent.telemetry()``); ``swarm monitor`` and
its Prometheus metrics read them through :func:`parse_telemetry` (a field that is missing or
badly typed is skipped and named, never trusted).  A telemetry message may carry more fields
than this table (``--json`` passes them through); these are the ones operators' tools use.

Adding a field is one row of :data:`TELEMETRY_FIELDS`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

MAX_REASONS = 32
"""Bound on distinct rejection reasons per agent (labels of a Prometheus counter)."""
_REASON_RE = re.compile(r"[A-Za-z0-9_.-]{1,32}")


def is_number(v: object) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _number(v: object) -> Any:
    return float(v) if is_number(v) else None  # type: ignore[arg-type]


def _count(v: object) -> Any:
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def _bool(v: object) -> Any:
    return v if isinstance(v, bool) else None


def _text(v: object) -> Any:
    return v if isinstance(v, str) else None


def _reasons(v: object) -> Any:
    if not isinstance(v, Mapping) or len(v) > MAX_REASONS:
        return None
    ok = all(isinstance(r, str) and _REASON_RE.fullmatch(r) and _count(n) is not None
             for r, n in v.items())
    return dict(v) if ok else None


def _ages(v: object) -> Any:
    if not isinstance(v, Mapping) or not all(isinstance(k, str) and is_number(a)
                                             for k, a in v.items()):
        return None
    return {k: float(a) for k, a in v.items()}


def _names(v: object) -> Any:
    return list(v) if isinstance(v, list) and all(isinstance(s, str) for s in v) else None


def _vector(v: object) -> Any:
    return [float(x) for x in v] if isinstance(v, list) and all(is_number(x) for x in v) \
        else None


KINDS: Mapping[str, Callable[[object], Any]] = MappingProxyType({
    "number": _number, "count": _count, "bool": _bool, "text": _text, "reasons": _reasons,
    "ages": _ages, "names": _names, "vector": _vector,
})
"""Field kind -> its check: the clean value, or ``None`` for a wrong type or range
(number: finite, as float; count: int >= 0; reasons: ``{reason: count}``, at most
:data:`MAX_REASONS`; ages: ``{agent: seconds}``; names: list of strings; vector: numbers)."""


@dataclass(frozen=True)
class TelemetryField:
    name: str
    kind: str
    """A key of :data:`KINDS`."""
    optional: bool = False
    """Only followers publish it (the leader has no learned gain), or older agents do not
    publish it yet: its absence is not a bad sample."""


TELEMETRY_FIELDS: tuple[TelemetryField, ...] = tuple(TelemetryField(*row) for row in (
    ("role", "text"), ("mode", "text"), ("armed", "bool"), ("altitude_m", "number"),
    ("formation_error_m", "number"), ("formation_error_raw_leader_m", "number", True),
    ("ticks", "count"), ("overruns", "count"), ("skipped", "count"),
    ("tick_p50_ms", "number"), ("tick_p99_ms", "number"), ("tick_rate_hz", "number"),
    ("deadline_misses", "count"), ("gain_updates_accepted", "count"),
    ("gain_updates_rejected", "count"), ("rejected_by_reason", "reasons"),
    ("learner_frozen", "bool"), ("learner_dropped_samples", "count"),
    ("last_update_age_s", "number"), ("neighbour_age_s", "ages"),
    ("heartbeat_age_s", "number"), ("position_age_s", "number"), ("healthy", "bool"),
    ("learner", "text"), ("bus_dropped", "count"), ("zenoh_alive", "names"),
    ("K", "vector", True), ("gain_rel_err", "number", True), ("failsafe", "text", True),
    ("learner_frozen_reason", "text", True), ("learner_error", "text", True),
    ("gain_save_errors", "count", True), ("log_write_errors", "count", True),
))  # fmt: skip
"""Every telemetry field operators' tools read, with its kind."""


NEVER_IS_NEGATIVE = ("last_update_age_s",)
"""Ages an agent sends as -1 when the event never happened (no gain update yet)."""


def for_operators(fields: Mapping[str, object]) -> dict[str, object]:
    """A telemetry object as operators' JSON shows it: "never" (the wire's -1) as ``None``
    (null), every other field as received."""
    out = dict(fields)
    for name in NEVER_IS_NEGATIVE:
        v = out.get(name)
        if isinstance(v, int | float) and is_number(v) and v < 0:
            out[name] = None
    return out


def parse_telemetry(fields: Mapping[str, object]) -> tuple[dict[str, Any], list[str]]:
    """Validate one telemetry object field by field.

    Returns the clean values of the known fields that are present and well typed, and the
    names of the fields that are missing (required ones only) or badly typed, sorted.  Unknown
    fields are ignored here.
    """
    clean: dict[str, Any] = {}
    bad: list[str] = []
    for f in TELEMETRY_FIELDS:
        if f.name not in fields:
            if not f.optional:
                bad.append(f.name)
            continue
        value = KINDS[f.kind](fields[f.name])
        if value is None:
            bad.append(f.name)
        else:
            clean[f.name] = value
    return clean, sorted(bad)
