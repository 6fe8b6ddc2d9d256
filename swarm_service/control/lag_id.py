"""In-flight identification of the autopilot's vertical response lag (pure numpy).

The agent commands an acceleration ``a_k`` (held over a sample, ZOH) and measures the climb
rate ``V_k``.  The nominal model the filter, guard, ``K0`` and Riccati reference are built on
is a first-order lag (``altitude_lagged``): the vehicle's acceleration ``ā`` obeys
``dā/dt = (a − ā) / τ``.  For a candidate ``τ`` the exact ZOH climb-rate increment over one
sample is

    ΔV_k = Ts a_k + (ā_k − a_k) τ (1 − α),    ā_{k+1} = α ā_k + (1 − α) a_k,   α = e^{−Ts/τ}

and the measured increment is fitted as ``ΔV_meas = β ΔV_τ + c`` by least squares (``β``: the
vehicle's input gain, ``c = Ts d``: a constant acceleration disturbance, e.g. a hover-thrust
error the autopilot has not learned yet).  The candidate with the smallest residual wins.
The regressors are built from the commands only, so sensor noise on ``V`` does not bias the
fit; excitation comes from the exploration the learner needs anyway.

Why a bank of candidates and not a nonlinear fit: ``τ`` enters the regressor nonlinearly, the
residual is smooth and unimodal in ``τ`` over the range that matters (0.05–0.5 s: ArduCopter's
jerk-limited path is ~0.1 s for small signals and ~0.3 s in large swings, measured), and a
grid of a dozen values is exact enough for a Riccati design (the gains move by a few per cent
between neighbouring candidates) while costing a few multiplications per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEFAULT_CANDIDATES_S = (0.03, 0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7)


@dataclass(frozen=True)
class LagEstimate:
    tau_s: float
    """Best first-order lag [s]."""
    input_gain: float
    """β of the best fit (1: the vehicle answers the command as nominal)."""
    disturbance_mps2: float
    residual_rms_mps: float
    """RMS of the climb-rate increment residual of the best fit [m/s]."""
    samples: int
    residuals_mps: tuple[float, ...]
    """Residual RMS of every candidate, in the order of ``LagIdentifier.candidates``."""


class LagIdentifier:
    """Accumulates the least-squares normal equations of every candidate, one tick at a
    time.  ``feed`` after each regular sample; ``gap`` after an irregular one."""

    def __init__(self, Ts: float, candidates_s: tuple[float, ...] = DEFAULT_CANDIDATES_S
                 ) -> None:
        if not (Ts > 0 and math.isfinite(Ts)):
            raise ValueError(f"Ts must be a positive number, found {Ts}")
        if not candidates_s or any(not (t > 0) for t in candidates_s):
            raise ValueError("lag candidates must be positive numbers")
        self.Ts = Ts
        self.candidates = np.array(candidates_s, dtype=np.float64)
        self.alpha = np.exp(-Ts / self.candidates)
        self.abar = np.zeros(len(self.candidates))
        # per candidate: sums of x², x, x y over samples; shared: sum y, y², n
        self._sxx = np.zeros(len(self.candidates))
        self._sx = np.zeros(len(self.candidates))
        self._sxy = np.zeros(len(self.candidates))
        self._sy = 0.0
        self._syy = 0.0
        self.samples = 0
        self._pending: tuple[np.ndarray, float] | None = None  # (ΔV_τ, V_k) of the last tick

    def reset(self, a_mps2: float = 0.0) -> None:
        """Forget the filters' state (not the sums): after a gap in the data."""
        self.abar[:] = a_mps2
        self._pending = None

    def gap(self) -> None:
        self._pending = None

    def feed(self, a_cmd_mps2: float, climb_rate_mps: float) -> None:
        """The climb rate measured now and the command sent now (held until the next)."""
        if not (math.isfinite(a_cmd_mps2) and math.isfinite(climb_rate_mps)):
            self._pending = None
            return
        if self._pending is not None:
            x, v_prev = self._pending
            y = climb_rate_mps - v_prev
            self._sxx += x * x
            self._sx += x
            self._sxy += x * y
            self._sy += y
            self._syy += y * y
            self.samples += 1
        Ts, a = self.Ts, a_cmd_mps2
        dv = Ts * a + (self.abar - a) * self.candidates * (1.0 - self.alpha)
        self.abar = self.alpha * self.abar + (1.0 - self.alpha) * a
        self._pending = (dv, climb_rate_mps)

    def estimate(self) -> LagEstimate | None:
        """The best candidate so far, or None with too little data or no excitation."""
        n = self.samples
        if n < 20:
            return None
        sxx, sx, sxy, sy, syy = self._sxx, self._sx, self._sxy, self._sy, self._syy
        det = n * sxx - sx * sx
        if not np.all(det > 1e-12 * max(1.0, float(np.max(n * sxx)))):
            return None
        beta = (n * sxy - sx * sy) / det
        c = (sy - beta * sx) / n
        # residual sum of squares of y - beta x - c
        rss = (syy - 2 * beta * sxy - 2 * c * sy + beta * beta * sxx + 2 * beta * c * sx
               + n * c * c)
        rms = np.sqrt(np.maximum(rss, 0.0) / n)
        j = int(np.argmin(rms))
        return LagEstimate(float(self.candidates[j]), float(beta[j]), float(c[j] / self.Ts),
                           float(rms[j]), n, tuple(float(r) for r in rms))
