"""Pure vehicle physics: a 3-D point mass whose vertical channel is the paper's drone.

Frames and units: NED (north, east, down) in metres, m/s and newtons; angles in radians.
Nothing here reads a clock, a socket or a file. ``step`` takes an explicit ``dt`` and a numpy
``Generator`` for the gust process, so one seed and one command sequence give one trajectory.

Vertical model (paper, eqs. 35-37): ``m dV_z/dt = F_c - m g`` with ``F_c = 4 k_f ω²``,
``m = 0.08 kg`` and ``k_f = 3.1e-8 N/(rad/s)²``. The paper flies at ``ω = 22000 rpm``, which gives
``F_c = 0.658 N`` — less than the weight ``m g = 0.785 N`` — so that figure cannot be the rotor
limit. We take ``ω_max = 39760 rpm`` (4164 rad/s), giving ``F_max = 2.150 N = 2.74 m g``: the
thrust-to-weight of the ArduCopter SITL quad the mock stands for, whose autopilot learns a hover
throttle of 0.365 (``tests/data/sitl-traces/params.json``: MOT_THST_HOVER 0.39 → 0.365); with
the same ratio the mock's autopilot learns the same hover throttle, and its acceleration loop
has the same gain (``g/hover`` m/s² per unit of throttle).

Rotor (``rotor_thrust``): like SITL's motor model (libraries/SITL/SIM_Motor.cpp), thrust is
``F_max·((1-e)c + e c²)`` in the ESC command ``c`` = the motor output mapped from
[spin_min, spin_max] to [0, 1], with the frame's e = 0.65, spin 0.15..0.95; an autopilot that
linearises with the same MOT_THST_EXPO / MOT_SPIN_* gets thrust = throttle·F_max.

What a real vehicle adds to the paper's double integrator:

* thrust limits ``0 ≤ F ≤ F_max`` and a first-order actuator lag ``τ_T dF/dt = F_cmd - F``
  (SITL's motors have none; the mock keeps a short one, SIM_ACT_TAU = 0.02 s);
* a first-order attitude lag ``τ_att`` towards the commanded roll and pitch (the inner attitude
  loop of the autopilot is not simulated further) and a slew-limited yaw;
* drag on the air-relative velocity, linear plus quadratic: ``-(c1 + c2 |v_air|) v_air``;
* ground contact at ``d = 0`` (flat ground at home): no flying below it, inelastic touchdown;
* bounded wind gusts (paper's Assumption 1, ``|w̃| ≤ W``): an Ornstein-Uhlenbeck process ``u``
  is squashed to ``W tanh(|u|) u/|u|`` (strictly inside the ball of radius ``W``) and then
  low-pass filtered, which keeps the bound (a convex combination of points in a ball stays in
  it) and makes the gust velocity continuous with a bounded rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

GRAVITY_M_S2 = 9.81
"""Standard gravity used by the paper [m/s²]."""

PAPER_MASS_KG = 0.08
PAPER_KF = 3.1e-8
"""Rotor thrust coefficient k_f of the paper [N/(rad/s)²]; thrust of the quad is 4·k_f·ω²."""

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
DEFAULT_RPM_MAX = 39760.0


def thrust_from_omega(omega_rad_s: float, k_f: float = PAPER_KF) -> float:
    """Total thrust of four rotors at rotor speed ω [N]: F = 4·k_f·ω²."""
    return 4.0 * k_f * omega_rad_s * omega_rad_s


def omega_from_thrust(thrust_n: float, k_f: float = PAPER_KF) -> float:
    """Rotor speed that gives total thrust F [rad/s] (inverse of ``thrust_from_omega``)."""
    return math.sqrt(max(thrust_n, 0.0) / (4.0 * k_f))


@dataclass(frozen=True, slots=True)
class PhysicsParams:
    """Constants of one simulated vehicle. Units in the names."""

    mass_kg: float = PAPER_MASS_KG
    k_f: float = PAPER_KF
    rpm_max: float = DEFAULT_RPM_MAX
    gravity_m_s2: float = GRAVITY_M_S2
    thrust_tau_s: float = 0.02
    attitude_tau_s: float = 0.08
    yaw_rate_max_rad_s: float = math.radians(90.0)
    drag_lin_n_per_m_s: float = 0.02
    drag_quad_n_per_m2_s2: float = 0.005
    wind_steady_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_max_m_s: float = 0.0
    gust_tc_s: float = 2.0
    rotor_spin_min: float = 0.15
    """Motor output where the rotors start to give thrust (SITL frame default)."""
    rotor_spin_max: float = 0.95
    """Motor output of full thrust ``F_max`` (SITL frame default)."""
    rotor_expo: float = 0.65
    """Thrust curve ``(1-e)c + e c²`` of the rotors (SITL frame ``propExpo``)."""

    @property
    def thrust_max_n(self) -> float:
        """Maximum total thrust 4·k_f·ω_max² [N]."""
        return thrust_from_omega(self.rpm_max * RPM_TO_RAD_S, self.k_f)

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


def rotor_thrust(actuator: float, p: PhysicsParams) -> float:
    """Total rotor thrust [N] for motor output ``actuator`` (0..1), SITL's motor curve:
    ``c = (actuator - spin_min)/(spin_max - spin_min)`` clipped to [0, 1], thrust
    ``F_max·((1-e)c + e c²)`` (libraries/SITL/SIM_Motor.cpp: pwm_to_command, calc_thrust)."""
    span = max(p.rotor_spin_max - p.rotor_spin_min, 1e-6)
    c = min(max((actuator - p.rotor_spin_min) / span, 0.0), 1.0)
    e = p.rotor_expo
    return p.thrust_max_n * ((1.0 - e) * c + e * c * c)


@dataclass(frozen=True, slots=True)
class Command:
    """What the autopilot's inner loop asks of the airframe."""

    thrust_n: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class State:
    """Physical state of one vehicle (NED, SI)."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust_n: float = 0.0
    """Actual (lagged) total rotor thrust [N]."""
    gust_ou: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Unit-variance Ornstein-Uhlenbeck driver of the gust process (dimensionless)."""
    gust_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Current gust velocity, |gust| < W [m/s]."""
    on_ground: bool = True

    @property
    def altitude_m(self) -> float:
        """Height above home [m; up-positive]."""
        return -self.pos_ned_m[2]


def _lag_alpha(dt: float, tau: float) -> float:
    """Exact discretisation of a first-order lag: x += (u - x)·(1 - e^(-dt/τ))."""
    if tau <= 0.0:
        return 1.0
    return 1.0 - math.exp(-dt / tau)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def thrust_axis_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Body z axis (down through the belly) in NED for ZYX Euler angles; thrust acts along -it."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp)


def gust_step(
    ou: tuple[float, float, float],
    gust: tuple[float, float, float],
    p: PhysicsParams,
    dt: float,
    normals: tuple[float, float, float],
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Advance the bounded gust process by dt given three standard normal samples.

    OU driver, exact update: u' = e^(-dt/Tc) u + sqrt(1 - e^(-2dt/Tc)) ξ (stationary N(0, 1)).
    Squash into the open ball of radius W, then low-pass with τ = Tc/4 (keeps |gust| < W).
    """
    tc = max(p.gust_tc_s, 1e-3)
    a = math.exp(-dt / tc)
    b = math.sqrt(max(1.0 - a * a, 0.0))
    u = (a * ou[0] + b * normals[0], a * ou[1] + b * normals[1], a * ou[2] + b * normals[2])
    w_max = max(p.gust_max_m_s, 0.0)
    norm = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if norm > 1e-12 and w_max > 0.0:
        k = w_max * math.tanh(norm) / norm
        target = (k * u[0], k * u[1], k * u[2])
    else:
        target = (0.0, 0.0, 0.0)
    alpha = _lag_alpha(dt, tc / 4.0)
    g = (
        gust[0] + (target[0] - gust[0]) * alpha,
        gust[1] + (target[1] - gust[1]) * alpha,
        gust[2] + (target[2] - gust[2]) * alpha,
    )
    return u, g


