"""QR-decomposition RLS with forgetting factor μ in the paper's array form (eqs. 23-34).

The estimator keeps the Cholesky factor of the exponentially weighted correlation matrix,
``Φ_i = μ Φ_{i-1} + x̄ x̄ᴴ`` (eq. 24), never ``Φ`` itself, never a covariance and never an
inverse.  Each sample applies one Givens rotation per unknown to the pre-array of eq. (31) —
written here in its transposed (row) form, which is the same arithmetic::

    [ √μ Φ^{H/2}_{i-1}   √μ ω_{i-1}   0 ]   Θ   [ Φ^{H/2}_i   ω_i          Φ^{-1/2}_i x̄ ]
    [ x̄_iᴴ               d_i          1 ]  --->  [ 0          ξ_i ρ^{1/2}   ρ^{1/2}      ]

(eq. 34), and ``θ`` follows from ``Φ^{H/2} θ = ω`` (eq. 25) by back-substitution.  ``ξ_i`` is the
a-priori error ``d_i - θ_{i-1}ᴴ x̄_i`` and ``ρ`` the conversion factor.

The hot loop is written over Python floats on purpose: for 10-15 unknowns it is several times
faster than numpy calls (each costs ~1 µs of overhead), and it lets the flop count be *counted*
(:func:`count_step_flops` runs the very same code on a counting number type) instead of
estimated.  Starting from ``Φ_0 = δ I`` and ``θ_0``, ``θ_N`` equals the exact minimiser of
``Σ_k μ^{N-k} (d_k - θᵀ x̄_k)² + μ^N δ ||θ - θ_0||²`` (tested against a direct solve).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from swarm_service.errors import DimensionError


def qr_rls_step(
    R: list[list[Any]],
    w: list[Any],
    x: Sequence[Any],
    d: Any,
    sqrt_mu: Any,
    sqrt: Callable[[Any], Any] = math.sqrt,
) -> tuple[Any, Any]:
    """One array update (eq. 34) in place.

    ``R`` is the upper-triangular ``Φ^{H/2}`` (row ``j`` holds columns ``j..n-1``, stored
    full-length), ``w`` is ``ω``.  Returns ``(ξ ρ^{1/2}, ρ^{1/2})``, the bottom row of the
    post-array; the a-priori error is their ratio.
    """
    n = len(w)
    # Pre-array, eqs. (28)-(29): scale the previous factor and ω by μ^{1/2}.
    for j in range(n):
        Rj = R[j]
        for k in range(j, n):
            Rj[k] = sqrt_mu * Rj[k]
        w[j] = sqrt_mu * w[j]
    xb = list(x)  # bottom row, x̄ᴴ part
    db = d  # bottom row, d part
    gb: Any = 1.0  # bottom row, last column (the [0ᵀ 1] row of eq. 31)
    g = [0.0] * n  # top block, last column (0 in the pre-array)
    for j in range(n):
        a = xb[j]
        if a == 0.0:
            continue  # nothing to annihilate: the rotation is the identity
        Rj = R[j]
        r = Rj[j]
        rho = sqrt(r * r + a * a)
        c = r / rho
        s = a / rho
        Rj[j] = rho
        xb[j] = 0.0
        for k in range(j + 1, n):
            t = Rj[k]
            b = xb[k]
            Rj[k] = c * t + s * b
            xb[k] = c * b - s * t
        t = w[j]
        w[j] = c * t + s * db
        db = c * db - s * t
        t = g[j]
        g[j] = c * t + s * gb
        gb = c * gb - s * t
    return db, gb


def back_substitute(R: list[list[Any]], w: list[Any]) -> list[Any]:
    """Eq. (25) / Algorithm 2 step 20: solve ``Φ^{H/2} θ = ω`` for upper-triangular ``R``.

    Returns NaNs (never raises) when a diagonal entry is zero, i.e. the data has not yet
    excited that direction; callers treat a non-finite θ as "no estimate".
    """
    n = len(w)
    theta: list[Any] = [0.0] * n
    for i in range(n - 1, -1, -1):
        Ri = R[i]
        s = w[i]
        for k in range(i + 1, n):
            s = s - Ri[k] * theta[k]
        if Ri[i] == 0.0:
            return [math.nan] * n
        theta[i] = s / Ri[i]
    return theta


@dataclass
class QRRLS:
    """Recursive least squares in QR (array) form.

    ``n`` unknowns, forgetting factor ``0 < μ <= 1``, prior ``Φ_0 = δ I`` around ``θ_0``.
    """

    n: int
    mu: float
    delta: float = 1e-6

    def __post_init__(self) -> None:
        if self.n < 1:
            raise DimensionError(f"QRRLS: n must be >= 1, found {self.n}")
        if not 0.0 < self.mu <= 1.0:
            raise ValueError(f"QRRLS: forgetting factor mu must be in (0, 1], found {self.mu}")
        if not self.delta > 0.0:
            raise ValueError(f"QRRLS: delta must be > 0, found {self.delta}")
        self._sqrt_mu = math.sqrt(self.mu)
        self.reset()

    def reset(self, theta0: Sequence[float] | None = None) -> None:
        """Forget all data; the prior is ``Φ_0 = δ I`` centred on ``θ_0`` (default 0)."""
        sd = math.sqrt(self.delta)
        self.R = [[sd if j == i else 0.0 for j in range(self.n)] for i in range(self.n)]
        th = list(theta0) if theta0 is not None else [0.0] * self.n
        if len(th) != self.n:
            raise DimensionError(f"QRRLS: theta0 has {len(th)} entries, expected {self.n}")
        self.w = [sd * t for t in th]  # ω_0 = Φ_0^{H/2} θ_0
        self.samples = 0

    def update(self, x: Sequence[float], d: float) -> float:
        """Take one sample ``(x̄, d)``; returns the a-priori error ``ξ = d - θ_{i-1}ᵀ x̄``."""
        if len(x) != self.n:
            raise DimensionError(f"QRRLS.update: x has {len(x)} entries, expected {self.n}")
        e_rho, rho_sqrt = qr_rls_step(self.R, self.w, x, float(d), self._sqrt_mu)
        self.samples += 1
        return float(e_rho / rho_sqrt) if rho_sqrt != 0.0 else math.nan

    def theta(self) -> list[float]:
        """Current estimate ``θ_i`` (NaNs while a direction is unexcited)."""
        return back_substitute(self.R, self.w)

    def min_diag(self) -> float:
        """Smallest ``|Φ^{H/2}_jj|``: a cheap excitation indicator (0 = direction unseen)."""
        return min(abs(self.R[j][j]) for j in range(self.n))

    def diag_ratio(self) -> float:
        """``min |R_jj| / max |R_jj|``; small values mean poor conditioning."""
        d = [abs(self.R[j][j]) for j in range(self.n)]
        return min(d) / max(d) if max(d) > 0 else 0.0

    def state(self) -> dict[str, Any]:
        """A JSON-able snapshot (for the gain store)."""
        return {"n": self.n, "mu": self.mu, "delta": self.delta, "R": self.R, "w": self.w,
                "samples": self.samples}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> QRRLS:
        """Rebuild an estimator from :meth:`state` output, checking shapes."""
        est = cls(int(s["n"]), float(s["mu"]), float(s["delta"]))
        R = [[float(v) for v in row] for row in s["R"]]
        w = [float(v) for v in s["w"]]
        if len(R) != est.n or any(len(r) != est.n for r in R) or len(w) != est.n:
            raise DimensionError("QRRLS state: R/w shapes do not match n")
        est.R, est.w, est.samples = R, w, int(s.get("samples", 0))
        return est


class _Counted:
    """A float that counts the arithmetic done on it (+, -, *, /, sqrt) in a shared counter."""

    __slots__ = ("v",)
    ops = 0

    def __init__(self, v: float) -> None:
        self.v = float(v)

    @staticmethod
    def _val(o: Any) -> float:
        return o.v if isinstance(o, _Counted) else float(o)

    def _op(self, r: float) -> _Counted:
        _Counted.ops += 1
        return _Counted(r)

    def __add__(self, o: Any) -> _Counted:
        return self._op(self.v + self._val(o))

    __radd__ = __add__

    def __sub__(self, o: Any) -> _Counted:
        return self._op(self.v - self._val(o))

    def __rsub__(self, o: Any) -> _Counted:
        return self._op(self._val(o) - self.v)

    def __mul__(self, o: Any) -> _Counted:
        return self._op(self.v * self._val(o))

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> _Counted:
        return self._op(self.v / self._val(o))

    def __rtruediv__(self, o: Any) -> _Counted:
        return self._op(self._val(o) / self.v)

    def __eq__(self, o: object) -> bool:
        return self.v == self._val(o)

    def __hash__(self) -> int:
        return hash(self.v)


def _counted_sqrt(x: Any) -> _Counted:
    _Counted.ops += 1
    return _Counted(math.sqrt(_Counted._val(x)))


def count_step_flops(n: int, with_solve: bool = True) -> int:
    """Count the floating-point operations of one :func:`qr_rls_step` (+ back-substitution).

    Runs the real code on a counting number type with a dense random sample, so every
    rotation is applied (the worst case).  Comparisons are not counted, as in the paper.
    """
    import random

    rnd = random.Random(1)
    R: list[list[Any]] = [
        [_Counted(1.0 + rnd.random()) if j >= i else _Counted(0.0) for j in range(n)]
        for i in range(n)
    ]
    w: list[Any] = [_Counted(rnd.random()) for _ in range(n)]
    x = [_Counted(rnd.random() + 0.1) for _ in range(n)]
    _Counted.ops = 0
    qr_rls_step(R, w, x, _Counted(0.5), _Counted(math.sqrt(0.99)), _counted_sqrt)
    if with_solve:
        back_substitute(R, w)
    return _Counted.ops
