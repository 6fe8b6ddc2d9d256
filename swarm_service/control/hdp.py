"""Online learners of the discrete HDP-DLQR family, all built on the QR-RLS of eqs. (23)-(34).

``HdpPaperLearner`` (``rls-paper``)
    Algorithm 2 as printed: per sample, the HDP target of step 16
    ``d = ξᵀ Q ξ + uᵀ R u + γ ξ+ᵀ P ξ+``, one QR-RLS update of the critic ``θ`` (steps 17-20),
    ``P`` from ``θ`` (step 21) and the gain of step 22 — a new candidate after every sample.
    It is kept for comparison; on our problems it stalls or diverges (see ``swarm reproduce``):
    HDP is value iteration, whose rate is set by the closed-loop poles (thousands of samples
    for the paper's 37 s time constant), the forgetting factor μ = 0.9142 keeps an effective
    window of ~12 samples for 10 unknowns, and the target moves with every sample.

``QPILearner`` (``rls``, what the agents fly)
    A model-free Q-function policy iteration whose critic is the same QR-RLS.  For the policy
    ``u = -K ξ`` the Q-function ``Q_K(ξ, u) = [ξ; u]ᵀ H [ξ; u]`` obeys, for *any* applied ``u``
    (off-policy), ``[ξ; u]ᵀ H [ξ; u] - γ [ξ+; -K ξ+]ᵀ H [ξ+; -K ξ+] = ξᵀ Q ξ + uᵀ R u``: linear in
    ``θ = vech(H)``, so the QR-RLS estimates ``H`` from the regressor
    ``kron([ξ; u]) - γ kron([ξ+; -K ξ+])`` and the target ``r``.  Policy improvement is
    ``K+ = H_uu⁻¹ H_uξ`` (a triangular-free 1x1 / small solve).  What differs from the paper and
    why: (1) the critic is a Q-function, so the update needs no model and converges like
    Newton's method (policy iteration) instead of value iteration; (2) a warm-up and a minimum
    number of samples per policy before a candidate is proposed; (3) μ in 0.98-0.995;
    (4) a window of recent samples is replayed through a fresh QR-RLS when a new policy is
    accepted (the data are off-policy, so they stay valid); (5) candidates pass the guard of
    :mod:`swarm_service.control.guard` (finite, PD, stabilising for the nominal model, trust
    region) before they are used.  The nominal model is used only by that guard.

Both learners see samples ``(ξ_k, u_k, ξ̃_{k+1})`` where ``ξ̃_{k+1}`` is the regulated successor
(:meth:`swarm_service.control.models.Problem.regulated_successor`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_service.control.linalg import (
    Array,
    P_of_theta,
    n_quad,
    quad_basis,
    solve_triangular,
    sym,
    theta_of_P,
)
from swarm_service.control.qr_rls import QRRLS
from swarm_service.control.riccati import dlqr_gain


@dataclass(frozen=True)
class Candidate:
    """A proposed gain with the critic it came from."""

    K: Array
    P: Array
    theta: Array
    samples: int
    """Samples the learner had seen when it proposed this candidate."""
    info: dict[str, float] = field(default_factory=dict)


def improve_policy(theta: Array, K: Array, n: int, samples: int,
                   min_change: float) -> Candidate | None:
    """Policy improvement from a Q-function critic ``θ = vech(H)``: ``K+ = H_uu⁻¹ H_uξ``
    (a small solve), with ``P_K = [I; -K]ᵀ H [I; -K]``, the value of the evaluated policy.

    None when ``H_uu`` is singular or the gain would change by less than ``min_change``.
    """
    m = K.shape[0]
    H = P_of_theta(theta, n + m)
    Hxx, Hux, Huu = H[:n, :n], H[n:, :n], H[n:, n:]
    try:
        K_new = np.linalg.solve(Huu, Hux)
    except np.linalg.LinAlgError:
        return None
    T = np.vstack([np.eye(n), -K])
    P = sym(T.T @ H @ T)
    change = float(np.linalg.norm(K_new - K) / max(float(np.linalg.norm(K)), 1e-12))
    if change < min_change:
        return None
    return Candidate(K_new, P, theta, samples,
                     {"change": change, "huu_min_eig": float(np.min(np.linalg.eigvalsh(sym(Huu)))),
                      "hxx_min_eig": float(np.min(np.linalg.eigvalsh(sym(Hxx))))})


class HdpPaperLearner:
    """Algorithm 2 (RLSμ-QR-HDP-DLQR) as printed: a candidate after every sample."""

    kind = "rls-paper"

    def __init__(self, Ad: Array, Bd: Array, Qd: Array, Rd: Array, K0: Array,
                 P0: Array | None = None, mu: float = 0.9142, gamma: float = 1.0,
                 delta: float = 1e-3) -> None:
        self.Ad, self.Bd, self.Qd, self.Rd = Ad, Bd, Qd, Rd
        self.n = Ad.shape[0]
        self.gamma = gamma
        self.K = np.array(K0, dtype=np.float64)
        self.P = sym(np.array(P0 if P0 is not None else np.eye(self.n), dtype=np.float64))
        self.rls = QRRLS(n_quad(self.n), mu, delta)
        self.rls.reset(theta_of_P(self.P).tolist())
        self.samples = 0

    def observe(self, xi: Array, u: Array, xi_next: Array) -> Candidate | None:
        """Steps 15-22 for one sample; returns the new candidate (or None if θ is undefined)."""
        xbar = quad_basis(xi)  # step 15
        d = float(xi @ self.Qd @ xi + u @ self.Rd @ u
                  + self.gamma * xi_next @ self.P @ xi_next)  # step 16
        self.rls.update(xbar.tolist(), d)  # steps 17-19
        self.samples += 1
        theta = np.array(self.rls.theta())  # step 20
        if not np.all(np.isfinite(theta)):
            return None
        P = P_of_theta(theta, self.n)  # step 21
        K = dlqr_gain(self.Ad, self.Bd, self.Rd, P, self.gamma)  # step 22
        return Candidate(K, P, theta, self.samples)

    def accept(self, c: Candidate) -> None:
        """Use the candidate: its P becomes the HDP target's P, its K the policy."""
        self.P, self.K = c.P, c.K

    def reject(self, c: Candidate) -> None:
        """Keep the previous gain; the critic keeps learning (the paper has no rejection)."""
        self.P = c.P


