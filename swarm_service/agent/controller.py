"""Per-tick control laws of the leader and the followers — pure, no I/O, no clock.

Follower, every tick (issue 4, point 4): advance its observer ζ_i (eq. 9) over the measured
``dt`` with the neighbours' latest states, form ``ê = (P_z - d) + F ζ``, compute
``u = -K χ + exploration``, saturate ``a_z = b u`` to the named limits, advance the internal
model (eq. 8, one exact step of ``Ts`` with ``ê`` held) and hand the previous sample to the
learner.  Samples taken across a saturation, a gain swap or an irregular tick are not handed
over (the regulator model does not hold for them); the internal model is frozen while the
command saturates (conditional integration, so it does not wind up).

Error coordinates.  The controller and the learner use ``χ = [x - x*; z]`` where
``x* = (ζ_2, ζ_1 + d)`` is the formation point the follower believes in (leader climb rate,
leader altitude + offset), instead of the absolute ``ξ = [x; z]``.  ``χ`` has exactly the
regulator dynamics of ``ξ``: ``x - x*`` obeys ``A, B`` and ``ê = C (x - x*)``, so the learners
identify the same ``(Ā_d, B̄_d)`` and the same Riccati ``P`` and ``K``; the exact successor is
``χ̃_{k+1} = [x_{k+1} - A_d x*_k; z_{k+1}]``.  Why: in absolute coordinates every sample sits
at the operating point (altitude ~3 m, integrator ~-2.8) with millimetres of excitation around
it; the quadratic basis is then so ill-conditioned that 10 µm of sensor noise already keeps the
critic from ever producing a positive-definite candidate (measured).  Around ``x*`` the data are
centred and the QR-RLS sees the excitation.  The law ``u = -K_x (x - x*) - K_z z`` is the
paper's ``u = -K_x x - K_z z`` plus the feedforward ``K_x x*`` (same closed-loop poles); it also
removes the lag on the ramps of the A→B→A profile.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm_service.agent.envelope import CommandShaper, VerticalEnvelope
from swarm_service.control.estimator import VerticalKalman
from swarm_service.control.linalg import Array
from swarm_service.control.models import Problem, zoh
from swarm_service.control.observer import ObserverStep


@dataclass(frozen=True)
class VerticalState:
    """What the controller needs of the vehicle's vertical channel."""

    altitude_m: float
    """Altitude above the EKF origin / home [m; up-positive]."""
    climb_rate_mps: float
    """Vertical speed [m/s; up-positive]."""


@dataclass(frozen=True)
class FollowerOutput:
    a_up_mps2: float
    """Commanded vertical acceleration (gravity excluded) [m/s²; up-positive]."""
    zeta: Array
    """Observer state ζ_i (estimate of the leader's (altitude, climb rate))."""
    formation_error_m: float
    """``(P_z - d) - ζ_1``: distance from the formation point the follower believes in [m]."""
    sample: tuple[Array, Array, Array] | None
    """``(χ_k, u_k, χ̃_{k+1})`` for the learner, or None."""
    saturated: bool
    u: float
    clamped: tuple[str, ...] = ()
    """The envelope stages that changed the command (``agent/envelope.py``)."""
    clamp_started: tuple[str, ...] = ()
    """Those whose episode started this tick (to be reported once)."""


class Exploration:
    """A bounded sum of sinusoids ``|e(t)| <= amplitude`` (persistent excitation)."""

    def __init__(self, amplitude: float, seed: int, w_hi_rad_s: float, n: int = 8,
                 w_lo_rad_s: float = 0.3) -> None:
        # Log-spaced frequencies over the closed-loop band (random phases): every agent gets
        # the same spectral coverage.  Random frequencies sometimes left the low band empty,
        # and then the position and integrator directions of the critic were not excited.
        rng = np.random.default_rng(seed)
        self.amplitude = amplitude
        self.w = np.geomspace(w_lo_rad_s, max(w_hi_rad_s, 2 * w_lo_rad_s), n)
        self.ph = rng.uniform(0.0, 2 * math.pi, n)

    def max_rate(self) -> float:
        """Bound on ``|de/dt|`` (per unit of amplitude times the amplitude) [1/s]."""
        return float(self.amplitude * np.mean(self.w))

    def scaled_to_rate(self, max_rate: float) -> None:
        """Shrink the amplitude so that ``|de/dt| <= max_rate`` (never grow it)."""
        r = self.max_rate()
        if r > max_rate > 0:
            self.amplitude *= max_rate / r

    def __call__(self, t: float) -> float:
        if self.amplitude == 0.0:
            return 0.0
        return float(self.amplitude * np.mean(np.sin(self.w * t + self.ph)))


