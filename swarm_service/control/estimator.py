"""A steady-state Kalman filter for the vertical channel (pure; no I/O).

The learners need a state whose successor is driven by noise that is independent of the
present (so that the LSTD instrument is valid).  Raw telemetry is not: its measurement noise
sits on both sides of every sample.  The filter turns it into innovation-driven process noise.

Model: states ``(V_z, P_z, a_z)`` of :func:`~swarm_service.control.models.altitude_lagged`,
input the commanded ``u`` (``a_cmd = b u``), measurements ``(V_z, P_z)``, plus two things a
real vehicle has and the nominal model does not:

* an acceleration disturbance ``d`` (a random walk, estimated as a fourth state): a payload
  change, a hover-thrust error or a steady drag force.  Without it a constant disturbance
  biases the estimated climb rate and altitude, and the controller regulates the biased
  estimate (measured on sitl_mock after a 30 % payload drop: 4.4 cm formation RMS with the
  3-state filter, 2.0 cm with ``d``);
* an input gain ``β`` on the ``a_z → V_z, P_z`` coupling (``dV_z/dt = β a_z + d``): 1 for the
  nominal vehicle; :mod:`swarm_service.control.plant_change` identifies it after a payload
  change.  With a wrong ``β`` the filter state is not Markov for the real vehicle and the
  critic learns a biased gain (offline: 0.36 median gain error with the nominal ``β`` after
  the change, 0.14 with the true one).

``a_z`` stays the filter's prediction of the commanded acceleration through the actuator lag
(it is not measured); what the vehicle really does with it is ``β a_z + d``.  The gain is the
steady-state Kalman gain for the given noise levels (one DARE at start-up and after each
:meth:`set_model`).
"""

from __future__ import annotations

import numpy as np

from swarm_service.control.linalg import Array
from swarm_service.control.riccati import dare_doubling


class VerticalKalman:
    def __init__(self, Ad: Array, Bd: Array, sigma_p_m: float, sigma_v_mps: float,
                 q_v: float = 1e-5, q_p: float = 1e-8, q_a: float = 1e-6, q_d: float = 0.0,
                 Ts: float = 0.05) -> None:
        """``q_*`` are the process-noise variances per step of ``V_z``, ``P_z``, ``a_z`` and
        of the disturbance ``d`` (``q_d = 0``: no disturbance state, the plain 3-state
        filter).  ``Ts`` is the sample time (how ``d`` enters ``V_z`` and ``P_z``)."""
        self._Ad = np.asarray(Ad, float)
        self._Bd = np.asarray(Bd, float).reshape(-1)
        self._noise = (max(sigma_v_mps, 1e-5) ** 2, max(sigma_p_m, 1e-5) ** 2)
        self._q = (q_v, q_p, q_a, q_d)
        self.Ts = Ts
        self.has_disturbance = q_d > 0.0
        self.beta = 1.0
        self._xf: Array | None = None
        self._build()

    def _build(self) -> None:
        ns = 4 if self.has_disturbance else 3
        A = np.zeros((ns, ns))
        A[:3, :3] = self._Ad
        A[0, 2] *= self.beta
        A[1, 2] *= self.beta
        B = np.zeros(ns)
        B[:3] = self._Bd
        B[0] *= self.beta
        B[1] *= self.beta
        if self.has_disturbance:
            A[3, 3] = 1.0
            A[0, 3] = self.Ts
            A[1, 3] = 0.5 * self.Ts * self.Ts
        C = np.zeros((2, ns))
        C[0, 0] = C[1, 1] = 1.0
        Qn = np.diag(self._q[:ns])
        Rn = np.diag(self._noise)
        P = dare_doubling(A.T, C.T, Qn, Rn)  # the filter DARE is the dual one
        S = C @ P @ C.T + Rn
        self.A, self.B, self.C = A, B, C
        self.L = np.linalg.solve(S.T, (P @ C.T).T).T  # P Cᵀ S⁻¹ without forming S⁻¹

    @property
    def x(self) -> Array | None:
        """The plant estimate ``(V_z, P_z, a_z)`` (a view; None before the first step)."""
        return None if self._xf is None else self._xf[:3]

    @property
    def disturbance(self) -> float:
        """The estimated acceleration disturbance ``d`` [m/s²] (0 without that state)."""
        if self._xf is None or not self.has_disturbance:
            return 0.0
        return float(self._xf[3])

    def set_model(self, beta: float, d: float | None = None) -> None:
        """Use input gain ``β`` from now on (and start ``d`` at the given value)."""
        if not (np.isfinite(beta) and beta > 0.0):
            raise ValueError(f"input gain must be a positive number, got {beta}")
        self.beta = float(beta)
        self._build()
        if d is not None and self._xf is not None and self.has_disturbance:
            self._xf[3] = float(d)

    def reset(self, v_mps: float, p_m: float, a_mps2: float = 0.0) -> None:
        """Restart at a measurement; the disturbance estimate is kept (it is a property of
        the vehicle, not of the moment)."""
        d = self.disturbance
        xf = [v_mps, p_m, a_mps2] + ([d] if self.has_disturbance else [])
        self._xf = np.array(xf, dtype=np.float64)

    def step(self, v_meas: float, p_meas: float, u_prev: float) -> Array:
        """Predict with the previous command, correct with the new measurement."""
        y = np.array([v_meas, p_meas])
        if self._xf is None:
            self.reset(v_meas, p_meas)
            assert self._xf is not None
            return self._xf[:3].copy()
        xp = self.A @ self._xf + self.B * u_prev
        self._xf = xp + self.L @ (y - self.C @ xp)
        return self._xf[:3].copy()
