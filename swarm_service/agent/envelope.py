"""The vertical safety envelope and command shaper (pure; no I/O, no clock).

Whatever the bus says and whatever the learner proposes, the acceleration an agent sends passes
through :class:`CommandShaper`, in this order:

1. **Acceleration bounds**: ``[−accel_down, accel_up]`` (the config's, further bounded by what
   the autopilot enforces, read at start-up).
2. **Jerk (slew) limit**: the change per tick is at most ``jerk · dt``.  ArduCopter shapes an
   acceleration target with this very jerk (``AC_PosControl::input_accel_U_m`` →
   ``shape_accel``, ``PSC_JERK_Z`` bounded by the acceleration filter); shaping it here first
   makes what we send what the autopilot flies, so the filter's input and the learner's
   samples are true, and the autopilot's amplitude-dependent lag disappears.
3. **Altitude and climb-rate envelope** (a safe-set check, exact for a vehicle that flies the
   shaped command): the command is kept only if, after holding it for this tick, the vehicle
   can still be stopped by ramping the acceleration at the jerk limit down to the braking
   acceleration ``a_b`` (half the weaker acceleration bound) without passing
   ``max_altitude_m + margin_m`` (or ``min_altitude_m − margin_m`` below), and without its
   climb rate passing ``climb_max`` (``descent_max``) once the acceleration is ramped to 0.
   Otherwise the largest (smallest) acceleration within the jerk step that passes is sent —
   the hardest braking the jerk allows when none does.  Beyond a boundary (a take-over out
   of the envelope, wind) the climb-rate bound becomes ``∓k_back · distance`` back towards it.
   The margin is what the formation may overshoot before the envelope acts; the formation
   point itself is clamped to ``[min_altitude_m, max_altitude_m]`` by the controller.

Every tick that any stage changes the command is *clamped*: the controller then freezes its
integrator (anti-windup) and hands no sample to the learner.  Each stage is counted, and an
*episode* (consecutive clamped ticks of one reason) is reported once.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

REASONS = ("ceiling", "floor", "climb_rate", "descent_rate", "accel", "jerk")


@dataclass(frozen=True)
class VerticalEnvelope:
    """Limits of the commanded vertical motion [SI, up-positive]."""

    accel_up_mps2: float
    accel_down_mps2: float
    min_altitude_m: float
    max_altitude_m: float
    climb_max_mps: float = 2.5
    descent_max_mps: float = 1.5
    jerk_mps3: float = math.inf
    """Largest change of the commanded acceleration per second (inf: none)."""
    margin_m: float = 0.5
    k_back_per_s: float = 1.0
    """Speed back into the envelope per metre beyond it [1/s]."""

    def __post_init__(self) -> None:
        for name in ("accel_up_mps2", "accel_down_mps2", "climb_max_mps", "descent_max_mps",
                     "jerk_mps3", "k_back_per_s"):
            v = getattr(self, name)
            if not (v > 0) or math.isnan(v):
                raise ValueError(f"envelope {name}: expected a positive number, found {v}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"envelope margin_m: expected >= 0, found {self.margin_m}")
        if not self.min_altitude_m < self.max_altitude_m:
            raise ValueError("envelope: min_altitude_m must be below max_altitude_m, found "
                             f"{self.min_altitude_m} and {self.max_altitude_m}")

    @property
    def braking_mps2(self) -> float:
        """Deceleration the stopping distances are computed for: half the weaker
        acceleration bound, so the loops around the command keep authority while it brakes."""
        return 0.5 * min(self.accel_up_mps2, self.accel_down_mps2)

    def clamp_altitude(self, altitude_m: float) -> float:
        """A target altitude inside ``[min_altitude_m, max_altitude_m]``."""
        return min(max(altitude_m, self.min_altitude_m), self.max_altitude_m)


def _peak(h: float, v: float, a: float, dt: float, jerk: float, a_b: float) -> tuple[float, float]:
    """Hold ``a`` for ``dt`` from ``(h, v)``, then brake: ramp the acceleration down at
    ``jerk`` to ``−a_b`` and hold it until the climb rate is 0.  Returns ``(highest altitude,
    highest climb rate after ramping a to 0)`` (up-positive; closed form)."""
    h1 = h + v * dt + 0.5 * a * dt * dt
    v1 = v + a * dt
    v_top = v1 + (0.5 * a * a / jerk if a > 0 and math.isfinite(jerk) else 0.0)
    if v1 <= 0 and a <= 0:
        return max(h, h1), v_top
    if not math.isfinite(jerk):
        return (h1 + 0.5 * v1 * v1 / a_b if v1 > 0 else h1), v_top
    t1 = (a + a_b) / jerk  # duration of the ramp to −a_b
    # v(t) = v1 + a t − J t²/2 reaches 0 at t0 (v1 > 0 or a > 0 here)
    disc = a * a + 2.0 * jerk * v1
    t0 = (a + math.sqrt(disc)) / jerk if disc >= 0 else 0.0
    if t0 <= t1:
        t = t0
        return h1 + v1 * t + 0.5 * a * t * t - jerk * t ** 3 / 6.0, v_top
    t = t1
    h2 = h1 + v1 * t + 0.5 * a * t * t - jerk * t ** 3 / 6.0
    v2 = v1 + a * t - 0.5 * jerk * t * t
    return h2 + 0.5 * v2 * v2 / a_b, v_top


@dataclass
class ShapedCommand:
    a_up_mps2: float
    clamped: tuple[str, ...]
    """The stages that changed the command this tick (empty: sent as asked)."""


@dataclass
class CommandShaper:
    """Applies a :class:`VerticalEnvelope` tick by tick; remembers the last command sent."""

    envelope: VerticalEnvelope
    last_mps2: float = 0.0
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    episodes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    _active: frozenset[str] = frozenset()

    def reset(self, a_up_mps2: float = 0.0) -> None:
        """Start again from ``a_up_mps2`` (take-off, after a gap: the autopilot's own target
        was something else)."""
        self.last_mps2 = a_up_mps2 if math.isfinite(a_up_mps2) else 0.0
        self._active = frozenset()

    def _up_ok(self, h: float, v: float, a: float, dt: float) -> str | None:
        """Why ``a`` is unsafe upwards (``ceiling`` / ``climb_rate``), or None."""
        env = self.envelope
        h_max = env.max_altitude_m + env.margin_m
        peak, v_top = _peak(h, v, a, dt, env.jerk_mps3, env.braking_mps2)
        if h > h_max:  # beyond the ceiling: back down at k_back per metre
            return "ceiling" if v_top > -min(env.descent_max_mps,
                                             env.k_back_per_s * (h - h_max)) else None
        if peak > h_max + 1e-9:
            return "ceiling"
        return "climb_rate" if v_top > env.climb_max_mps + 1e-9 else None

    def _down_ok(self, h: float, v: float, a: float, dt: float) -> str | None:
        env = self.envelope
        h_min = env.min_altitude_m - env.margin_m
        low, v_bot = _peak(-h, -v, -a, dt, env.jerk_mps3, env.braking_mps2)
        if h < h_min:
            return "floor" if v_bot > -min(env.climb_max_mps,
                                           env.k_back_per_s * (h_min - h)) else None
        if -low < h_min - 1e-9:
            return "floor"
        return "descent_rate" if v_bot > env.descent_max_mps + 1e-9 else None

    def __call__(self, a_req: float, altitude_m: float, climb_mps: float,
                 dt_s: float) -> tuple[ShapedCommand, tuple[str, ...]]:
        """The command to send, and the reasons whose *episode* started this tick (each
        to be reported once)."""
        env = self.envelope
        hit: list[str] = []
        a = a_req
        if a > env.accel_up_mps2:
            a = env.accel_up_mps2
            hit.append("accel")
        elif a < -env.accel_down_mps2:
            a = -env.accel_down_mps2
            hit.append("accel")
        lo, hi = -env.accel_down_mps2, env.accel_up_mps2
        if math.isfinite(env.jerk_mps3) and dt_s > 0:
            step = env.jerk_mps3 * dt_s
            lo, hi = max(lo, self.last_mps2 - step), min(hi, self.last_mps2 + step)
            lo, hi = min(lo, hi), max(lo, hi)
            if a > hi or a < lo:
                a = min(max(a, lo), hi)
                hit.append("jerk")
        h, v, dt = altitude_m, climb_mps, max(dt_s, 0.0)
        why = self._up_ok(h, v, a, dt)
        if why is not None:
            a = self._largest_ok(lo, a, lambda x: self._up_ok(h, v, x, dt) is None)
            hit.append(why)
        else:
            why = self._down_ok(h, v, a, dt)
            if why is not None:
                a = -self._largest_ok(-hi, -a, lambda x: self._down_ok(h, v, -x, dt) is None)
                hit.append(why)
        self.last_mps2 = a
        now = frozenset(hit)
        started = tuple(r for r in hit if r not in self._active)
        for r in hit:
            self.counts[r] += 1
        for r in started:
            self.episodes[r] += 1
        self._active = now
        return ShapedCommand(a, tuple(hit)), started

    @staticmethod
    def _largest_ok(lo: float, hi: float, ok: Callable[[float], bool]) -> float:
        """The largest ``x`` in ``[lo, hi]`` with ``ok(x)`` (monotone: ok below, not above),
        to 1 mm/s²; ``lo`` when even that fails."""
        if not ok(lo):
            return lo
        for _ in range(40):
            if hi - lo < 1e-3:
                break
            mid = 0.5 * (lo + hi)
            if ok(mid):
                lo = mid
            else:
                hi = mid
        return lo
