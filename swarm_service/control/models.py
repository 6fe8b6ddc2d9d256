"""Plant, internal-model and leader models of the paper (Sections II and IV), and the named
problem configurations that every other part of swarm-service uses.

Conventions
-----------
* Drone altitude model, eqs. (35)-(37): states ``x = (V_z, P_z)`` — vertical speed [m/s] and
  altitude [m; up-positive] — in that order, ``A = [[0, 0], [1, 0]]``, ``B = [b; 0]`` with
  ``b = F_c / m = 4 k_f ω² / m`` [m/s² per unit of u].  Gravity is compensated outside the
  model (by the autopilot), so ``dV_z/dt = b u``: ``u`` is a normalised thrust command and the
  vertical acceleration the agent asks for is ``a_z = b u``.
* Internal model, eq. (8): ``dz/dt = G1 z + G2 ê``, ``ê = C x - d + F ζ`` where ``d`` is the
  follower's formation offset (a shift of its output) and ``ζ`` its estimate of the leader state.
* Augmented state, eq. (10): ``ξ = [x; z]``, ``Ā = [[A, 0], [G2 C, G1]]``, ``B̄ = [B; 0]``.
* Digital controller.  The agents run at a sample time ``Ts``; the plant sees ``u`` through a
  zero-order hold and the internal model is advanced exactly over one step with ``ê`` held:
  ``z+ = e^{G1 Ts} z + Γ G2 ê`` (``Γ = ∫_0^Ts e^{G1 s} ds``).  Hence
  ``ξ+ = Ā_d ξ + B̄_d u + D̄_d (F ζ - d)`` with ``Ā_d = [[A_d, 0], [Γ G2 C, e^{G1 Ts}]]``: the part
  of ``ξ+`` driven by the exosystem is known to the agent and is removed before the sample
  reaches a learner (see :meth:`Problem.regulated_successor`).  Discrete costs are
  ``Q_d = Q Ts`` and ``R_d = R Ts`` so that the discrete ``P`` approaches the continuous one as
  ``Ts → 0``.

Named configurations (:data:`PROBLEMS`)
--------------------------------------
``paper``
    Reproduces the paper's Table 1.  ``E = G1 = [[0, 1], [-1, 0]]``, ``G2 = [0; 1]``,
    ``Q = I4``, ``R = 677.2 b²``, ``C = [1 0]``.  With states ordered ``(V_z, P_z)``, ``C = [1 0]``
    regulates the *vertical speed*, not the altitude; it is what the paper's printed numbers
    imply (its Riccati diagonal 227.77, 7.41, 36.88, 37.49 comes out to the printed digits only
    with this choice).  The closed loop under ``P*`` has poles -0.027 ± 1.001j and
    -0.141 ± 0.136j: a slowest time constant of ~37 s, far too slow for the formation times of
    the paper's Table 5.  It stays the reference for the offline experiments.
``altitude``
    What the agents fly.  ``C = [0 1]`` (altitude).  The leader state is ``v = (h_L, dh_L/dt)``
    with ``E = G1 = [[0, 1], [0, 0]]`` (a constant-velocity exosystem): its internal model
    contains constants and ramps, so a follower holds a constant formation offset and rejects a
    constant disturbance (hover-thrust error, a payload drop) with zero steady-state error,
    which the paper's oscillator ``E`` cannot; the slow A→B→A profile is tracked with a small
    lag.  ``F = [-1, 0]`` so ``ê = (P_z - d) - ζ_1``.  ``Q = diag(0.5, 5, 40, 20)``, ``R = 1``:
    continuous closed-loop poles -4.46, -2.95, -1.81 ± 0.82j (slowest time constant 0.55 s), a
    follower settles on its formation within about 3 s.  Sample time 0.05 s (20 Hz).
``robot``
    One axis of the terrestrial robot of eq. (38) as printed: states ``(P, V)``,
    ``A = [[0, 1], [1, 0]]``, ``B = [0; 1]``; the two axes are decoupled and identical, so the
    4x4 ``P`` of Table 3 is that of one axis.  ``E``, ``G1``, ``G2``, ``Q = I4`` and ``C = [1 0]``
    as for ``paper``.  The paper does not give ``R`` for the robot; no scalar ``R`` with
    ``Q = I4`` reproduces Table 3 (its ``p11/p22`` ratio of 25 cannot be reached with this
    ``A``), so ``R`` is the value that fits Table 3's Schur row best in log-least-squares
    (``R = 31.86``); ``swarm reproduce`` prints how far that still is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from swarm_service.control.linalg import Array, as_matrix, expm

G_MPS2 = 9.81
"""Gravity [m/s²] (paper, eq. 36)."""


@dataclass(frozen=True)
class DroneParams:
    """Physical constants of the paper's mini-drone (Section IV-A)."""

    k_f: float = 3.1e-8
    """Rotor thrust constant [N/(rad/s)²]."""
    omega_rpm: float = 22000.0
    """Rotor speed at which ``F_c`` is evaluated [rpm]."""
    mass_kg: float = 0.08
    n_rotors: int = 4

    @property
    def omega_rad_s(self) -> float:
        """Rotor speed [rad/s] (rpm · 2π / 60)."""
        return self.omega_rpm * 2.0 * np.pi / 60.0

    @property
    def thrust_n(self) -> float:
        """``F_c = 4 k_f ω²`` [N]; 0.658 N for the paper's numbers."""
        return self.n_rotors * self.k_f * self.omega_rad_s**2

    @property
    def b(self) -> float:
        """``b = F_c / m`` [m/s² per unit of u]; 8.2269 for the paper's numbers."""
        return self.thrust_n / self.mass_kg