def step(
    state: State, cmd: Command, p: PhysicsParams, dt: float, rng: np.random.Generator
) -> State:
    """Advance the airframe by ``dt`` seconds under command ``cmd``.

    Semi-implicit Euler on the translational dynamics
    ``m a = -F b3 + m g e_d - (c1 + c2 |v - w|)(v - w)``, with the ground at ``d = 0``.
    """
    if dt <= 0.0:
        raise ValueError(f"dt must be positive, got {dt}")
    # actuator lag towards the limited command
    f_cmd = min(max(cmd.thrust_n, 0.0), p.thrust_max_n)
    thrust = state.thrust_n + (f_cmd - state.thrust_n) * _lag_alpha(dt, p.thrust_tau_s)
    a_att = _lag_alpha(dt, p.attitude_tau_s)
    roll = state.roll_rad + (cmd.roll_rad - state.roll_rad) * a_att
    pitch = state.pitch_rad + (cmd.pitch_rad - state.pitch_rad) * a_att
    dyaw = _wrap_pi(cmd.yaw_rad - state.yaw_rad)
    max_dyaw = p.yaw_rate_max_rad_s * dt
    yaw = _wrap_pi(state.yaw_rad + min(max(dyaw, -max_dyaw), max_dyaw))

    n0, n1, n2 = rng.standard_normal(3).tolist()
    ou, gust = gust_step(state.gust_ou, state.gust_ned_m_s, p, dt, (n0, n1, n2))

    b3 = thrust_axis_ned(roll, pitch, yaw)
    m = p.mass_kg
    v = state.vel_ned_m_s
    ws = p.wind_steady_ned_m_s
    va = (v[0] - ws[0] - gust[0], v[1] - ws[1] - gust[1], v[2] - ws[2] - gust[2])
    speed_air = math.sqrt(va[0] * va[0] + va[1] * va[1] + va[2] * va[2])
    c = p.drag_lin_n_per_m_s + p.drag_quad_n_per_m2_s2 * speed_air
    acc = (
        (-thrust * b3[0] - c * va[0]) / m,
        (-thrust * b3[1] - c * va[1]) / m,
        (-thrust * b3[2] - c * va[2]) / m + p.gravity_m_s2,
    )
    pos = state.pos_ned_m
    if state.on_ground and acc[2] >= 0.0:
        # resting on the ground: the ground carries the net downward force, friction holds xy
        return replace(
            state,
            pos_ned_m=(pos[0], pos[1], 0.0),
            vel_ned_m_s=(0.0, 0.0, 0.0),
            accel_ned_m_s2=(0.0, 0.0, 0.0),
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            thrust_n=thrust,
            gust_ou=ou,
            gust_ned_m_s=gust,
            on_ground=True,
        )
    vel = (v[0] + acc[0] * dt, v[1] + acc[1] * dt, v[2] + acc[2] * dt)
    new_pos = (pos[0] + vel[0] * dt, pos[1] + vel[1] * dt, pos[2] + vel[2] * dt)
    on_ground = False
    if new_pos[2] >= 0.0:
        # touchdown: inelastic, no penetration of the ground
        new_pos = (new_pos[0], new_pos[1], 0.0)
        vel = (0.0, 0.0, 0.0)
        on_ground = True
    return State(
        pos_ned_m=new_pos,
        vel_ned_m_s=vel,
        accel_ned_m_s2=acc,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        thrust_n=thrust,
        gust_ou=ou,
        gust_ned_m_s=gust,
        on_ground=on_ground,
    )


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Position sensor model: white noise plus a constant bias on the vertical axis."""

    pos_noise_m: float = 0.0001
    vel_noise_m_s: float = 0.0002
    bias_up_m: float = 0.0
    """Added to the reported altitude [m; up-positive], i.e. subtracted from reported down."""


def measure(
    state: State, s: SensorParams, rng: np.random.Generator
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Reported (position NED [m], velocity NED [m/s]) as the EKF would output them."""
    n = rng.standard_normal(6).tolist()
    p, v = state.pos_ned_m, state.vel_ned_m_s
    sp, sv = max(s.pos_noise_m, 0.0), max(s.vel_noise_m_s, 0.0)
    pos = (p[0] + sp * n[0], p[1] + sp * n[1], p[2] + sp * n[2] - s.bias_up_m)
    vel = (v[0] + sv * n[3], v[1] + sv * n[4], v[2] + sv * n[5])
    return pos, vel
