"""Riccati reference solutions (the paper's "Schur" solution) with residual checks.

scipy's ``solve_continuous_are`` / ``solve_discrete_are`` use the ordered Schur (QZ) method,
which is what the paper calls the Schur solution.  :func:`dare` with ``method="doubling"``
solves the same equation with the structured doubling algorithm in plain numpy: the agent uses
it so that its process never loads scipy (imported lazily here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from swarm_service.control.linalg import Array, as_matrix, sym


@dataclass(frozen=True)
class RiccatiSolution:
    """``P``, the optimal gain ``K`` (``u = -K ξ``) and the relative residual of the equation."""

    P: Array
    K: Array
    residual: float
    closed_loop_eigs: Array


def care(A: Array, B: Array, Q: Array, R: Array) -> RiccatiSolution:
    """Eq. (7): ``Aᵀ P + P A + Q - P B R⁻¹ Bᵀ P = 0``; ``K = R⁻¹ Bᵀ P``."""
    n, m = np.shape(B)
    A = as_matrix("A", A, (n, n))
    B = as_matrix("B", B, (n, m))
    Q = as_matrix("Q", Q, (n, n))
    R = as_matrix("R", R, (m, m))
    import scipy.linalg as sla

    P = sym(sla.solve_continuous_are(A, B, Q, R))
    K = np.linalg.solve(R, B.T @ P)
    return RiccatiSolution(P, K, care_residual(A, B, Q, R, P), np.linalg.eigvals(A - B @ K))


def care_residual(A: Array, B: Array, Q: Array, R: Array, P: Array) -> float:
    """Relative residual ``||Aᵀ P + P A + Q - P B R⁻¹ Bᵀ P|| / ||Q||``."""
    Res = A.T @ P + P @ A + Q - P @ B @ np.linalg.solve(R, B.T @ P)
    return float(np.linalg.norm(Res) / max(float(np.linalg.norm(Q)), 1e-300))


def dlqr_gain(A: Array, B: Array, R: Array, P: Array, gamma: float = 1.0) -> Array:
    """Algorithm 2 step 22 with ``u = -K x``: ``K = γ (R + γ Bᵀ P B)⁻¹ Bᵀ P A``.

    The paper writes ``K = -γ(...)`` for ``u = K x``; the sign is moved into the control law.
    """
    return gamma * np.linalg.solve(R + gamma * B.T @ P @ B, B.T @ P @ A)


def dare_doubling(A: Array, B: Array, Q: Array, R: Array, tol: float = 1e-14,
                  max_iter: int = 100) -> Array:
    """Stabilising solution of ``P = Q + Aᵀ P A - Aᵀ P B (R + Bᵀ P B)⁻¹ Bᵀ P A`` by the
    structured doubling algorithm (Chu, Fan, Lin 2005), numpy only.

    With ``A₀ = A``, ``G₀ = B R⁻¹ Bᵀ``, ``H₀ = Q`` and ``W = I + G_k H_k``:
    ``A_{k+1} = A_k W⁻¹ A_k``, ``G_{k+1} = G_k + A_k W⁻¹ G_k A_kᵀ``,
    ``H_{k+1} = H_k + A_kᵀ H_k W⁻¹ A_k``; ``H_k → P`` quadratically for stabilisable
    ``(A, B)`` and detectable ``(A, Q)``.  Raises ``ArithmeticError`` if it does not converge.
    """
    n = A.shape[0]
    Ak, Gk, Hk = A.copy(), B @ np.linalg.solve(R, B.T), Q.copy()
    eye = np.eye(n)
    for _ in range(max_iter):
        W = eye + Gk @ Hk
        WA = np.linalg.solve(W, Ak)
        WG = np.linalg.solve(W, Gk)
        H1 = Hk + Ak.T @ Hk @ WA
        Gk = Gk + Ak @ WG @ Ak.T
        Ak = Ak @ WA
        scale = float(np.max(np.abs(H1)))
        if not np.isfinite(scale) or scale > 1e150:
            break
        done = np.max(np.abs(H1 - Hk)) <= tol * max(scale, 1e-300)
        Hk = H1
        if done:
            P = sym(Hk)
            K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            if np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0:
                return P
            break
    raise ArithmeticError("dare_doubling: no convergence (is (A, B) stabilisable?)")


def dare(A: Array, B: Array, Q: Array, R: Array, gamma: float = 1.0,
         method: Literal["schur", "doubling"] = "schur") -> RiccatiSolution:
    """Discounted discrete ARE ``P = Q + γ Aᵀ P A - γ² Aᵀ P B (R + γ Bᵀ P B)⁻¹ Bᵀ P A``.

    Solved as the undiscounted DARE of ``(√γ A, √γ B)``, which is the same equation, by
    scipy's ordered Schur method (the paper's reference) or, with ``method="doubling"``, by
    :func:`dare_doubling` without scipy.
    """
    n, m = np.shape(B)
    A = as_matrix("A", A, (n, n))
    B = as_matrix("B", B, (n, m))
    Q = as_matrix("Q", Q, (n, n))
    R = as_matrix("R", R, (m, m))
    g = np.sqrt(gamma)
    if method == "doubling":
        P = dare_doubling(g * A, g * B, Q, R)
    else:
        import scipy.linalg as sla

        P = sym(sla.solve_discrete_are(g * A, g * B, Q, R))
    K = dlqr_gain(A, B, R, P, gamma)
    return RiccatiSolution(
        P, K, dare_residual(A, B, Q, R, P, gamma), np.linalg.eigvals(A - B @ K)
    )


def dare_residual(A: Array, B: Array, Q: Array, R: Array, P: Array, gamma: float = 1.0) -> float:
    """Relative residual of the discounted DARE (see :func:`dare`)."""
    K = dlqr_gain(A, B, R, P, gamma)
    Ak = A - B @ K
    Res = Q + K.T @ R @ K + gamma * Ak.T @ P @ Ak - P
    return float(np.linalg.norm(Res) / max(float(np.linalg.norm(Q)), 1e-300))
