"""Fixed-rate loop with absolute-deadline scheduling on an injected monotonic clock.

Tick ``k`` is due at ``t0 + k·period``.  A tick that starts late runs at once; if one or more
whole periods were missed they are *skipped* (counted, never run in a burst), so the loop
never tries to catch up.  Lateness (start - due) and execution time of every tick are
measured.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

Clock = Callable[[], float]
Sleep = Callable[[float], None]


@dataclass(frozen=True)
class TickInfo:
    index: int
    due_s: float
    start_s: float
    dt_s: float
    """Time since the previous tick started (the period on the first tick)."""
    lateness_s: float
    skipped_before: int
    """Periods skipped just before this tick (0 when on time)."""


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    """Ticks whose execution ran past the next tick's due time."""
    skipped: int = 0
    """Due times skipped because a tick ran more than a whole period late."""
    exec_s: deque[float] = field(default_factory=lambda: deque(maxlen=2048))
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=2048))
    start_s: deque[float] = field(default_factory=lambda: deque(maxlen=2048))
    """Start instants of the same recent ticks (clock seconds; for windowed benchmarks)."""

    def percentile(self, which: str, q: float) -> float:
        data = sorted(self.exec_s if which == "exec" else self.lateness_s)
        if not data:
            return 0.0
        return data[min(len(data) - 1, int(q * (len(data) - 1) + 0.5))]

    def record(self) -> dict[str, object]:
        """Counters and the recent per-tick timings (start, execution, lateness [s]) as one
        JSON-able record; ``bench/`` windows these by start time."""
        return {"ticks": self.ticks, "overruns": self.overruns, "skipped": self.skipped,
                "start_s": [round(v, 6) for v in self.start_s],
                "exec_s": [round(v, 7) for v in self.exec_s],
                "lateness_s": [round(v, 7) for v in self.lateness_s]}


class FixedRateLoop:
    def __init__(self, period_s: float, clock: Clock, sleep: Sleep) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, found {period_s}")
        self.period = period_s
        self.clock = clock
        self.sleep = sleep
        self.stats = LoopStats()
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self, tick: Callable[[TickInfo], None], max_ticks: int | None = None) -> None:
        """Call ``tick`` every period until :meth:`stop` (or ``max_ticks``)."""
        t0 = self.clock()
        due = t0
        prev_start: float | None = None
        k = 0
        skipped_before = 0
        while not self._stop.is_set() and (max_ticks is None or k < max_ticks):
            now = self.clock()
            if now < due:
                self.sleep(due - now)
                now = self.clock()
                if now < due:  # a sleep that returned early (signal): wait again
                    continue
            start = now
            info = TickInfo(k, due, start, (start - prev_start) if prev_start is not None
                            else self.period, start - due, skipped_before)
            tick(info)
            end = self.clock()
            st = self.stats
            st.ticks += 1
            st.exec_s.append(end - start)
            st.lateness_s.append(start - due)
            st.start_s.append(start)
            prev_start = start
            k += 1
            due += self.period
            skipped_before = 0
            if end > due:
                st.overruns += 1
                missed = int((end - due) // self.period)
                if missed > 0:  # skip whole missed periods: no burst
                    st.skipped += missed
                    skipped_before = missed
                    due += missed * self.period