class FollowerController:
    """The follower's digital controller (``altitude`` problem conventions)."""

    def __init__(self, problem: Problem, offset_m: float, K0: Array, a_up_max: float,
                 a_down_max: float, exploration: Exploration,
                 estimator: VerticalKalman | None = None, exogenous: bool = False,
                 envelope: VerticalEnvelope | None = None,
                 max_error_m: float = math.inf) -> None:
        """``estimator`` (required when the plant has a lag state) filters the telemetry.
        ``envelope``: the vertical limits every command passes through (default: only the
        acceleration bounds ``a_up_max`` / ``a_down_max``).  ``max_error_m``: the largest
        altitude error the linear law acts on (a reference governor beyond it).
        ``exogenous``: learner samples carry the formation point's climb rate after the
        state (``(χ; v*)``, with the same ``v*`` in the successor: the exosystem holds it
        over a step), for a learner built with ``n_exo = 1``."""
        self.pr = problem
        self.exogenous = exogenous
        self.estimator = estimator
        self.nx = problem.A.shape[0]
        if self.nx != 2 and estimator is None:
            raise ValueError("a plant with an actuator-lag state needs an estimator")
        self._u_prev = 0.0
        self.offset_m = offset_m
        self.K = np.array(K0, dtype=np.float64).reshape(1, problem.n)
        self.a_up_max = a_up_max
        self.a_down_max = a_down_max
        self.envelope = envelope or VerticalEnvelope(
            a_up_max, a_down_max, -math.inf, math.inf, climb_max_mps=math.inf,
            descent_max_mps=math.inf)
        self.shaper = CommandShaper(self.envelope)
        self.max_error_m = max_error_m
        self.K_safe: Array | None = None
        """The large-signal gain (``K0``): flown instead of ``K`` while the command runs into
        the jerk or acceleration limit, or the governor acts; ``None``: always ``K``."""
        self.large_signal = False
        self.large_signal_episodes = 0
        self._clamp_run = 0
        self._calm_run = 0
        self.formation_clamps = 0
        """Ticks whose formation point was outside the envelope (clamped to it)."""
        self._fp_active = False
        self.exploration = exploration
        self.observer = ObserverStep(problem.E)
        self.zeta: Array | None = None
        self.z = np.zeros(problem.q)
        self._Apd = zoh(problem.A, problem.B, problem.Ts)[0]
        self._prev: tuple[Array, Array, Array, bool] | None = None  # xi, u, drive, usable

    def hold(self) -> None:
        """Leader lost: keep the last formation altitude (the leader estimate stops moving)."""
        if self.zeta is not None:
            self.zeta = np.array([self.zeta[0], 0.0])

    def set_problem(self, problem: Problem, estimator: VerticalKalman | None) -> None:
        """Fly on a new nominal model (the identified lag): same state layout, new
        ``A, B``; the new filter starts from the old one's estimate (bumpless), and the
        sample spanning the swap is not handed to the learner."""
        if problem.A.shape != self.pr.A.shape:
            raise ValueError("set_problem: the new model must have the same states")
        if problem.A.shape[0] != 2 and estimator is None:
            raise ValueError("a plant with an actuator-lag state needs an estimator")
        old = self.estimator
        if estimator is not None and old is not None and old.x is not None:
            x = old.x
            estimator.reset(float(x[0]), float(x[1]), float(x[2]))
            if old.has_disturbance and estimator.has_disturbance:
                estimator.set_model(estimator.beta, old.disturbance)
        self.pr = problem
        self.estimator = estimator
        self._Apd = zoh(problem.A, problem.B, problem.Ts)[0]
        self._prev = None

    def reset_observer(self, zeta: Array) -> None:
        """Start the observer at a known leader state (e.g. the first one received)."""
        self.zeta = np.array(zeta, dtype=np.float64)

    def _z1_for(self, K: Array, x: Array, u_target: float) -> None:
        """Set ``z_1`` so that ``-K ξ = u_target`` (bumpless transfer on the integrator)."""
        nx = self.pr.A.shape[0]
        k1 = float(K[0, nx])
        if abs(k1) < 1e-9:
            return
        rest = float(K[0, :nx] @ x) + float(K[0, nx + 1 :] @ self.z[1:])
        self.z[0] = (-u_target - rest) / k1

    def initialise(self, meas: VerticalState) -> None:
        """Bumpless start: choose the internal-model state so that ``u = 0`` (hover) now.

        Without this the controller starts from ``z = 0``, i.e. it first drives the altitude
        towards 0 until its integrators have wound up to the operating point.
        """
        if self.estimator is not None:
            self.estimator.reset(meas.climb_rate_mps, meas.altitude_m)
        x = self._state(meas, advance=False)
        zeta = self.zeta if self.zeta is not None else np.array(
            [meas.altitude_m - self.offset_m, 0.0])
        self.z = np.zeros(self.pr.q)
        self._z1_for(self.K, x - self.formation_point(zeta), 0.0)
        self._prev = None
        self.shaper.reset(0.0)

    def track_leader(self, neighbours: Sequence[tuple[float, Array]], dt: float) -> Array:
        """Advance only the leader observer (eq. 9) while we do not command the vehicle, so
        that the formation point is current when control resumes."""
        if self.zeta is not None:
            self.zeta = self.observer(self.zeta, neighbours, dt)
        elif neighbours:
            self.zeta = np.array(neighbours[0][1], dtype=np.float64)
        return self.zeta if self.zeta is not None else np.zeros(self.pr.q)

    def resume(self, meas: VerticalState) -> None:
        """Take control back after a gap (link lost, autopilot override).

        The filter restarts at the fresh measurement, the internal-model state from before the
        gap is kept (it carries the steady-state effort, e.g. a disturbance it was taking
        out), and so the formation error accumulated meanwhile is corrected at once by the
        state feedback instead of being absorbed into the integrators.  The sample spanning
        the gap is not handed to the learner.
        """
        if self.estimator is not None:
            self.estimator.reset(meas.climb_rate_mps, meas.altitude_m)
        self._prev = None
        self.shaper.reset(0.0)  # the autopilot's target may have timed out meanwhile

    def set_gain(self, K: Array, bumpless: bool = True) -> None:
        """Swap the gain; with ``bumpless`` the integrator is shifted so ``u`` is continuous.

        The sample that spans the swap is not handed to the learner (the internal-model state
        was moved by the controller, not by eq. 8).
        """
        K = np.array(K, dtype=np.float64).reshape(1, self.pr.n)
        if bumpless and self._prev is not None:
            chi_p = self._prev[0]
            x = chi_p[: self.nx]
            u_now = float((-self.K @ np.concatenate([x, self.z]))[0])
            self.K = K
            self._z1_for(K, x, u_now)
            self._prev = (self._prev[0], self._prev[1], self._prev[2], False)
        else:
            self.K = K

    def step(self, meas: VerticalState, dt: float, t: float,
             neighbours: Sequence[tuple[float, Array]], regular: bool = True) -> FollowerOutput:
        """One tick.  ``neighbours`` are ``(a_ij, ζ_j)``; ``regular`` is False when the tick
        came late or after a gap (its sample is then not given to the learner)."""
        pr = self.pr
        x = self._state(meas, advance=True)
        sample = None
        if self._prev is not None:
            chi_p, u_p, xstar_p, usable = self._prev
            if usable and regular:
                Apd = self._Apd
                succ = np.concatenate([x - Apd @ xstar_p, self.z])
                if self.exogenous:
                    v = xstar_p[:1]
                    sample = (np.concatenate([chi_p, v]), u_p, np.concatenate([succ, v]))
                else:
                    sample = (chi_p, u_p, succ)
        if self.zeta is None:
            # no leader information yet: believe we are in formation
            self.zeta = np.array([meas.altitude_m - self.offset_m, 0.0])
        self.zeta = self.observer(self.zeta, neighbours, dt)
        zeta = self.zeta
        n_clamps = self.formation_clamps
        xstar = self.formation_point(zeta)
        fp_clamped = self.formation_clamps != n_clamps
        governed = False
        err = float(x[1] - xstar[1])
        if abs(err) > self.max_error_m:
            # reference governor: far from the formation point, the regulator sees a
            # point at most max_error_m away (moving towards the real one), so the linear
            # law never asks for a large-signal manoeuvre the jerk and acceleration limits
            # would turn into a limit cycle; the integrators hold meanwhile
            xstar = xstar.copy()
            xstar[1] = float(x[1]) - math.copysign(self.max_error_m, err)
            governed = True
        self._schedule(x - xstar, governed)
        chi = np.concatenate([x - xstar, self.z])
        e_hat = pr.C @ (x - xstar)  # = C x - d + F ζ
        K_fly = self.K_safe if self.large_signal and self.K_safe is not None else self.K
        u_lin = float((-K_fly @ chi)[0]) + self.exploration(t)
        a = pr.b * u_lin
        shaped, started = self.shaper(a, meas.altitude_m, meas.climb_rate_mps, dt)
        a_sat = shaped.a_up_mps2
        saturated = bool(shaped.clamped) or governed
        u = np.array([a_sat / pr.b])
        if not saturated:  # conditional integration: no wind-up while the envelope acts
            self.z = pr.internal_model_step(self.z, e_hat)
        self._u_prev = float(u[0])
        self._clamp_run = self._clamp_run + 1 if {"jerk", "accel"} & set(shaped.clamped) else 0
        saturated = saturated or self.large_signal
        self._prev = (chi, u, xstar, not saturated)
        if fp_clamped:
            clamped = ("formation_point", *shaped.clamped)
            if not self._fp_active:
                started = ("formation_point", *started)
        else:
            clamped = shaped.clamped
        self._fp_active = fp_clamped
        return FollowerOutput(a_sat, zeta.copy(), float(e_hat[0]), sample, saturated, float(u[0]),
                              clamped, started)

    LARGE_SIGNAL_ENTER_TICKS = 3
    """Consecutive ticks at the jerk or acceleration limit that mean a large-signal regime."""
    LARGE_SIGNAL_CALM_TICKS = 40
    """Ticks without a limit and with the error below half the governor's bound before the
    learned gain flies again (2 s at 20 Hz)."""

    def _schedule(self, dx: Array, governed: bool) -> None:
        """Gain scheduling by signal size.  The learned gain is optimal for the linear model,
        but under the autopilot's jerk limit (5 m/s³ on ArduCopter) a gain near the Riccati
        gain falls into a limit cycle after a large error (measured on real SITL: ±1.2 m,
        down to the ground, after a neighbour's restart); ``K0`` is stabilising for large and
        small errors under that limit (tests/unit/test_agent_envelope.py).  So: ``K0`` while
        the command runs into the limits or the governor acts, the learned gain once it has
        been calm for ``LARGE_SIGNAL_CALM_TICKS``.  The integrator is not shifted at a switch
        (shifting it to keep ``u`` continuous across gains this different wound the loop up,
        measured); the shaper's jerk limit keeps the command continuous instead."""
        if self.K_safe is None:
            return
        big = governed or self._clamp_run >= self.LARGE_SIGNAL_ENTER_TICKS
        if big:
            self._calm_run = 0
            if not self.large_signal:
                self.large_signal = True
                self.large_signal_episodes += 1
            return
        if self.large_signal:
            small = abs(float(dx[1])) < 0.5 * self.max_error_m and self._clamp_run == 0
            self._calm_run = self._calm_run + 1 if small else 0
            if self._calm_run >= self.LARGE_SIGNAL_CALM_TICKS:
                self.large_signal = False

    def formation_point(self, zeta: Array) -> Array:
        """``x* = (ζ_2, ζ_1 + d[, 0])``: climb rate, altitude (and acceleration) of the
        formation point, kept inside the envelope: an altitude outside
        ``[min_altitude_m, max_altitude_m]`` is replaced by the nearest bound (with climb
        rate 0), and the climb rate is bounded by the envelope's speeds, whatever the
        neighbours say."""
        env = self.envelope
        xs = np.zeros(self.nx)
        alt = float(zeta[0]) + self.offset_m
        vz = float(zeta[1])
        alt_c = env.clamp_altitude(alt)
        if alt_c != alt:
            vz = 0.0
        vz_c = min(max(vz, -env.descent_max_mps), env.climb_max_mps)
        if alt_c != alt or vz_c != float(zeta[1]):
            self.formation_clamps += 1
        xs[0], xs[1] = vz_c, alt_c
        return xs

    def _state(self, meas: VerticalState, advance: bool) -> Array:
        """Plant state: raw ``(V_z, P_z)``, or the filter's ``(V_z, P_z, a_z)``."""
        if self.estimator is None:
            return np.array([meas.climb_rate_mps, meas.altitude_m])
        if not advance:
            assert self.estimator.x is not None
            return self.estimator.x.copy()
        return self.estimator.step(meas.climb_rate_mps, meas.altitude_m, self._u_prev)