def drone_z(params: DroneParams | None = None) -> tuple[Array, Array]:
    """Eq. (37): ``(A, B)`` of the drone's vertical channel, states ``(V_z, P_z)``."""
    p = params or DroneParams()
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    B = np.array([[p.b], [0.0]])
    return A, B


def robot_axis() -> tuple[Array, Array]:
    """One axis of eq. (38) as printed: states ``(P, V)``, ``A = [[0, 1], [1, 0]]``."""
    return np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[0.0], [1.0]])


def augment(A: Array, B: Array, C: Array, G1: Array, G2: Array) -> tuple[Array, Array]:
    """Eq. (10): ``Ā = [[A, 0], [G2 C, G1]]``, ``B̄ = [B; 0]``."""
    n, m = B.shape
    q = G1.shape[0]
    as_matrix("A", A, (n, n))
    as_matrix("C", C, (None, n))
    as_matrix("G1", G1, (q, q))
    as_matrix("G2", G2, (q, C.shape[0]))
    Abar = np.block([[A, np.zeros((n, q))], [G2 @ C, G1]])
    Bbar = np.vstack([B, np.zeros((q, m))])
    return Abar, Bbar


def zoh(A: Array, B: Array, Ts: float) -> tuple[Array, Array]:
    """Zero-order-hold discretisation: ``A_d = e^{A Ts}``, ``B_d = ∫_0^Ts e^{A s} ds B``.

    Computed from one matrix exponential of the block ``[[A, B], [0, 0]] Ts`` (Van Loan), which
    is exact for singular ``A`` where ``A^{-1}(e^{A Ts} - I) B`` is not defined.
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    Phi = expm(M * Ts)
    return Phi[:n, :n], Phi[:n, n:]


@dataclass(frozen=True, eq=False)
class Problem:
    """One follower's regulation problem: plant, internal model, exosystem, weights.

    Matrices follow the paper's symbols; see the module docstring for the conventions.
    """

    name: str
    A: Array
    B: Array
    C: Array
    E: Array
    G1: Array
    G2: Array
    F: Array
    H: Array
    """Leader input matrix of eq. (1): ``dv/dt = E v + H w``."""
    Q: Array
    R: Array
    Ts: float
    """Sample time of the digital controller and of the discrete learners [s]."""
    gamma: float = 1.0
    """Discount of the discrete cost (Algorithm 2); 1 = undiscounted, as the continuous P*."""
    b: float = 1.0
    """Input scale: physical actuation = ``b · u`` (m/s² per unit u for the drone)."""
    doc: str = field(default="", repr=False)

    @property
    def n(self) -> int:
        """Augmented state dimension ``dim ξ``."""
        return self.A.shape[0] + self.G1.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def q(self) -> int:
        """Exosystem (leader state) dimension."""
        return self.E.shape[0]

    @cached_property
    def continuous(self) -> tuple[Array, Array]:
        """``(Ā, B̄)`` of eq. (10)."""
        return augment(self.A, self.B, self.C, self.G1, self.G2)

    @cached_property
    def discrete(self) -> tuple[Array, Array]:
        """``(Ā_d, B̄_d)`` of the digital controller (module docstring)."""
        Ad, Bd = zoh(self.A, self.B, self.Ts)
        G1d, Gam = zoh(self.G1, self.G2, self.Ts)
        nx = self.A.shape[0]
        q = self.G1.shape[0]
        Abar = np.block([[Ad, np.zeros((nx, q))], [Gam @ self.C, G1d]])
        Bbar = np.vstack([Bd, np.zeros((q, self.m))])
        return Abar, Bbar

    @cached_property
    def internal_model_d(self) -> tuple[Array, Array]:
        """``(e^{G1 Ts}, Γ G2)``: one exact step of eq. (8) with ``ê`` held."""
        return zoh(self.G1, self.G2, self.Ts)

    @property
    def Qd(self) -> Array:
        """Discrete state weight ``Q Ts``."""
        return self.Q * self.Ts

    @property
    def Rd(self) -> Array:
        """Discrete input weight ``R Ts``."""
        return self.R * self.Ts

    def with_(self, **changes: object) -> Problem:
        """A copy with some fields replaced (cached matrices are recomputed)."""
        kw = {f: getattr(self, f) for f in self.__dataclass_fields__}
        kw.update(changes)
        return Problem(**kw)

    def internal_model_step(self, z: Array, e_hat: Array) -> Array:
        """Eq. (8) over one sample: ``z+ = e^{G1 Ts} z + Γ G2 ê``."""
        G1d, G2d = self.internal_model_d
        return G1d @ z + G2d @ e_hat

    def regulated_successor(self, xi_next: Array, drive: Array) -> Array:
        """Remove the exosystem's contribution from a measured successor state.

        ``drive = F ζ_k - d`` is what the internal model saw besides ``C x_k`` during the step;
        the returned ``ξ̃+ = ξ+ - [0; Γ G2 drive]`` equals ``Ā_d ξ + B̄_d u`` exactly, so the
        sample ``(ξ, u, ξ̃+)`` obeys the regulator dynamics the learners identify.
        """
        _, G2d = self.internal_model_d
        out = np.array(xi_next, dtype=np.float64, copy=True)
        out[self.A.shape[0] :] -= G2d @ np.asarray(drive, dtype=np.float64).reshape(-1)
        return out


_E_OSC = np.array([[0.0, 1.0], [-1.0, 0.0]])
_E_CV = np.array([[0.0, 1.0], [0.0, 0.0]])
_G2 = np.array([[0.0], [1.0]])


def paper_drone(params: DroneParams | None = None, Ts: float = 0.1) -> Problem:
    """The ``paper`` configuration (Table 1)."""
    p = params or DroneParams()
    A, B = drone_z(p)
    return Problem(
        name="paper",
        A=A,
        B=B,
        C=np.array([[1.0, 0.0]]),
        E=_E_OSC,
        G1=_E_OSC,
        G2=_G2,
        F=np.array([[-1.0, 0.0]]),
        H=np.eye(2),
        Q=np.eye(4),
        R=np.array([[677.2 * p.b**2]]),
        Ts=Ts,
        b=p.b,
        doc="paper Table 1: C=[1 0] regulates V_z; R = 677.2 b^2",
    )


def altitude(params: DroneParams | None = None, Ts: float = 0.05) -> Problem:
    """The ``altitude`` configuration the agents fly."""
    p = params or DroneParams()
    A, B = drone_z(p)
    return Problem(
        name="altitude",
        A=A,
        B=B,
        C=np.array([[0.0, 1.0]]),
        E=_E_CV,
        G1=_E_CV,
        G2=_G2,
        F=np.array([[-1.0, 0.0]]),
        H=np.array([[0.0], [1.0]]),
        Q=np.diag([0.5, 5.0, 40.0, 20.0]),
        R=np.array([[1.0]]),
        Ts=Ts,
        b=p.b,
        doc="altitude: C=[0 1], constant-velocity exosystem, poles -4.46 -2.95 -1.81±0.82j",
    )


ROBOT_R = 31.86
"""Best log-least-squares fit of R to Table 3's Schur row (see module docstring)."""