@dataclass
class QPIConfig:
    """Parameters of :class:`QPILearner` (all named, all in samples unless stated)."""

    mu: float = 0.99
    warmup: int = 40
    """Samples before the first candidate."""
    min_samples_per_policy: int = 20
    """New samples streamed under a policy before its improvement is proposed (the replayed
    window comes on top of these)."""
    window: int = 120
    """Recent samples kept and replayed when a new policy is accepted."""
    delta: float = 1e-16
    """Prior weight ``Φ_0 = δ I``: tiny, because the regressor differences are small (O(Ts))."""
    min_change: float = 1e-4
    """Relative gain change below which no candidate is proposed (converged)."""
    gamma: float = 1.0
    linear_features: bool = False
    """LSTD-Q only: add the linear features ``z`` to the basis.  Under a constant
    disturbance (a payload change, a thrust bias) the closed loop settles at ``z_eq != 0``
    and the relative value ``(z - z_eq)ᵀ H (z - z_eq)`` has linear terms in ``z``; without
    them the quadratic fit is biased (tests/unit/test_control_learners.py measures it)."""
    n_exo: int = 0
    """LSTD-Q only: exogenous inputs appended to the state the learner is given (the
    formation point's climb rate).  A real vehicle's regulated dynamics depend on them
    (drag acts on the absolute climb rate, not on the error), which the nominal model says
    they do not; as critic states they make the Bellman equation exact for any linear
    vehicle.  The policy has no term in them."""


