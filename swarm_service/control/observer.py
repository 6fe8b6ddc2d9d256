"""Distributed leader observer (eq. 9), switching topologies and the consensus baseline.

Nodes are numbered ``0`` (the leader) and ``1..N`` (followers).  A topology is an adjacency
matrix ``a[i, j]`` = weight with which node ``i`` listens to node ``j``; the leader listens to
no one (``ζ_0 = v``).  The paper's two graphs (Section IV, Fig. 1) over the three nodes
(leader, follower 1, follower 2) are ``T1`` = {leader - follower 1} and ``T2`` =
{leader - follower 2}; their Laplacians are printed in the paper.  Each follower hears the
leader only half of the time, so the schedule is jointly (not instantaneously) connected.
The paper does not give the switching period; we use 0.5 s per graph
(:data:`PAPER_DWELL_S`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm_service.control.linalg import Array
from swarm_service.control.models import zoh

PAPER_DWELL_S = 0.5
"""Dwell time of each graph in the paper's T1/T2 schedule (our choice; the paper is silent)."""


def laplacian_to_adjacency(L: Array) -> Array:
    """Adjacency ``a_ij = -L_ij`` (i ≠ j) of a Laplacian; the diagonal is dropped."""
    A = -np.array(L, dtype=np.float64)
    np.fill_diagonal(A, 0.0)
    return A


L_T1 = np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
"""Paper's ``L_T1`` over (leader, follower 1, follower 2)."""
L_T2 = np.array([[1.0, 0.0, -1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 1.0]])
"""Paper's ``L_T2`` over (leader, follower 1, follower 2)."""


@dataclass(frozen=True, eq=False)
class SwitchingSchedule:
    """A cyclic sequence of graphs, each held for its dwell time [s]."""

    graphs: tuple[Array, ...]
    dwell_s: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.graphs or len(self.graphs) != len(self.dwell_s):
            raise ValueError("SwitchingSchedule: need one dwell time per graph (at least one)")
        if any(d <= 0 for d in self.dwell_s):
            raise ValueError("SwitchingSchedule: dwell times must be > 0")
        n = self.graphs[0].shape[0]
        for g in self.graphs:
            if g.shape != (n, n):
                raise ValueError("SwitchingSchedule: all graphs must have the same size")
            if np.any(g[0] != 0):
                raise ValueError("SwitchingSchedule: the leader (node 0) listens to no one")

    @property
    def period_s(self) -> float:
        return float(sum(self.dwell_s))

    def at(self, t: float) -> Array:
        """The adjacency in force at time ``t`` [s]."""
        tau = t % self.period_s
        for g, d in zip(self.graphs, self.dwell_s, strict=True):
            if tau < d:
                return g
            tau -= d
        return self.graphs[-1]

    @staticmethod
    def static(adjacency: Array) -> SwitchingSchedule:
        return SwitchingSchedule((np.asarray(adjacency, float),), (1.0,))


def paper_schedule(dwell_s: float = PAPER_DWELL_S) -> SwitchingSchedule:
    """T1 and T2 alternating.  The leader row is cleared (it listens to no one)."""
    g1 = laplacian_to_adjacency(L_T1)
    g2 = laplacian_to_adjacency(L_T2)
    g1[0] = 0.0
    g2[0] = 0.0
    return SwitchingSchedule((g1, g2), (dwell_s, dwell_s))


class ObserverStep:
    """One step of eq. (9) for one follower over ``dt``, with the coupling held (ZOH):

    ``ζ+ = e^{E dt} ζ + (∫_0^dt e^{E s} ds) Σ_j a_ij (ζ_j - ζ_i)``.

    Exact for the prediction part; stable for ``dt · Σ_j a_ij < 2``.  The discretisation is
    cached per ``dt`` (the agent's measured dt changes a little every tick; it is rounded to
    0.1 ms for the cache).
    """

    def __init__(self, E: Array) -> None:
        self.E = np.asarray(E, dtype=np.float64)
        self._cache: dict[int, tuple[Array, Array]] = {}

    def matrices(self, dt: float) -> tuple[Array, Array]:
        key = round(dt * 1e4)
        m = self._cache.get(key)
        if m is None:
            q = self.E.shape[0]
            m = zoh(self.E, np.eye(q), key / 1e4)
            if len(self._cache) > 256:
                self._cache.clear()
            self._cache[key] = m
        return m

    def __call__(self, zeta: Array, neighbours: Sequence[tuple[float, Array]], dt: float) -> Array:
        Ed, Gd = self.matrices(dt)
        coupling = np.zeros_like(zeta)
        for a, zj in neighbours:
            coupling += a * (zj - zeta)
        return Ed @ zeta + Gd @ coupling


def consensus_accel(i: int, adjacency: Array, pos: Array, vel: Array, offsets: Array,
                    kp: float, kv: float) -> float:
    """Consensus baseline (Table 5, third row): a second-order leader-following consensus.

    ``a_i = -Σ_j a_ij [kp ((p_i - d_i) - (p_j - d_j)) + kv (v_i - v_j)]`` with node 0 the
    leader (``d_0 = 0``).  Returns the vertical acceleration [m/s²].
    """
    a = 0.0
    for j in range(adjacency.shape[0]):
        w = adjacency[i, j]
        if w != 0.0:
            a -= w * (kp * ((pos[i] - offsets[i]) - (pos[j] - offsets[j])) + kv * (vel[i] - vel[j]))
    return a
