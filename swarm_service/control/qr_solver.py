"""Algorithm 1, the QR-solver: Gao et al.'s data-driven off-policy policy iteration
(eqs. 11-16) solved by Householder QR.

Data are the integrals over intervals ``[t_l, t_{l+1}]`` of one follower's run under a
behaviour input ``u = -K_0 ξ + exploration``:

* ``δ_ξ`` — rows ``kron(ξ(t_{l+1})) - kron(ξ(t_l))`` (eq. 16);
* ``Γ_ξξ = ∫ ξ ⊗ ξ``, ``Γ_ξu = ∫ ξ ⊗ u``, ``Γ_ξψ = ∫ ξ ⊗ ψ`` (eq. 15).

For each iteration ``k`` eq. (11) is linear in ``(P_k, K_{k+1}, W_k = D̄ᵀ P_k)``::

    Φ_k [θ(P_k); vec K_{k+1}; vec W_k] = y_k                                  (12)
    Φ_k = [δ_ξ, -2(Γ_ξu (I ⊗ R) + Γ_ξξ (I ⊗ (R K_k))), -2 Γ_ξψ]               (13)
    y_k = -Γ_ξξ vec(Q + K_kᵀ R K_k)                                           (14)

(``vec`` column-major, ``ξ ⊗ a`` as numpy ``kron``).  The sign of (14) is kept: Algorithm 1
step 17 as printed drops the minus, which yields ``-P``.  ``Φ_k`` is tall; it is solved by
Householder QR with column pivoting (LAPACK ``geqp3``: thin ``Q``, triangular ``R``) and a
triangular solve — no normal equations, no inverse.  Column pivoting reveals the numerical
rank; a rank below the number of unknowns means the data is not exciting enough and raises
:class:`~swarm_service.errors.NotExcitingError`.  ``ψ`` is the paper's ``[v; ζ]`` extended by a
constant 1 that carries a formation offset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_service.control.linalg import Array, P_of_theta, as_matrix, is_pd, n_quad, rel_err
from swarm_service.errors import NotExcitingError, NotStabilisingError


@dataclass(frozen=True, eq=False)
class IntegralData:
    """Interval data of one follower (rows = intervals)."""

    delta_xx: Array
    """``δ_ξ``: rows × n(n+1)/2."""
    gamma_xx: Array
    """``Γ_ξξ``: rows × n²."""
    gamma_xu: Array
    """``Γ_ξu``: rows × n·m."""
    gamma_xpsi: Array
    """``Γ_ξψ``: rows × n·p."""
    n: int
    m: int
    p: int

    @property
    def rows(self) -> int:
        return self.delta_xx.shape[0]

    @property
    def unknowns(self) -> int:
        return n_quad(self.n) + self.n * self.m + self.n * self.p


@dataclass(frozen=True, eq=False)
class QRSolverResult:
    P: Array
    K: Array
    W: Array
    """``D̄ᵀ P`` estimate (p × n)."""
    iterations: int
    history: list[Array] = field(repr=False)
    """``P_k`` after every iteration."""
    rank: int
    residual: float
    """Relative least-squares residual of the last iteration."""


def _known_drive_columns(data: IntegralData, Dbar: Array) -> Array:
    """Columns on θ(P) of ``2 ∫ ψᵀ D̄ᵀ P ξ`` when ``D̄`` is known (rows × n(n+1)/2).

    ``ξᵀ P d = Σ_i θ_ii ξ_i d_i + Σ_{i<j} θ_ij (ξ_i d_j + ξ_j d_i) / 2`` for each column ``d`` of
    ``D̄``, integrated against ``ψ_k`` (``Γ_ξψ`` holds ``∫ ξ ψ_k``).
    """
    n, p = data.n, data.p
    iu, ju = np.triu_indices(n)
    G = data.gamma_xpsi.reshape(data.rows, n, p)  # ∫ ξ_i ψ_k
    out = np.zeros((data.rows, len(iu)))
    for k in range(p):
        d = Dbar[:, k]
        gi = G[:, :, k]
        c = gi[:, iu] * d[ju] + gi[:, ju] * d[iu]
        out += np.where(iu == ju, 0.5, 0.5)[None, :] * c
    return 2.0 * out


def build_phi(data: IntegralData, K: Array, Q: Array, R: Array,
              Dbar: Array | None = None) -> tuple[Array, Array]:
    """Eqs. (13)-(14) for the current gain ``K`` (m × n).

    With ``Dbar`` (n × p) given, the exogenous term of eq. (11) has known structure: it is
    folded into the ``P`` columns and ``W = D̄ᵀ P`` is not an unknown (the agents know how their
    own internal model is driven; only a plant coupling ``D`` to the leader would be unknown).
    """
    n, _m = data.n, data.m
    In = np.eye(n)
    # ∫ ξ ⊗ R(u + K ξ) = Γ_ξu (I ⊗ R)ᵀ-applied + Γ_ξξ (I ⊗ R K)ᵀ-applied (row form).
    kblock = data.gamma_xu @ np.kron(In, R).T + data.gamma_xx @ np.kron(In, R @ K).T
    if Dbar is None:
        Phi = np.hstack([data.delta_xx, -2.0 * kblock, -2.0 * data.gamma_xpsi])
    else:
        Phi = np.hstack([data.delta_xx - _known_drive_columns(data, Dbar), -2.0 * kblock])
    Delta = Q + K.T @ R @ K
    y = -data.gamma_xx @ Delta.reshape(-1, order="F")
    return Phi, y


def householder_lstsq(Phi: Array, y: Array, rcond: float = 1e-10) -> tuple[Array, int, float]:
    """Least squares by Householder QR with column pivoting and back-substitution.

    Returns ``(θ, numerical rank, relative residual)``; raises ``NotExcitingError`` if the rank
    is below the number of columns.
    """
    rows, cols = Phi.shape
    if rows < cols:
        raise NotExcitingError(
            f"QR-solver: {rows} data intervals for {cols} unknowns; collect at least {cols}")
    # Column equilibration (unit-norm columns) so that the rank decision does not depend on
    # the units of ξ, u and ψ; θ is scaled back after the solve.
    scale = np.linalg.norm(Phi, axis=0)
    scale[scale == 0.0] = 1.0
    import scipy.linalg as sla  # column pivoting (not in numpy); loaded by this learner only

    Qm, Rm, piv = sla.qr(Phi / scale, mode="economic", pivoting=True)
    d = np.abs(np.diag(Rm))
    rank = int(np.sum(d > rcond * d[0])) if d[0] > 0 else 0
    if rank < cols:
        raise NotExcitingError(
            f"QR-solver: data not exciting enough (numerical rank {rank} < {cols} unknowns); "
            "increase exploration noise or the data window")
    z = sla.solve_triangular(Rm, Qm.T @ y, lower=False)
    theta = np.empty(cols)
    theta[piv] = z
    theta /= scale
    res = float(np.linalg.norm(Phi @ theta - y) / max(float(np.linalg.norm(y)), 1e-300))
    return theta, rank, res


def qr_solver(data: IntegralData, K0: Array, Q: Array, R: Array, max_iterations: int = 10,
              tol: float = 1e-10, A_nominal: Array | None = None,
              B_nominal: Array | None = None, Dbar: Array | None = None) -> QRSolverResult:
    """Algorithm 1 steps 14-20: policy iteration on one batch of data.

    ``K0`` must be stabilising: it is checked on the nominal model when one is given, and the
    first ``P_0`` must be positive definite in any case (a non-stabilising ``K0`` makes eq. 11
    describe a growing value, whose solution is not PD).
    """
    n, m = data.n, data.m
    K = as_matrix("K0", K0, (m, n))
    Q = as_matrix("Q", Q, (n, n))
    R = as_matrix("R", R, (m, m))
    if A_nominal is not None and B_nominal is not None:
        eig = np.linalg.eigvals(A_nominal - B_nominal @ K)
        if np.max(eig.real) >= 0:
            raise NotStabilisingError(
                f"QR-solver: initial gain K0 is not stabilising (max Re λ = {eig.real.max():.3g})")
    nq = n_quad(n)
    history: list[Array] = []
    P_prev: Array | None = None
    rank = 0
    res = 0.0
    W = np.zeros((data.p, n))
    it = 0
    for it in range(1, max_iterations + 1):
        Phi, y = build_phi(data, K, Q, R, Dbar)
        theta, rank, res = householder_lstsq(Phi, y)
        P = P_of_theta(theta[:nq], n)
        if not is_pd(P):
            raise NotStabilisingError(
                f"QR-solver: P_{it - 1} is not positive definite; the gain in use "
                "(initial or learned) is not stabilising")
        K_next = theta[nq : nq + n * m].reshape((m, n), order="F")
        W = (theta[nq + n * m :].reshape((data.p, n), order="F") if Dbar is None
             else Dbar.T @ P)
        history.append(P)
        K = K_next
        if P_prev is not None and rel_err(P, P_prev) < tol:
            break
        P_prev = P
    return QRSolverResult(history[-1], K, W, it, history, rank, res)


def qr_solver_flops(rows: int, unknowns: int) -> int:
    """Flops of one iteration: Householder QR ``2 r c² - 2c³/3``, ``Qᵀ y`` ``4 r c - 2c²``
    (applying the reflectors), back-substitution ``c²`` (Golub & Van Loan, 4th ed., §5.2).
    Building ``Φ_k`` (the K-dependent block) adds ``2 r n² m`` and ``y_k`` ``2 r n²``."""
    r, c = rows, unknowns
    return int(2 * r * c * c - 2 * c**3 / 3 + 4 * r * c - 2 * c * c + c * c)


class QRBatchLearner:
    """Algorithm 1's structure on the sampled data an agent has (``qr-solver`` in the agent).

    The agent sees its state only at the tick rate, where the continuous-time integrals of
    eq. (15) are too coarse (the digital loop differs from the continuous model by O(Ts)).
    This learner therefore keeps Algorithm 1's shape — one batch of off-policy data
    (``batch`` samples under ``K_0`` + exploration), policy iteration on that batch, each
    iteration a tall least-squares problem solved by Householder QR with the rank check —
    but writes the equations for the discrete Q-function of the sampled system:
    ``[kron(ξ,u) - kron(ξ+, -K ξ+)] θ(H) = ξᵀ Q ξ + uᵀ R u``.  It proposes one gain (a
    "one time" update, Table 2) and then stops learning.
    """

    kind = "qr-solver"

    def __init__(self, Qd: Array, Rd: Array, K0: Array, batch: int,
                 max_iterations: int = 10) -> None:
        self.Qd, self.Rd = np.asarray(Qd, float), np.asarray(Rd, float)
        self.n, self.m = self.Qd.shape[0], self.Rd.shape[0]
        self.K = np.array(K0, dtype=np.float64).reshape(self.m, self.n)
        self.batch = batch
        self.max_iterations = max_iterations
        self.samples: list[tuple[Array, Array, Array]] = []
        self.done = False
        self.iterations = 0
        self.error: str | None = None

    def observe(self, xi: Array, u: Array, xi_next: Array) -> Any:
        from swarm_service.control.hdp import Candidate
        from swarm_service.control.linalg import quad_basis

        if self.done:
            return None
        self.samples.append((np.asarray(xi, float), np.asarray(u, float),
                             np.asarray(xi_next, float)))
        if len(self.samples) < self.batch:
            return None
        self.done = True
        nz = self.n + self.m
        X = np.array([np.concatenate([s[0], s[1]]) for s in self.samples])
        Xn = np.array([s[2] for s in self.samples])
        r = np.array([s[0] @ self.Qd @ s[0] + s[1] @ self.Rd @ s[1] for s in self.samples])
        B0 = np.array([quad_basis(z) for z in X])
        K = self.K
        H = None
        theta = None
        try:
            for it in range(1, self.max_iterations + 1):
                Zn = np.hstack([Xn, -(Xn @ K.T)])
                Phi = B0 - np.array([quad_basis(z) for z in Zn])
                theta, _, _ = householder_lstsq(Phi, r)
                H = P_of_theta(theta, nz)
                K_new = np.linalg.solve(H[self.n :, self.n :], H[self.n :, : self.n])
                self.iterations = it
                if rel_err(K_new, K) < 1e-8:
                    K = K_new
                    break
                K = K_new
        except (NotExcitingError, np.linalg.LinAlgError) as e:
            self.error = str(e)
            return None
        assert H is not None and theta is not None
        T = np.vstack([np.eye(self.n), -K])
        P = T.T @ H @ T
        return Candidate(K, 0.5 * (P + P.T), theta, len(self.samples),
                         {"iterations": float(self.iterations)})

    def accept(self, c: Any) -> None:
        self.K = np.array(c.K)

    def reject(self, c: Any) -> None:
        """A rejected batch result is final: the agent keeps K_0 (reported)."""
