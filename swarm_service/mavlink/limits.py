"""What an autopilot enforces on a vertical acceleration target, read from its parameters.

The agent reads these at start-up and keeps its command inside them (``agent/envelope.py``).
This module holds the flight-stack-neutral part: the :class:`AutopilotLimits` value, the
conservative fallback and the polite parameter reader.  Which parameters a flight stack has
and how they turn into limits is its profile's business
(:mod:`swarm_service.mavlink.profiles.arducopter`, :mod:`~swarm_service.mavlink.profiles.px4`):
ask ``profile.read_limits(read)``.  Parameter names and units are the flight stack's; the
values here are SI.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

GRAVITY_MPS2 = 9.80665

ParamRead = Callable[[str], float | None]
"""Read one parameter by name (e.g. ``VehicleLink.read_param``); None: not answered."""


@dataclass(frozen=True)
class AutopilotLimits:
    """The vertical limits an autopilot enforces (None / inf: it enforces none)."""

    jerk_mps3: float = math.inf
    accel_up_mps2: float = math.inf
    accel_down_mps2: float = math.inf
    climb_max_mps: float = math.inf
    descent_max_mps: float = math.inf
    setpoint_timeout_s: float | None = None
    fence_alt_max_m: float | None = None
    """The autopilot's own altitude fence, when enabled."""
    gcs_failsafe: bool = False
    gcs_sysid: int | None = None
    source: str = "autopilot"
    """``autopilot`` (read), ``partly read`` or ``fallback`` (nothing could be read)."""
    missing: tuple[str, ...] = ()


CONSERVATIVE = AutopilotLimits(jerk_mps3=5.0, accel_up_mps2=2.5, accel_down_mps2=2.5,
                               climb_max_mps=1.5, descent_max_mps=1.0, source="fallback")
"""Used when the autopilot's parameters cannot be read: ArduCopter's default jerk
(``PSC_JERK_Z`` = 5 m/s³), ±2.5 m/s² (PILOT_ACCEL_Z), and climb/descent rates below both
stacks' defaults."""


def fallback(missing: tuple[str, ...]) -> AutopilotLimits:
    """:data:`CONSERVATIVE`, saying which parameters were not read."""
    return AutopilotLimits(**{**CONSERVATIVE.__dict__, "missing": missing})


def finite(p: Mapping[str, float | None], name: str) -> float | None:
    """The finite value read for ``name``, else None."""
    v = p.get(name)
    return float(v) if v is not None and math.isfinite(v) else None


def positive(p: Mapping[str, float | None], name: str, scale: float = 1.0) -> float:
    """``scale`` times the value read for ``name`` when it is finite and > 0, else inf."""
    v = finite(p, name)
    return v * scale if v is not None and v > 0 else math.inf


def missing_names(p: Mapping[str, float | None], names: Iterable[str]) -> tuple[str, ...]:
    """The ``names`` with no finite value in ``p``."""
    return tuple(n for n in names if finite(p, n) is None)


def read_values(read: ParamRead, names: Sequence[str]) -> dict[str, float | None]:
    """``read(name)`` for each of ``names``; stops asking after two unanswered names in a
    row at the start (an autopilot that answers no parameter request costs seconds, not a
    minute)."""
    values: dict[str, float | None] = {}
    for i, n in enumerate(names):
        values[n] = read(n)
        if i == 1 and values[names[0]] is None and values[n] is None:
            break
    return values


def read_first(read: ParamRead, names: Iterable[str]) -> float | None:
    """The value of the first of ``names`` (aliases of one parameter) that is answered."""
    for n in names:
        v = read(n)
        if v is not None:
            return v
    return None