def robot(Ts: float = 0.1) -> Problem:
    """The ``robot`` configuration (one axis of eq. 38, Table 3)."""
    A, B = robot_axis()
    return Problem(
        name="robot",
        A=A,
        B=B,
        C=np.array([[1.0, 0.0]]),
        E=_E_OSC,
        G1=_E_OSC,
        G2=_G2,
        F=np.array([[-1.0, 0.0]]),
        H=np.eye(2),
        Q=np.eye(4),
        R=np.array([[ROBOT_R]]),
        Ts=Ts,
        b=1.0,
        doc="robot axis as printed (A=[[0,1],[1,0]]), R fitted to Table 3",
    )


PROBLEMS = {"paper": paper_drone, "altitude": altitude, "robot": robot}
"""Named configurations: name -> factory."""


def problem(name: str, **kwargs: float) -> Problem:
    """Build a named configuration; unknown names raise ``KeyError`` listing the known ones."""
    try:
        factory = PROBLEMS[name]
    except KeyError:
        raise KeyError(f"unknown problem {name!r}; known: {', '.join(sorted(PROBLEMS))}") from None
    return factory(**kwargs)  # type: ignore[operator]


@dataclass(frozen=True)
class BoundedGust:
    """A bounded, smooth random disturbance ``w̃(t)`` with ``|w̃| <= W`` (Assumption 1).

    A sum of ``n`` sinusoids with random frequencies in ``[f_lo, f_hi]`` Hz and random phases,
    scaled so that the bound holds by construction (amplitudes sum to ``W``).
    """

    W: float
    freqs_hz: tuple[float, ...]
    phases: tuple[float, ...]
    weights: tuple[float, ...]

    @staticmethod
    def make(W: float, rng: np.random.Generator, n: int = 4, f_lo: float = 0.05,
             f_hi: float = 0.8) -> BoundedGust:
        f = rng.uniform(f_lo, f_hi, n)
        ph = rng.uniform(0, 2 * np.pi, n)
        w = rng.uniform(0.5, 1.0, n)
        w = w / w.sum()
        return BoundedGust(W, tuple(f), tuple(ph), tuple(w))

    def __call__(self, t: float) -> float:
        s = 0.0
        for f, ph, w in zip(self.freqs_hz, self.phases, self.weights, strict=True):
            s += w * np.sin(2 * np.pi * f * t + ph)
        return self.W * s


