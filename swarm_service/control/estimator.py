"""A steady-state Kalman filter for the vertical channel (pure; no I/O).

The learners need a state whose successor is driven by noise that is independent of the
present (so that the LSTD instrument is valid).  Raw telemetry is not: its measurement noise
sits on both sides of every sample.  The filter turns it into innovation-driven process noise.

Model: states ``(V_z, P_z, a_z)`` of :func:`~swarm_service.control.models.altitude_lagged`,
input the commanded ``u`` (``a_cmd = b u``), measurements ``(V_z, P_z)``.  The gain is the
steady-state Kalman gain for the given noise levels (one DARE at start-up).
"""

from __future__ import annotations

import numpy as np

from swarm_service.control.linalg import Array
from swarm_service.control.riccati import dare_doubling


class VerticalKalman:
    def __init__(self, Ad: Array, Bd: Array, sigma_p_m: float, sigma_v_mps: float,
                 q_v: float = 1e-4, q_p: float = 1e-8, q_a: float = 1e-6) -> None:
        self.A = np.asarray(Ad, float)
        self.B = np.asarray(Bd, float).reshape(-1)
        self.C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        Qn = np.diag([q_v, q_p, q_a])
        Rn = np.diag([max(sigma_v_mps, 1e-5) ** 2, max(sigma_p_m, 1e-5) ** 2])
        P = dare_doubling(self.A.T, self.C.T, Qn, Rn)  # the filter DARE is the dual one
        S = self.C @ P @ self.C.T + Rn
        self.L = np.linalg.solve(S.T, (P @ self.C.T).T).T  # P Cᵀ S⁻¹ without forming S⁻¹
        self.x: Array | None = None

    def reset(self, v_mps: float, p_m: float, a_mps2: float = 0.0) -> None:
        self.x = np.array([v_mps, p_m, a_mps2])

    def step(self, v_meas: float, p_meas: float, u_prev: float) -> Array:
        """Predict with the previous command, correct with the new measurement."""
        y = np.array([v_meas, p_meas])
        if self.x is None:
            self.reset(v_meas, p_meas)
            assert self.x is not None
            return self.x.copy()
        xp = self.A @ self.x + self.B * u_prev
        self.x = xp + self.L @ (y - self.C @ xp)
        return self.x.copy()
