"""Detect that the vehicle changed (a payload dropped or picked up) and identify it anew.

Pure and clocked by its caller (no I/O, no threads); the agent feeds it once per control tick
and acts on what :meth:`PlantChangeMonitor.feed` returns.

Why: the critic learns the Q-function of *one* vehicle.  After a 30 % payload drop the data
before and after disagree, the critic leaves its trust region and learning froze on the last
gain (measured on sitl_mock: a new gain in one flight of five).  Three things were missing,
each measured offline on the mock's model (bench/README.md gives the numbers):

1. knowing *when*: the Kalman filter's disturbance estimate ``d̂`` steps by the change
   (for a 30 % drop, about +3 m/s² within 1 s; its noise in flight is about 0.02 m/s²), while
   leader manoeuvres do not move it (they are explained by the commands);
2. the estimator's model: with the nominal input gain the filter's state is not Markov for the
   new vehicle; the velocity increments identify it, ``ΔV_k = β φ_k + Ts d`` with
   ``φ_k = A_d[0,2] a_k + B_d[0] u_k`` the nominal model's increment (least squares over the
   settling window: β within 5 % of the truth);
3. the operating point: the critic's cost is re-centred on it (see
   :class:`swarm_service.control.hdp.LstdQLearner`).

States: ``WATCHING`` (a slow reference of ``d̂`` follows it; a step beyond the threshold →
``SETTLING``), ``SETTLING`` (learning is frozen; velocity increments are collected; when
``d̂`` has been still for a second and at least ``settle_min_s`` passed, or after
``settle_max_s``, the result is returned and the monitor watches again, after a hold-off).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np

from swarm_service.control.linalg import Array


class Phase(Enum):
    WATCHING = "watching"
    SETTLING = "settling"


@dataclass(frozen=True)
class ChangeDetected:
    t_s: float
    disturbance_mps2: float
    """``d̂`` when the change was seen."""
    reference_mps2: float
    """What ``d̂`` had been (the slow reference)."""


@dataclass(frozen=True)
class PlantIdentified:
    t_s: float
    input_gain: float
    """``β``: the vehicle's response to the commanded acceleration, relative to nominal."""
    disturbance_mps2: float
    """``d``: the constant acceleration disturbance, with that ``β``."""
    samples: int
    """Velocity increments the fit used."""
    centre: Array
    """Mean ``[ξ; u]`` over the last second: the new operating point."""
    fitted: bool
    """False when the data did not determine ``β`` (too few or unexcited): then only the
    critic is restarted and the filter keeps its model."""


@dataclass(frozen=True)
class PlantChangeConfig:
    threshold_mps2: float = 0.3
    """Step of ``d̂`` away from its slow reference that means the vehicle changed (0: off)."""
    reference_tau_s: float = 20.0
    settle_min_s: float = 5.0
    settle_max_s: float = 10.0
    still_mps2: float = 0.05
    """``d̂`` counts as settled when its range over the last second is below this."""
    holdoff_s: float = 5.0
    """No detection this long after a start, a resume or an identification (``d̂`` is
    converging then)."""
    beta_bounds: tuple[float, float] = (0.5, 2.0)
    min_samples: int = 40