class QPILearner:
    """Q-function policy iteration with a QR-RLS critic (the converging learner, ``rls``)."""

    kind = "rls"

    def __init__(self, Qd: Array, Rd: Array, K0: Array, cfg: QPIConfig | None = None) -> None:
        self.cfg = cfg or QPIConfig()
        self.Qd, self.Rd = np.asarray(Qd, float), np.asarray(Rd, float)
        self.n = self.Qd.shape[0]
        self.m = self.Rd.shape[0]
        self.K = np.array(K0, dtype=np.float64).reshape(self.m, self.n)
        self.nz = self.n + self.m
        self.rls = QRRLS(n_quad(self.nz), self.cfg.mu, self.cfg.delta)
        self.buf: deque[tuple[Array, Array, Array]] = deque(maxlen=self.cfg.window)
        self.samples = 0
        self.since_policy = 0
        self.iterations = 0
        self._pending: Candidate | None = None

    def _regressor(self, xi: Array, u: Array, xi_next: Array) -> tuple[list[float], float]:
        z = np.concatenate([xi, u])
        z_next = np.concatenate([xi_next, -self.K @ xi_next])
        phi = quad_basis(z) - self.cfg.gamma * quad_basis(z_next)
        r = float(xi @ self.Qd @ xi + u @ self.Rd @ u)
        return phi.tolist(), r

    def _feed(self, xi: Array, u: Array, xi_next: Array) -> None:
        phi, r = self._regressor(xi, u, xi_next)
        self.rls.update(phi, r)

    def observe(self, xi: Array, u: Array, xi_next: Array) -> Candidate | None:
        """Stream one sample; returns a candidate when the current policy is evaluated."""
        xi, u, xi_next = (np.asarray(a, float).reshape(-1) for a in (xi, u, xi_next))
        self.buf.append((xi, u, xi_next))
        self._feed(xi, u, xi_next)
        self.samples += 1
        self.since_policy += 1
        if self.samples < self.cfg.warmup or self.since_policy < self.cfg.min_samples_per_policy:
            return None
        return self._propose()

    def _propose(self) -> Candidate | None:
        theta = np.array(self.rls.theta())
        if not np.all(np.isfinite(theta)):
            return None
        c = improve_policy(theta, self.K, self.n, self.samples, self.cfg.min_change)
        self._pending = c
        return c

    def accept(self, c: Candidate) -> None:
        """Switch to the candidate's policy and re-evaluate it on the recent window."""
        self.K = np.array(c.K)
        self.iterations += 1
        self.rls.reset(c.theta.tolist())  # tiny prior, centred on the last critic
        self.since_policy = 0
        for xi, u, xi_next in self.buf:
            self._feed(xi, u, xi_next)

    def reject(self, c: Candidate) -> None:
        """Keep the current policy and keep evaluating it; the next proposal waits a while."""
        self.since_policy = max(0, self.since_policy - self.cfg.min_samples_per_policy // 2)

    def value_matrix(self) -> Array | None:
        """``P_K`` of the current policy from the current critic, or None when unexcited."""
        theta = np.array(self.rls.theta())
        if not np.all(np.isfinite(theta)):
            return None
        H = P_of_theta(theta, self.nz)
        T = np.vstack([np.eye(self.n), -self.K])
        return sym(T.T @ H @ T)

    def state(self) -> dict[str, Any]:
        """JSON-able learner state for the gain store (gain, critic, counters)."""
        return {"kind": self.kind, "K": self.K.tolist(), "rls": self.rls.state(),
                "samples": self.samples, "iterations": self.iterations}

    def restore(self, s: dict[str, Any]) -> None:
        """Resume from :meth:`state` output (shapes are checked)."""
        K = np.array(s["K"], dtype=np.float64).reshape(self.m, self.n)
        if not np.all(np.isfinite(K)):
            raise ValueError("stored gain is not finite")
        self.K = K
        self.rls = QRRLS.from_state(s["rls"])
        self.samples = int(s.get("samples", 0))
        self.iterations = int(s.get("iterations", 0))
        self.since_policy = 0


def lyapunov_value(Ad: Array, Bd: Array, Qd: Array, Rd: Array, K: Array,
                   gamma: float = 1.0) -> Array:
    """``P_K`` solving ``P = Q + Kᵀ R K + γ (A - B K)ᵀ P (A - B K)`` (for initialising critics)."""
    import scipy.linalg as sla

    Ak = math.sqrt(gamma) * (Ad - Bd @ K)
    return sym(sla.solve_discrete_lyapunov(Ak.T, Qd + K.T @ Rd @ K))


class LstdQLearner:
    """Q-function policy iteration whose critic is LSTD-Q on the QR-RLS array (``rls``).

    Why not the Bellman-residual form of :class:`QPILearner`: regressing ``r`` on
    ``kron(z) - kron(z+)`` is biased as soon as the successor is noisy (it is the classic
    "double sampling" bias; on the mock's sensors it never yields a positive-definite critic).
    LSTD keeps the paper's HDP target ``d = r + Q(z+)`` with the regressor ``kron(z)`` only, and
    solves for the fixed point of that target instead of iterating it:

    * the QR-RLS array of eqs. (23)-(34) runs on the features ``f = [kron(z); 1]`` with the
      target ``r`` (``Φ^{H/2}`` and ``ω`` exactly as in the paper, forgetting factor ``μ``);
    * beside it, the weighted cross-correlation ``C = Σ μ^{N-k} f_k f'_kᵀ`` with the successor
      features ``f' = [kron(z+); z+; 0]``, ``z+ = (ξ+, -K ξ+)``.  ``f'`` is linear in
      ``g = [kron(ξ+); ξ+]`` for any ``K`` (``f' = G(K) g``), so what is streamed is
      ``D = Σ μ^{N-k} f_k g_kᵀ`` and ``C = D G(K)ᵀ`` is exact for every policy over the whole
      history the QR-RLS array has seen (the data are off-policy; no window to replay);
    * the fixed point ``(ΦᴴΦ - C) w = Φᴴ ω`` is solved as ``(Φ^{H/2} - Φ^{-1/2} C) w = ω``:
      one forward substitution and one Householder QR solve, no inverse, no normal equations;
    * the constant feature carries the average cost ``ρ`` (so ``γ = 1`` stays unbiased under
      noise: ``Q(z) - Q(z+) + ρ = r``).

    With exact data it returns exactly the Q-function of the evaluated policy; under process
    noise it is consistent (the instrument ``f_k`` is independent of the noise at ``k+1``).
    Policy improvement and the guards are as for :class:`QPILearner`.

    Three things make it hold on a real vehicle, each measured offline on the mock's model
    (``tests/unit/test_control_learners.py`` has the exact-data versions):

    * **Exogenous inputs** (``cfg.n_exo``): the caller appends them to ``ξ`` (and the same
      values to ``ξ+``).  Terms in them alone are average-cost terms (they cancel in
      ``Q(z) - Q(z+)``); the policy ignores them.  Without them drag on the leader's climb
      rate is an unmodelled input and the critic is biased by it.
    * **A cost centre** ``m`` (:meth:`reset`): the cost is ``(z - m)ᵀ W (z - m)``.  The
      quadratic part, hence the greedy gain, is the same for any ``m``; but with the
      operating point far from 0 (a payload change: the integrator holds the new hover
      effort) the state-estimation noise enters the cost to first order, ``2 z̄ᵀ W n``, and
      buries the critic (gain error 0.7-2.9 with ``m = 0``, 0.04-0.3 centred, offline).
    * **The whole history in C**: an earlier version rebuilt ``C`` from a window of 1000
      samples on each policy change while the QR-RLS array kept every sample (weighted
      ``μ^age``); the fixed point was then partly a regression of the cost on the features,
      which is no Q-function, and the critic degraded 50 s into every flight.
    """

    kind = "rls"

    def __init__(self, Qd: Array, Rd: Array, K0: Array, cfg: QPIConfig | None = None) -> None:
        self.cfg = cfg or QPIConfig()
        self.Qd, self.Rd = np.asarray(Qd, float), np.asarray(Rd, float)
        self.n_plant = self.Qd.shape[0]
        self.n_exo = max(0, int(self.cfg.n_exo))
        self.n = self.n_plant + self.n_exo
        """Length of the state the learner is given (plant states, then exogenous inputs)."""
        self.m = self.Rd.shape[0]
        self.nz = self.n + self.m
        self.nq = n_quad(self.nz)
        self.nl = self.nz if self.cfg.linear_features else 0
        self.nf = self.nq + self.nl + 1
        self._K = np.zeros((self.m, self.n))
        self.K = K0
        self.ng = n_quad(self.n) + (self.n if self.nl else 0)
        self.rls = QRRLS(self.nf, self.cfg.mu, self.cfg.delta)
        self.D = np.zeros((self.nf, self.ng))
        self.samples = 0
        self.since_policy = 0
        self.iterations = 0
        self.rho = 0.0
        self.centre = np.zeros(self.nz)
        """Cost centre ``m`` (the exogenous part is always 0)."""
        self._succ_mask = self._successor_mask()
        self._iu, self._ju = np.triu_indices(self.n)

    # -- the gain -------------------------------------------------------------------------

    @property
    def K(self) -> Array:
        """The evaluated policy's gain on the plant states (``m x n_plant``)."""
        return self._K[:, : self.n_plant].copy()

    @K.setter
    def K(self, K: Array) -> None:
        Kp = np.asarray(K, dtype=np.float64).reshape(self.m, self.n_plant)
        self._K = np.hstack([Kp, np.zeros((self.m, self.n_exo))])
        self._G: Array | None = None  # G(K), computed when first needed

    @property
    def C(self) -> Array:
        """``C = Σ μ^{N-k} f_k f'_kᵀ`` for the current policy, ``D G(K)ᵀ``."""
        if self._G is None:
            self._G = self.successor_map()
        return self.D @ self._G.T

    # -- features -------------------------------------------------------------------------

    def _successor_mask(self) -> Array:
        """1 for the features kept in ``f'``; 0 for those in exogenous inputs alone (they
        cancel in ``Q(z) - Q(z+)`` and are average-cost terms, like the constant)."""
        exo = np.zeros(self.nz, dtype=bool)
        exo[self.n_plant : self.n] = True
        iu, ju = np.triu_indices(self.nz)
        quad = ~(exo[iu] & exo[ju])
        lin = ~exo if self.nl else np.zeros(0, dtype=bool)
        return np.concatenate([quad, lin, [True]]).astype(np.float64)

    def _features(self, z: Array, const: float) -> Array:
        lin = z if self.nl else z[:0]
        return np.concatenate([quad_basis(z), lin, [const]])

    def _succ_features(self, xi_next: Array) -> Array:
        f = self._features(np.concatenate([xi_next, -self._K @ xi_next]), 0.0)
        return f * self._succ_mask

    def _g(self, xi_next: Array) -> Array:
        """``g = [kron(ξ+); ξ+]``: what ``f'`` is linear in, whatever the policy."""
        q = np.outer(xi_next, xi_next)[self._iu, self._ju]
        return np.concatenate([q, xi_next]) if self.nl else q

    def successor_map(self, K: Array | None = None) -> Array:
        """``G(K)`` with ``f'(ξ+) = G(K) g(ξ+)`` (masked), for ``z+ = (ξ+, -K ξ+)``."""
        Ke = self._K if K is None else np.hstack(
            [np.asarray(K, float).reshape(self.m, self.n_plant), np.zeros((self.m, self.n_exo))])
        T = np.vstack([np.eye(self.n), -Ke])  # z+ = T ξ+
        iz, jz = np.triu_indices(self.nz)
        ia, ja = self._iu, self._ju
        # (Tx)_i (Tx)_j = Σ_{a<=b} c_ab x_a x_b with c_ab = T_ia T_jb + T_ib T_ja (a != b)
        Gq = T[iz][:, ia] * T[jz][:, ja] + np.where(ia != ja, 1.0, 0.0)[None, :] * (
            T[iz][:, ja] * T[jz][:, ia])
        G = np.zeros((self.nf, self.ng))
        G[: self.nq, : Gq.shape[1]] = Gq
        if self.nl:
            G[self.nq : self.nq + self.nl, Gq.shape[1] :] = T
        return G * self._succ_mask[:, None]

    def cost(self, xi: Array, u: Array) -> float:
        """``(z - m)ᵀ W (z - m)`` with ``W = diag(Q_d, 0 (exogenous), R_d)``."""
        d = np.concatenate([xi, u]) - self.centre
        dp, du = d[: self.n_plant], d[self.n :]
        return float(dp @ self.Qd @ dp + du @ self.Rd @ du)

    def observe(self, xi: Array, u: Array, xi_next: Array) -> Candidate | None:
        xi, u, xi_next = (np.asarray(a, float).reshape(-1) for a in (xi, u, xi_next))
        f = self._features(np.concatenate([xi, u]), 1.0)
        r = self.cost(xi, u)
        self.rls.update(f.tolist(), r)
        self.D *= self.cfg.mu
        self.D += np.outer(f, self._g(xi_next))
        self.samples += 1
        self.since_policy += 1
        if self.samples < self.cfg.warmup or self.since_policy < self.cfg.min_samples_per_policy:
            return None
        return self._propose()

    def solve(self) -> Array | None:
        """The LSTD fixed point ``w = [θ; ρ]`` (None while unexcited or singular)."""
        Rm = np.array(self.rls.R)
        if np.min(np.abs(np.diag(Rm))) <= 0.0:
            return None
        w = np.array(self.rls.w)
        RtC = solve_triangular(Rm.T, self.C, lower=True)  # Φ^{-1/2} C, C = D G(K)ᵀ
        M = Rm - RtC
        Qm, Rq = np.linalg.qr(M)  # Householder (LAPACK geqrf)
        d = np.abs(np.diag(Rq))
        if d.min() <= 1e-12 * d.max():
            return None
        sol = solve_triangular(Rq, Qm.T @ w, lower=False)
        return sol if np.all(np.isfinite(sol)) else None

    def _plant_candidate(self, c: Candidate) -> Candidate:
        """The candidate on the plant states: the exogenous feed-forward column of the
        greedy gain is dropped (the controller has none), ``P`` is the plant block."""
        if self.n_exo == 0:
            return c
        k = self.n_plant
        return Candidate(c.K[:, :k].copy(), c.P[:k, :k].copy(), c.theta, c.samples, c.info)

    def _propose(self) -> Candidate | None:
        sol = self.solve()
        if sol is None:
            return None
        theta, self.rho = sol[: self.nq], float(sol[-1])
        self.since_policy = 0
        c = improve_policy(theta, self._K, self.n, self.samples, self.cfg.min_change)
        if c is None:
            return None
        c.info["rho"] = self.rho
        return self._plant_candidate(c)

    def accept(self, c: Candidate) -> None:
        """Switch policy (``C`` follows from ``D`` for the new gain)."""
        self.K = c.K
        self.iterations += 1
        self.since_policy = 0

    def reject(self, c: Candidate) -> None:
        """Keep the policy and keep evaluating it."""

    def reset(self, centre: Array | None = None) -> None:
        """Forget every sample (the plant changed): a fresh critic around the current gain,
        its cost centred on ``centre`` (``[ξ; u]`` at the new operating point) if given."""
        self.rls = QRRLS(self.nf, self.cfg.mu, self.cfg.delta)
        self.D = np.zeros((self.nf, self.ng))
        self.samples = 0
        self.since_policy = 0
        if centre is not None:
            m = np.asarray(centre, dtype=np.float64).reshape(-1)
            if m.shape != (self.nz,) or not np.all(np.isfinite(m)):
                raise ValueError(f"cost centre must be {self.nz} finite numbers")
            m = m.copy()
            m[self.n_plant : self.n] = 0.0
            self.centre = m

    def value_matrix(self) -> Array | None:
        """``P_K`` of the current policy on the plant states (None when unexcited)."""
        sol = self.solve()
        if sol is None:
            return None
        H = P_of_theta(sol[: self.nq], self.nz)
        T = np.vstack([np.eye(self.n), -self._K])
        P = sym(T.T @ H @ T)
        return P[: self.n_plant, : self.n_plant]

    def state(self) -> dict[str, Any]:
        """JSON-able learner state for the gain store (gain, critic, centre, counters)."""
        return {"kind": self.kind, "K": self.K.tolist(), "rls": self.rls.state(),
                "D": self.D.tolist(), "samples": self.samples, "iterations": self.iterations,
                "n_exo": self.n_exo, "centre": self.centre.tolist()}

    def restore(self, s: dict[str, Any]) -> None:
        """Resume from :meth:`state` output (shapes checked)."""
        K = np.array(s["K"], dtype=np.float64).reshape(self.m, self.n_plant)
        D = np.array(s["D"], dtype=np.float64)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))) or D.shape != self.D.shape:
            raise ValueError("stored learner state is not finite or has the wrong shape")
        if int(s.get("n_exo", 0)) != self.n_exo:
            raise ValueError("stored critic has another set of exogenous inputs")
        rls = QRRLS.from_state(s["rls"])
        if rls.n != self.nf:
            raise ValueError("stored critic has the wrong size")
        centre = np.array(s.get("centre", np.zeros(self.nz)), dtype=np.float64).reshape(-1)
        if centre.shape != (self.nz,) or not np.all(np.isfinite(centre)):
            raise ValueError("stored cost centre has the wrong shape")
        self.K, self.D, self.rls, self.centre = K, D, rls, centre
        self.samples = int(s.get("samples", 0))
        self.iterations = int(s.get("iterations", 0))
        self.since_policy = 0
