"""Small linear-algebra helpers shared by the learners: shape checks, the quadratic basis of
eq. (15) in Algorithm 2 and its inverse (step 21), symmetrisation and definiteness tests, and
the two dense kernels the agent needs at run time (matrix exponential, triangular solve).

Pure numpy; no I/O.  The agent's import path stays free of scipy (about 27 MB of resident
memory per process, see ``bench/README.md``); scipy remains the reference in the offline
experiments and the tests check these kernels against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from swarm_service.errors import DimensionError

Array = NDArray[Any]


def as_matrix(name: str, value: ArrayLike, shape: tuple[int | None, int | None]) -> Array:
    """Return ``value`` as a float64 2-D array, checking its shape.

    ``None`` in ``shape`` accepts any size on that axis.  The error names the matrix, the
    expected shape and the shape found.
    """
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 1 and shape[1] == 1:
        a = a.reshape(-1, 1)
    if a.ndim != 2 or any(s is not None and s != t for s, t in zip(shape, a.shape, strict=True)):
        want = "x".join("*" if s is None else str(s) for s in shape)
        raise DimensionError(f"{name}: expected shape {want}, found {a.shape}")
    if not np.all(np.isfinite(a)):
        raise DimensionError(f"{name}: contains NaN or inf")
    return a


def as_vector(name: str, value: ArrayLike, n: int | None = None) -> Array:
    """Return ``value`` as a float64 1-D array of length ``n`` (any length if ``None``)."""
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if n is not None and a.shape[0] != n:
        raise DimensionError(f"{name}: expected {n} entries, found {a.shape[0]}")
    return a


def sym(M: Array) -> Array:
    """Symmetric part ``(M + M^T) / 2``; online estimates are symmetrised, not rejected."""
    return 0.5 * (M + M.T)


def is_pd(M: Array, tol: float = 0.0) -> bool:
    """True when the symmetric part of ``M`` is positive definite (min eigenvalue > tol)."""
    if not np.all(np.isfinite(M)):
        return False
    return bool(np.linalg.eigvalsh(sym(M))[0] > tol)


def n_quad(n: int) -> int:
    """Number of unique entries of a symmetric n x n matrix: n(n+1)/2."""
    return n * (n + 1) // 2


def quad_basis(x: Sequence[float] | Array) -> Array:
    """Quadratic basis ``kron(x)`` of eq. (16) / Algorithm 2 step 15.

    ``[x1^2, x1 x2, ..., x1 xn, x2^2, x2 x3, ..., xn^2]`` so that ``x^T P x = theta . kron(x)``
    with ``theta = vech(P)`` where off-diagonal entries are doubled (see :func:`theta_of_P`).
    """
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    iu = np.triu_indices(v.shape[0])
    return np.outer(v, v)[iu]


def theta_of_P(P: Array) -> Array:
    """``theta`` such that ``theta . quad_basis(x) = x^T P x`` (off-diagonals doubled)."""
    n = P.shape[0]
    S = sym(P)
    W = 2.0 * S - np.diag(np.diag(S))
    return W[np.triu_indices(n)]


def P_of_theta(theta: Array, n: int) -> Array:
    """Algorithm 2 step 21: rebuild symmetric P from theta (off-diagonals halved)."""
    th = as_vector("theta", theta, n_quad(n))
    U = np.zeros((n, n))
    U[np.triu_indices(n)] = th
    return 0.5 * (U + U.T)


def spectral_radius(M: Array) -> float:
    """Largest eigenvalue modulus of ``M``."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def rel_err(P: Array, P_ref: Array) -> float:
    """Relative Frobenius error ``||P - P_ref|| / ||P_ref||``."""
    return float(np.linalg.norm(P - P_ref) / np.linalg.norm(P_ref))


# Higham (2005), "The scaling and squaring method for the matrix exponential revisited":
# Padé [13/13] coefficients and the 1-norm bound up to which it is accurate to unit roundoff.
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def expm(A: Array) -> Array:
    """``e^A`` by scaling and squaring with the Padé [13/13] approximant (Higham 2005).

    ``e^A = (e^{A/2^s})^{2^s}`` with ``s`` chosen so that ``||A/2^s||_1 <= θ13``, where
    ``r13(X) = (V - U)^{-1} (V + U)`` (one linear solve, no explicit inverse).
    """
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise DimensionError(f"expm: expected a square matrix, found {A.shape}")
    norm = float(np.linalg.norm(A, 1))
    s = max(0, int(np.ceil(np.log2(norm / _THETA13)))) if norm > _THETA13 else 0
    X = A / 2.0**s
    b = _PADE13
    eye = np.eye(A.shape[0])
    X2 = X @ X
    X4 = X2 @ X2
    X6 = X4 @ X2
    U = X @ (X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2) + b[7] * X6 + b[5] * X4 + b[3] * X2
             + b[1] * eye)
    V = X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2) + b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * eye
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


def solve_triangular(T: Array, b: Array, lower: bool = False) -> Array:
    """Solve ``T x = b`` for triangular ``T`` by substitution (``b`` a vector or a matrix)."""
    T = np.asarray(T, dtype=np.float64)
    x = np.array(b, dtype=np.float64, copy=True)
    n = T.shape[0]
    rows = range(n) if lower else range(n - 1, -1, -1)
    for i in rows:
        if lower:
            x[i] = (x[i] - T[i, :i] @ x[:i]) / T[i, i]
        else:
            x[i] = (x[i] - T[i, i + 1:] @ x[i + 1:]) / T[i, i]
    return x