class PlantChangeMonitor:
    def __init__(self, Ts: float, phi_a: float, phi_u: float,
                 cfg: PlantChangeConfig | None = None) -> None:
        """``phi_a = A_d[0,2]`` and ``phi_u = B_d[0]``: how the nominal model's climb rate
        moves in one step per unit of the lag state and of ``u``."""
        self.Ts = Ts
        self.phi_a, self.phi_u = phi_a, phi_u
        self.cfg = cfg or PlantChangeConfig()
        self.phase = Phase.WATCHING
        self._ref: float | None = None
        self._holdoff_until = -math.inf
        self._t_detect = 0.0
        self._rows: deque[tuple[float, float]] = deque(
            maxlen=round(self.cfg.settle_max_s / Ts) + 10)
        """(φ, ΔV/Ts) since the change was seen (only collected while settling)."""
        self._prev: tuple[float, float] | None = None  # (v_meas, φ) of the previous tick
        n_still = max(2, round(1.0 / Ts))
        self._d_recent: deque[float] = deque(maxlen=n_still)
        self._z_recent: deque[Array] = deque(maxlen=n_still)

    @property
    def enabled(self) -> bool:
        return self.cfg.threshold_mps2 > 0.0

    def restart(self, t_s: float) -> None:
        """Forget the tick history (after a gap: take-off, link loss, override); detection
        resumes after the hold-off.  A change being settled is dropped."""
        self.phase = Phase.WATCHING
        self._ref = None
        self._prev = None
        self._rows.clear()
        self._d_recent.clear()
        self._z_recent.clear()
        self._holdoff_until = t_s + self.cfg.holdoff_s

    def gap(self) -> None:
        """A late or skipped tick: the next velocity increment would span more than one
        period, so it is not used."""
        self._prev = None

    def feed(self, t_s: float, d_hat: float, a_lag: float, u: float, v_meas: float,
             z: Array | None) -> ChangeDetected | PlantIdentified | None:
        """One regular control tick: ``d̂``, the filter's lag state ``a_k`` and the command
        ``u_k`` applied from now on, the measured climb rate ``v_k``, and ``z = [ξ; u]`` as
        the learner sees it (None when the tick gave no sample)."""
        if not self.enabled or not all(map(math.isfinite, (t_s, d_hat, a_lag, u, v_meas))):
            return None
        if self._prev is not None and self.phase is Phase.SETTLING:
            v0, phi0 = self._prev
            self._rows.append((phi0, (v_meas - v0) / self.Ts))
        self._prev = (v_meas, (self.phi_a * a_lag + self.phi_u * u) / self.Ts)
        self._d_recent.append(d_hat)
        if z is not None and np.all(np.isfinite(z)):
            self._z_recent.append(np.asarray(z, dtype=np.float64).copy())
        c = self.cfg
        if self.phase is Phase.WATCHING:
            if self._ref is None or t_s < self._holdoff_until:
                self._ref = d_hat
                return None
            if abs(d_hat - self._ref) > c.threshold_mps2:
                self.phase = Phase.SETTLING
                self._t_detect = t_s
                self._rows.clear()
                return ChangeDetected(t_s, d_hat, self._ref)
            self._ref += (d_hat - self._ref) * min(1.0, self.Ts / c.reference_tau_s)
            return None
        waited = t_s - self._t_detect
        still = (len(self._d_recent) == self._d_recent.maxlen
                 and max(self._d_recent) - min(self._d_recent) < c.still_mps2)
        if not ((still and waited >= c.settle_min_s) or waited >= c.settle_max_s):
            return None
        return self._identify(t_s, d_hat)

    def _identify(self, t_s: float, d_hat: float) -> PlantIdentified:
        c = self.cfg
        rows = np.array(list(self._rows)[round(0.5 / self.Ts):])  # skip the first 0.5 s
        beta, d, fitted = 1.0, d_hat, False
        if len(rows) >= c.min_samples and float(np.std(rows[:, 0])) > 1e-6:
            X = np.column_stack([rows[:, 0], np.ones(len(rows))])
            sol, *_ = np.linalg.lstsq(X, rows[:, 1], rcond=None)
            b_fit, d_fit = float(sol[0]), float(sol[1])
            if math.isfinite(b_fit) and math.isfinite(d_fit) \
                    and c.beta_bounds[0] <= b_fit <= c.beta_bounds[1]:
                beta, d, fitted = b_fit, d_fit, True
        centre = (np.mean(np.array(self._z_recent), axis=0) if self._z_recent
                  else np.zeros(0))
        self.phase = Phase.WATCHING
        self._ref = None
        self._holdoff_until = t_s + c.holdoff_s
        self._rows.clear()
        return PlantIdentified(t_s, beta, d, len(rows), centre, fitted)
