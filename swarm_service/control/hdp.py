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
      features ``f' = [kron(z+, -K z+); 0]`` (streamed; rebuilt from a window of recent
      samples when the policy changes — the data are off-policy);
    * the fixed point ``(ΦᴴΦ - C) w = Φᴴ ω`` is solved as ``(Φ^{H/2} - Φ^{-1/2} C) w = ω``:
      one forward substitution and one Householder QR solve, no inverse, no normal equations;
    * the constant feature carries the average cost ``ρ`` (so ``γ = 1`` stays unbiased under
      noise: ``Q(z) - Q(z+) + ρ = r``).

    With exact data it returns exactly the Q-function of the evaluated policy; under process
    noise it is consistent (the instrument ``f_k`` is independent of the noise at ``k+1``).
    Policy improvement and the guards are as for :class:`QPILearner`.
    """

    kind = "rls"

    def __init__(self, Qd: Array, Rd: Array, K0: Array, cfg: QPIConfig | None = None) -> None:
        self.cfg = cfg or QPIConfig()
        self.Qd, self.Rd = np.asarray(Qd, float), np.asarray(Rd, float)
        self.n = self.Qd.shape[0]
        self.m = self.Rd.shape[0]
        self.nz = self.n + self.m
        self.nq = n_quad(self.nz)
        self.nl = self.nz if self.cfg.linear_features else 0
        self.nf = self.nq + self.nl + 1
        self.K = np.array(K0, dtype=np.float64).reshape(self.m, self.n)
        self.rls = QRRLS(self.nf, self.cfg.mu, self.cfg.delta)
        self.C = np.zeros((self.nf, self.nf))
        self.buf: deque[tuple[Array, Array, Array]] = deque(maxlen=self.cfg.window)
        self.samples = 0
        self.since_policy = 0
        self.iterations = 0
        self.rho = 0.0

    def _features(self, z: Array, const: float) -> Array:
        lin = z if self.nl else z[:0]
        return np.concatenate([quad_basis(z), lin, [const]])

    def _succ_features(self, xi_next: Array) -> Array:
        return self._features(np.concatenate([xi_next, -self.K @ xi_next]), 0.0)

    def observe(self, xi: Array, u: Array, xi_next: Array) -> Candidate | None:
        xi, u, xi_next = (np.asarray(a, float).reshape(-1) for a in (xi, u, xi_next))
        f = self._features(np.concatenate([xi, u]), 1.0)
        r = float(xi @ self.Qd @ xi + u @ self.Rd @ u)
        self.rls.update(f.tolist(), r)
        fp = self._succ_features(xi_next)
        self.C *= self.cfg.mu
        self.C += np.outer(f, fp)
        self.buf.append((f, xi_next, np.array([r])))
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
        RtC = solve_triangular(Rm.T, self.C, lower=True)  # Φ^{-1/2} C
        M = Rm - RtC
        Qm, Rq = np.linalg.qr(M)  # Householder (LAPACK geqrf)
        d = np.abs(np.diag(Rq))
        if d.min() <= 1e-12 * d.max():
            return None
        sol = solve_triangular(Rq, Qm.T @ w, lower=False)
        return sol if np.all(np.isfinite(sol)) else None

    def _propose(self) -> Candidate | None:
        sol = self.solve()
        if sol is None:
            return None
        theta, self.rho = sol[: self.nq], float(sol[-1])
        self.since_policy = 0
        c = improve_policy(theta, self.K, self.n, self.samples, self.cfg.min_change)
        if c is not None:
            c.info["rho"] = self.rho
        return c

    def _rebuild_C(self) -> None:
        if not self.buf:
            self.C[:] = 0.0
            return
        F = np.array([b[0] for b in self.buf])
        Xn = np.array([b[1] for b in self.buf])
        Zn = np.hstack([Xn, -(Xn @ self.K.T)])
        iu, ju = np.triu_indices(self.nz)
        parts = [Zn[:, iu] * Zn[:, ju]]  # vectorised kron
        if self.nl:
            parts.append(Zn)
        FP = np.hstack([*parts, np.zeros((len(Zn), 1))])
        wts = self.cfg.mu ** np.arange(len(self.buf) - 1, -1, -1)
        self.C = (F * wts[:, None]).T @ FP

    def accept(self, c: Candidate) -> None:
        """Switch policy; the successor features of the window are recomputed for it."""
        self.K = np.array(c.K)
        self.iterations += 1
        self._rebuild_C()
        self.since_policy = 0

    def reject(self, c: Candidate) -> None:
        """Keep the policy and keep evaluating it."""

    def reset(self) -> None:
        """Forget every sample (the plant changed): a fresh critic around the current gain."""
        self.rls = QRRLS(self.nf, self.cfg.mu, self.cfg.delta)
        self.C = np.zeros((self.nf, self.nf))
        self.buf.clear()
        self.samples = 0
        self.since_policy = 0

    def value_matrix(self) -> Array | None:
        sol = self.solve()
        if sol is None:
            return None
        H = P_of_theta(sol[: self.nq], self.nz)
        T = np.vstack([np.eye(self.n), -self.K])
        return sym(T.T @ H @ T)

    def state(self) -> dict[str, Any]:
        return {"kind": self.kind, "K": self.K.tolist(), "rls": self.rls.state(),
                "C": self.C.tolist(), "samples": self.samples, "iterations": self.iterations}

    def restore(self, s: dict[str, Any]) -> None:
        K = np.array(s["K"], dtype=np.float64).reshape(self.m, self.n)
        C = np.array(s["C"], dtype=np.float64)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(C))) or C.shape != self.C.shape:
            raise ValueError("stored learner state is not finite or has the wrong shape")
        rls = QRRLS.from_state(s["rls"])
        if rls.n != self.nf:
            raise ValueError("stored critic has the wrong size")
        self.K, self.C, self.rls = K, C, rls
        self.samples = int(s.get("samples", 0))
        self.iterations = int(s.get("iterations", 0))
        self.since_policy = 0
