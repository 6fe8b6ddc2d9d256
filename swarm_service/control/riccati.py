"""Riccati reference solutions (the paper's "Schur" solution) with residual checks.

scipy's ``solve_continuous_are`` / ``solve_discrete_are`` use the ordered Schur (QZ) method,
which is what the paper calls the Schur solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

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


def dare(A: Array, B: Array, Q: Array, R: Array, gamma: float = 1.0) -> RiccatiSolution:
    """Discounted discrete ARE ``P = Q + γ Aᵀ P A - γ² Aᵀ P B (R + γ Bᵀ P B)⁻¹ Bᵀ P A``.

    Solved as the undiscounted DARE of ``(√γ A, √γ B)``, which is the same equation.
    """
    n, m = np.shape(B)
    A = as_matrix("A", A, (n, n))
    B = as_matrix("B", B, (n, m))
    Q = as_matrix("Q", Q, (n, n))
    R = as_matrix("R", R, (m, m))
    g = np.sqrt(gamma)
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