def altitude_lagged(tau_s: float, params: DroneParams | None = None, Ts: float = 0.05,
                    q_accel: float = 0.0) -> Problem:
    """The ``altitude`` problem with a first-order actuator lag, as a real autopilot has.

    Plant states ``(V_z, P_z, a_z)``: ``dV_z/dt = a_z``, ``dP_z/dt = V_z``,
    ``da_z/dt = (b u - a_z) / τ``.  At 20 Hz a lag of 50 ms (the mock's default
    ``SIM_ACT_TAU``; ArduCopter's vertical acceleration loop is of the same order) is a whole
    sample: without the lag state the regulator state is not Markov, and a learner that
    assumes it converges to a wrong gain (measured: 2.4x off even without noise).  ``Q`` is
    the ``altitude`` weights with ``q_accel`` on ``a_z``; the augmented ``P`` is 5x5.
    """
    base = altitude(params, Ts)
    p = params or DroneParams()
    A = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0 / tau_s]])
    B = np.array([[0.0], [0.0], [p.b / tau_s]])
    Q = np.diag([0.5, 5.0, q_accel, 40.0, 20.0])
    return base.with_(name="altitude-lagged", A=A, B=B, C=np.array([[0.0, 1.0, 0.0]]), Q=Q,
                      doc=f"altitude with a {tau_s:g} s actuator lag (5 states)")