class LeaderController:
    """The leader flies ``h*(t)`` (eq. 1 with ``w = ḧ* - K_l (v - v*)``)."""

    def __init__(self, low_m: float, high_m: float, period_s: float, kp: float, kv: float,
                 a_up_max: float, a_down_max: float,
                 envelope: VerticalEnvelope | None = None) -> None:
        self.c = 0.5 * (low_m + high_m)
        self.a = 0.5 * (high_m - low_m)
        self.w = 2 * math.pi / period_s
        self.kp, self.kv = kp, kv
        self.a_up_max, self.a_down_max = a_up_max, a_down_max
        self.envelope = envelope or VerticalEnvelope(
            a_up_max, a_down_max, -math.inf, math.inf, climb_max_mps=math.inf,
            descent_max_mps=math.inf)
        self.shaper = CommandShaper(self.envelope)
        self.clamp_started: tuple[str, ...] = ()

    def reference(self, t: float) -> tuple[float, float, float]:
        """``(h*, dh*/dt, d²h*/dt²)`` at ``t`` seconds into the profile."""
        w = self.w
        return (self.c - self.a * math.cos(w * t), self.a * w * math.sin(w * t),
                self.a * w * w * math.cos(w * t))

    def step(self, meas: VerticalState, t: float, dt_s: float = 0.0) -> tuple[float, Array]:
        """Returns the commanded acceleration and ``v = ζ_0`` (measured altitude, climb rate);
        ``dt_s`` is the time since the last command (0: no jerk limit this tick)."""
        h, hd, hdd = self.reference(t)
        env = self.envelope
        h_c = env.clamp_altitude(h)
        if h_c != h:  # a profile outside the envelope: hold its edge
            h, hd, hdd = h_c, 0.0, 0.0
        a = hdd + self.kp * (h - meas.altitude_m) + self.kv * (hd - meas.climb_rate_mps)
        shaped, self.clamp_started = self.shaper(a, meas.altitude_m, meas.climb_rate_mps,
                                                 dt_s)
        return shaped.a_up_mps2, np.array([meas.altitude_m, meas.climb_rate_mps])
