"""The swarm bus of :mod:`sitl_mock.swarmsim`, in memory: latency, jitter, loss, partitions.

What the agents' ticks see of it is what they see of Zenoh through ``swarm_service.bus``:
each neighbour's newest state with its age (a later sample replaces an earlier one only if its
``seq`` is higher, as the bus's order check does), and who is alive (the liveliness tokens of
the agents that run and are on this side of a partition).  Every random draw comes from one
seeded generator in a fixed order, so the same seed gives the same deliveries.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class Message(Protocol):
    @property
    def sender(self) -> str: ...
    @property
    def seq(self) -> int: ...


@dataclass(frozen=True)
class BusModel:
    """How every message travels (each receiver's copy drawn on its own)."""

    latency_s: float = 0.002
    """Fixed delivery delay (Zenoh peers on one LAN: ~1-2 ms)."""
    jitter_s: float = 0.0
    """Extra delay, uniform in [0, jitter_s]."""
    loss: float = 0.0
    """Probability that a copy is lost."""

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"bus {name}: expected a finite number >= 0, found {v}")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"bus loss: expected 0 <= loss < 1, found {self.loss}")


@dataclass
class _Window:
    """A temporary change of the bus (a fault): from ``start_s`` to ``end_s``."""

    start_s: float
    end_s: float
    model: BusModel | None = None
    """The bus model meanwhile (packet loss, jitter), or None."""
    island: frozenset[str] = frozenset()
    """A partition: these agents and the others hear nothing of each other."""

    def active(self, now: float) -> bool:
        return self.start_s <= now < self.end_s


class SimBus:
    def __init__(self, agents: Iterable[str], model: BusModel, seed: int) -> None:
        self.agents = tuple(agents)
        self.model = model
        self.rng = np.random.default_rng([seed, 0xB05])
        self._windows: list[_Window] = []
        self._in_flight: list[tuple[float, int, str, Any, float]] = []
        """``(deliver_at, order, receiver, message, sent_at)``."""
        self._order = 0
        self.latest: dict[str, dict[str, tuple[Any, float]]] = {a: {} for a in self.agents}
        """Per receiver: each sender's newest message and when it arrived."""
        self.lost = 0
        self.delivered = 0
        self._reset: set[tuple[str, str]] = set()
        """(receiver, sender) pairs whose next message passes the order check."""

    # -- faults ---------------------------------------------------------------------------

    def degrade(self, start_s: float, end_s: float, model: BusModel) -> None:
        """Fly on ``model`` (loss, jitter) from ``start_s`` to ``end_s``."""
        self._windows.append(_Window(start_s, end_s, model=model))

    def partition(self, start_s: float, end_s: float, island: Iterable[str]) -> None:
        """Split ``island`` from the rest from ``start_s`` to ``end_s``."""
        self._windows.append(_Window(start_s, end_s, island=frozenset(island)))

    def _model(self, now: float) -> BusModel:
        for w in self._windows:
            if w.model is not None and w.active(now):
                return w.model
        return self.model

    def separated(self, a: str, b: str, now: float) -> bool:
        return any(w.active(now) and w.island and ((a in w.island) != (b in w.island))
                   for w in self._windows)

    # -- traffic --------------------------------------------------------------------------

    def publish(self, now: float, msg: Message) -> None:
        """``msg`` leaves its sender at ``now``: one copy per other agent, each lost or
        delayed on its own."""
        m = self._model(now)
        for r in self.agents:
            if r == msg.sender:
                continue
            if self.separated(msg.sender, r, now) or self.rng.random() < m.loss:
                self.lost += 1
                continue
            delay = m.latency_s + (self.rng.random() * m.jitter_s if m.jitter_s else 0.0)
            self._order += 1
            self._in_flight.append((now + delay, self._order, r, msg, now))

    def deliver(self, now: float) -> None:
        """Every copy due by ``now`` reaches its receiver (in arrival order)."""
        due = sorted(x for x in self._in_flight if x[0] <= now)
        if not due:
            return
        self._in_flight = [x for x in self._in_flight if x[0] > now]
        for at, _, r, msg, _sent in due:
            held = self.latest[r].get(msg.sender)
            if (r, msg.sender) in self._reset:
                self._reset.discard((r, msg.sender))
            elif held is not None and held[0].seq >= msg.seq:
                continue  # late and out of order: the bus drops it
            self.latest[r][msg.sender] = (msg, at)
            self.delivered += 1

    def view(self, receiver: str, now: float) -> Mapping[str, tuple[Any, float]]:
        """What ``receiver``'s bus holds: each sender's newest message and its age [s]."""
        return {s: (m, now - at) for s, (m, at) in self.latest[receiver].items()}

    def alive(self, receiver: str, running: Iterable[str], now: float) -> frozenset[str]:
        """The liveliness tokens ``receiver`` sees: the running agents on its side."""
        return frozenset(a for a in running
                         if a == receiver or not self.separated(a, receiver, now))

    def forget(self, agent: str) -> None:
        """``agent``'s process ended: its session, what it held and what it had in flight
        are gone.  The others keep its last state, ageing (as the bus does)."""
        self.latest[agent] = {}
        self._in_flight = [x for x in self._in_flight if x[3].sender != agent]

    def rejoin(self, agent: str) -> None:
        """``agent``'s process is back with a new liveliness token: the others take its next
        state whatever its ``seq`` (which starts again), as the bus's takeover rule does."""
        self._reset.update((r, agent) for r in self.agents if r != agent)
