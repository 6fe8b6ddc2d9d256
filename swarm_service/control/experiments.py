"""Offline computational experiments of the paper (Section IV), used by ``swarm reproduce``.

Two simulators of the 3-agent system (leader + 2 followers, distributed observer over the
T1/T2 schedule):

* :func:`collect_qr_data` — continuous time, RK4 at 1 ms; the integrals of eq. (15) are extra
  ODE states, so they are as accurate as the trajectory (Algorithm 1 needs accurate integrals
  to reach 1e-5).
* :func:`simulate_digital` — the digital controller the agents run: plant and leader
  discretised exactly (ZOH) at ``Ts``, observer and internal model advanced per sample, an
  online learner (or a fixed/batch gain, or the consensus baseline) in the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from swarm_service.control.guard import GuardLimits, RejectReason, check_candidate
from swarm_service.control.hdp import (
    Candidate,
    HdpPaperLearner,
    QPIConfig,
    QPILearner,
    lyapunov_value,
)
from swarm_service.control.linalg import Array, quad_basis
from swarm_service.control.models import BoundedGust, Problem, zoh
from swarm_service.control.observer import ObserverStep, SwitchingSchedule, consensus_accel
from swarm_service.control.qr_solver import IntegralData
from swarm_service.control.riccati import care, dare


def initial_gain(pr: Problem, discrete: bool) -> Array:
    """A stabilising but deliberately sub-optimal initial gain ``K_0`` (LQR with R x 10,
    Q / 10): far enough from ``K*`` that learning has something to do."""
    if discrete:
        Ad, Bd = pr.discrete
        return dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10.0).K
    A, B = pr.continuous
    return care(A, B, pr.Q * 0.1, pr.R * 10.0).K


def _excitation(rng: np.random.Generator, amp: float, n: int = 12,
                w_lo: float = 0.3, w_hi: float = 30.0) -> Callable[[float], float]:
    """Sum of sinusoids with random frequencies [rad/s] and phases; ``|e| <= amp``."""
    w = rng.uniform(w_lo, w_hi, n)
    ph = rng.uniform(0, 2 * np.pi, n)

    def e(t: float) -> float:
        return float(amp / n * np.sum(np.sin(w * t + ph)))

    return e


@dataclass(frozen=True)
class Scenario:
    """The 3-agent scenario: offsets, initial conditions, leader reference, disturbances."""

    offsets_m: tuple[float, ...] = (1.0, -1.0)
    """Formation offsets ``d_i`` of the followers (output shifts)."""
    x0: tuple[tuple[float, ...], ...] = ((0.0, 0.5), (0.0, -0.8))
    """Initial follower states relative to their formation point."""
    zeta0: tuple[float, ...] = (0.0, 0.0)
    gust_W: float = 0.05
    """Bound ``W`` of the leader's disturbance (Assumption 1)."""
    follower_gust_W: float = 0.0
    excitation: float = 0.05
    """Exploration amplitude on ``u`` (units of u)."""
    seed: int = 1


def collect_qr_data(pr: Problem, K0: Array, scenario: Scenario, schedule: SwitchingSchedule,
                    T_s: float = 5.0, interval_s: float = 0.1, dt: float = 1e-3,
                    excitation: float | None = None,
                    leader_profile: Callable[[float], tuple[float, float, float]] | None = None,
                    observer_gain: float = 1.0, Dbar_known: bool = False,
                    ) -> list[IntegralData]:
    """Algorithm 1 steps 6-13: run the continuous 3-agent system under ``u = -K0 ξ + e`` and
    return each follower's interval data: ψ = [v; ζ_i; 1] (the paper's form, ``W = D̄ᵀ P``
    unknown), or with ``Dbar_known`` the scalar drive ``ψ = F ζ_i - d_i`` of the internal
    model (for :func:`qr_solver` with ``Dbar = [0; G2]``)."""
    rng = np.random.default_rng(scenario.seed)
    nx, q, m = pr.A.shape[0], pr.q, pr.m
    n = nx + q
    N = len(scenario.offsets_m)
    p = 1 if Dbar_known else 2 * q + 1
    amp = scenario.excitation if excitation is None else excitation
    exc = [_excitation(rng, amp) for _ in range(N)]
    gust = BoundedGust.make(scenario.gust_W, rng)
    Kl = 0.5 * np.eye(q)
    H = pr.H
    d = np.array(scenario.offsets_m)
    v_star0 = np.array([1.0, 0.0])[:q]
    # state layout: v, v*, then per follower: x, z, zeta, integrals (xx, xu, xpsi)
    ni = n * n + n * m + n * p
    per = nx + q + q + ni

    def split(s: Array, i: int) -> tuple[Array, Array, Array]:
        o = 2 * q + i * per
        return s[o : o + nx], s[o + nx : o + nx + q], s[o + nx + q : o + nx + 2 * q]

    def f(t: float, s: Array) -> Array:
        ds = np.zeros_like(s)
        v, vs = s[:q], s[q : 2 * q]
        if leader_profile is not None:
            hs, hds, hdds = leader_profile(t)
            w = np.array([hdds - 4.0 * (v[0] - hs) - 3.0 * (v[1] - hds) + gust(t)])
        else:
            w = -Kl @ (v - vs)
            w[-1] += gust(t)
        ds[:q] = pr.E @ v + H @ w
        ds[q : 2 * q] = pr.E @ vs
        adj = schedule.at(t)
        zetas = [v] + [split(s, i)[2] for i in range(N)]
        for i in range(N):
            x, z, zeta = split(s, i)
            xi = np.concatenate([x, z])
            u = -K0 @ xi + exc[i](t)
            coupling = sum(observer_gain * adj[i + 1, j] * (zetas[j] - zeta)
                           for j in range(N + 1))
            e_hat = pr.C @ x - d[i] + pr.F @ zeta
            o = 2 * q + i * per
            ds[o : o + nx] = pr.A @ x + pr.B @ u
            ds[o + nx : o + nx + q] = pr.G1 @ z + pr.G2 @ e_hat
            ds[o + nx + q : o + nx + 2 * q] = pr.E @ zeta + coupling
            psi = (pr.F @ zeta - d[i]) if Dbar_known else np.concatenate([v, zeta, [1.0]])
            oi = o + nx + 2 * q
            ds[oi : oi + n * n] = np.kron(xi, xi)
            ds[oi + n * n : oi + n * n + n * m] = np.kron(xi, u)
            ds[oi + n * n + n * m : oi + ni] = np.kron(xi, psi)
        return ds

    s = np.zeros(2 * q + N * per)
    s[:q] = v_star0 + 0.1
    s[q : 2 * q] = v_star0
    if leader_profile is not None:
        h0, hd0, _ = leader_profile(0.0)
        s[:q] = [h0, hd0]
    for i in range(N):
        o = 2 * q + i * per
        x0 = np.array(scenario.x0[i], float)
        if leader_profile is not None:
            x0[1] += s[0] + d[i]
        s[o : o + nx] = x0
        s[o + nx + q : o + nx + 2 * q] = np.array(scenario.zeta0, float)[:q]
    steps_per = round(interval_s / dt)
    rows: list[list[tuple[Array, Array, Array, Array]]] = [[] for _ in range(N)]
    t = 0.0
    for _ in range(round(T_s / interval_s)):
        starts = []
        for i in range(N):
            x, z, _ = split(s, i)
            starts.append(np.concatenate([x, z]))
            o = 2 * q + i * per + nx + 2 * q
            s[o : o + ni] = 0.0
        for _ in range(steps_per):
            k1 = f(t, s)
            k2 = f(t + dt / 2, s + dt / 2 * k1)
            k3 = f(t + dt / 2, s + dt / 2 * k2)
            k4 = f(t + dt, s + dt * k3)
            s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += dt
        for i in range(N):
            x, z, _ = split(s, i)
            xi = np.concatenate([x, z])
            o = 2 * q + i * per + nx + 2 * q
            I = s[o : o + ni].copy()
            rows[i].append((quad_basis(xi) - quad_basis(starts[i]), I[: n * n],
                            I[n * n : n * n + n * m], I[n * n + n * m :]))
    out = []
    for i in range(N):
        dxx, gxx, gxu, gxp = (np.array(c) for c in zip(*rows[i], strict=True))
        out.append(IntegralData(dxx, gxx, gxu, gxp, n, m, p))
    return out


ControllerKind = Literal["rls", "rls-paper", "qr-solver", "fixed", "consensus"]


@dataclass
class DigitalRun:
    """Result of :func:`simulate_digital`."""

    t: Array
    leader_alt: Array
    follower_alt: Array
    """(steps, N) measured output ``C x`` of each follower."""
    formation_err: Array
    """(steps, N) ``C x_i - d_i - C_L v`` (output minus its formation point) [output units]."""
    K_history: list[list[Array]]
    P_history: list[list[tuple[int, Array]]]
    accepted: list[int]
    rejected: list[dict[str, int]]
    final_K: list[Array]
    learner_samples: list[int]
    update_times: list[list[float]] = field(default_factory=list)


Learner = QPILearner | HdpPaperLearner


def online_learner(kind: ControllerKind, pr: Problem, K_init: Array, qpi: QPIConfig | None,
                   mu_paper: float) -> Learner | None:
    """The online learner one follower runs for ``kind``: ours (``rls``) or Algorithm 2 as
    printed (``rls-paper``, its critic started at the value of ``K_init``); None for the
    kinds that fly without one (``fixed``, ``consensus``, and ``qr-solver``, whose gain
    comes from the batch Algorithm 1)."""
    if kind == "rls":
        return QPILearner(pr.Qd, pr.Rd, K_init, qpi)
    if kind == "rls-paper":
        Ad, Bd = pr.discrete
        P0 = lyapunov_value(Ad, Bd, pr.Qd, pr.Rd, K_init, pr.gamma)
        return HdpPaperLearner(Ad, Bd, pr.Qd, pr.Rd, K_init, P0, mu_paper, pr.gamma)
    return None


def initial_states(pr: Problem, scenario: Scenario,
                   leader_profile: Callable[[float], tuple[float, float, float]] | None,
                   ) -> tuple[Array, list[Array], list[Array], list[Array]]:
    """``(v_0, [x_i0], [z_i0], [ζ_i0])``: the leader on its profile (or 0.1 off
    ``v*_0 = [1, 0]``), each follower at ``scenario.x0`` (relative to its formation point when
    there is a profile), internal models at rest, observers at ``scenario.zeta0``."""
    q = pr.q
    if leader_profile is not None:
        h0, hd0, _ = leader_profile(0.0)
        v = np.array([h0, hd0])
    else:
        v = np.array([1.0, 0.0])[:q] + 0.1
    xs = []
    for i, d_i in enumerate(scenario.offsets_m):
        x = np.array(scenario.x0[i], float).copy()
        if leader_profile is not None:
            x[1] += v[0] + d_i  # start relative to the formation point
        xs.append(x)
    zs = [np.zeros(q) for _ in xs]
    zetas = [np.array(scenario.zeta0, float)[:q].copy() for _ in xs]
    return v, xs, zs, zetas


def leader_dynamics(pr: Problem, has_profile: bool) -> tuple[Array, Array, Array]:
    """``(E_d, H_d, K_l)``: the leader's exosystem discretised (ZOH) at ``Ts`` and the gain it
    tracks its reference with.  A profile is tracked on (altitude, climb rate) with poles at
    s² + 3 s + 4; an ``H`` of another width than the input is taken as the identity."""
    q = pr.q
    H = pr.H if pr.H.shape[1] in (1, q) else np.eye(q)
    Ed, Hd = zoh(pr.E, H, pr.Ts)
    Kl = np.array([[4.0, 3.0]]) if has_profile else 0.5 * np.eye(q)
    return Ed, Hd, Kl


def leader_input(t: float, v: Array, v_star: Array, Kl: Array, gust: Callable[[float], float],
                 leader_profile: Callable[[float], tuple[float, float, float]] | None,
                 ) -> tuple[Array, Array]:
    """``(w, v*)``: the leader's input at ``t`` and its reference.  With a profile the leader
    tracks ``(h*, dh*/dt)`` with feed-forward ``d²h*/dt²``; otherwise it tracks ``v*``,
    which the caller advances by ``dv*/dt = E v*``.  The gust enters the last input."""
    if leader_profile is not None:
        hs, hds, hdds = leader_profile(t)
        v_star = np.array([hs, hds])
        w = hdds - float((Kl @ (v - v_star))[0]) + gust(t)
        return np.array([w]), v_star
    w_vec = -Kl @ (v - v_star)
    w_vec[-1] += gust(t)
    return w_vec, v_star


def observer_update(obs: ObserverStep, zetas: list[Array], v: Array, adj: Array,
                    observer_gain: float, Ts: float) -> list[Array]:
    """Eq. (9) for every follower over one sample: ``ζ_i+`` from ``ζ_i`` and the estimates of
    its neighbours in ``adj`` (node 0 is the leader, whose estimate is its state ``v``)."""
    all_zeta = [v, *zetas]
    new_zetas = []
    for i in range(len(zetas)):
        nb = [(observer_gain * adj[i + 1, j], all_zeta[j]) for j in range(len(all_zeta))
              if adj[i + 1, j] != 0]
        new_zetas.append(obs(zetas[i], nb, Ts))
    return new_zetas


def consensus_input(pr: Problem, i: int, adj: Array, v: Array, xs: list[Array], d: Array,
                    gains: tuple[float, float]) -> Array:
    """The consensus baseline's ``u`` for follower ``i`` (0-based): a second-order consensus
    acceleration on the outputs and velocities of all agents, as ``u = a / b``."""
    pos = np.array([v[0]] + [float((pr.C @ xx)[0]) for xx in xs])
    vel = np.array([v[1]] + [float(xx[0]) for xx in xs])
    offs = np.concatenate([[0.0], d])
    a = consensus_accel(i + 1, adj, pos, vel, offs, *gains)
    return np.array([a / pr.b])


def follower_inputs(pr: Problem, kind: ControllerKind, t: float, adj: Array, v: Array,
                    xs: list[Array], zs: list[Array], Ks: list[Array], d: Array,
                    exc: list[Callable[[float], float]],
                    consensus_gains: tuple[float, float]) -> list[Array]:
    """Every follower's ``u`` at ``t``: ``u = -K ξ`` plus exploration (none for ``fixed``),
    or the consensus baseline's."""
    if kind == "consensus":
        return [consensus_input(pr, i, adj, v, xs, d, consensus_gains) for i in range(len(xs))]
    explore = 0.0 if kind == "fixed" else 1.0
    return [-K @ np.concatenate([x, z]) + e(t) * explore
            for x, z, K, e in zip(xs, zs, Ks, exc, strict=True)]  # fmt: skip


def plant_step(Apd: Array, Bpd: Array, x: Array, u: Array, gust_accel: float | None,
               b: float) -> Array:
    """``x+`` of a follower's plant (ZOH) under ``u`` and, if given, a gust acceleration
    [output units/s²] entering with the input (``b`` converts it to units of u)."""
    x_next = Apd @ x + Bpd @ u
    if gust_accel is not None:
        x_next = x_next + Bpd[:, 0] * gust_accel / b
    return x_next


def follower_step(pr: Problem, Apd: Array, Bpd: Array, x: Array, z: Array, u: Array,
                  zeta: Array, d_i: float, gust_accel: float | None,
                  ) -> tuple[Array, Array, Array]:
    """``(x+, z+, ξ̃+)``: one sample of a follower's plant and internal model (eq. 8, driven
    by ``ê = C x + F ζ - d``), and the regulated successor the learners are fed."""
    drive = pr.F @ zeta - d_i
    x_next = plant_step(Apd, Bpd, x, u, gust_accel, pr.b)
    z_next = pr.internal_model_step(z, pr.C @ x + drive)
    return x_next, z_next, pr.regulated_successor(np.concatenate([x_next, z_next]), drive)


def batch_gains(qr_gains: list[Array] | None, qr_P: list[Array] | None, Ks: list[Array],
                Ad: Array, Bd: Array, limits: GuardLimits | None,
                n: int) -> tuple[list[Array], list[RejectReason | None]]:
    """Algorithm 1's one gain update per follower after its data window: ``(gains flown from
    now on, why each batch gain was rejected)``; a rejected one (checked against the gain
    flown, and with an identity ``P`` when ``qr_P`` is not given) keeps the old gain."""
    assert qr_gains is not None, "qr-solver needs the batch gains (qr_gains)"
    reasons = [check_candidate(K_new, qr_P[i] if qr_P else np.eye(n), Ks[i], Ad, Bd, limits)
               if limits is not None else None
               for i, K_new in enumerate(qr_gains)]  # fmt: skip
    return ([K_new.copy() if r is None else K for K_new, K, r in zip(qr_gains, Ks, reasons,
                                                                     strict=True)],
            reasons)  # fmt: skip


def learner_step(L: Learner, xi: Array, u: Array, xi_reg: Array, K: Array, Ad: Array, Bd: Array,
                 limits: GuardLimits | None) -> tuple[Candidate | None, str | None]:
    """Feed the learner one sample ``(ξ, u, ξ̃+)``.  A candidate it proposes is checked
    against the flown ``K`` (``limits`` None: not checked) and accepted or rejected in the
    learner; returns the candidate (None if none) and why it was rejected (None: accepted)."""
    c = L.observe(xi, u, xi_reg)
    if c is None:
        return None, None
    reason = check_candidate(c.K, c.P, K, Ad, Bd, limits) if limits is not None else None
    if reason is None:
        L.accept(c)
    else:
        L.reject(c)
    return c, reason


class _Recorder:
    """What :func:`simulate_digital` keeps per step and per follower."""

    def __init__(self, steps: int, N: int) -> None:
        self.lead = np.zeros(steps)
        self.fol = np.zeros((steps, N))
        self.ferr = np.zeros((steps, N))
        self.K: list[list[Array]] = [[] for _ in range(N)]
        self.P: list[list[tuple[int, Array]]] = [[] for _ in range(N)]
        self.accepted = [0] * N
        self.rejected: list[dict[str, int]] = [{} for _ in range(N)]
        self.update_times: list[list[float]] = [[] for _ in range(N)]

    def outputs(self, k: int, pr: Problem, v: Array, xs: list[Array], d: Array) -> None:
        """Step ``k``: the leader's output and each follower's, and its formation error
        ``C x_i - d_i + F v`` (``F = -C_L``)."""
        self.lead[k] = v[0]
        for i, x in enumerate(xs):
            self.fol[k, i] = float((pr.C @ x)[0])
            self.ferr[k, i] = float((pr.C @ x)[0]) - d[i] + float((pr.F @ v)[0])

    def gain_update(self, i: int, t: float, reason: str | None) -> None:
        """Follower ``i``'s gain update at ``t``: accepted (``reason`` None) or rejected."""
        if reason is None:
            self.accepted[i] += 1
            self.update_times[i].append(t)
        else:
            self.rejected[i][reason] = self.rejected[i].get(reason, 0) + 1

    def candidate(self, i: int, k: int, t: float, c: Candidate, reason: str | None) -> None:
        """A learner's candidate at step ``k``: its verdict and its ``P``."""
        self.gain_update(i, t, reason)
        self.P[i].append((k, c.P))

    def run(self, t: Array, final_K: list[Array], learners: list[Learner | None]) -> DigitalRun:
        """The recorded run; a follower without an online learner took 0 samples."""
        samples = [L.samples if L is not None else 0 for L in learners]
        return DigitalRun(t, self.lead, self.fol, self.ferr, self.K, self.P, self.accepted,
                          self.rejected, final_K, samples, self.update_times)


def simulate_digital(pr: Problem, kind: ControllerKind, scenario: Scenario,
                     schedule: SwitchingSchedule, T_s: float,
                     leader_profile: Callable[[float], tuple[float, float, float]] | None = None,
                     qpi: QPIConfig | None = None, mu_paper: float = 0.9142,
                     qr_batch_s: float = 5.0, consensus_gains: tuple[float, float] = (4.0, 3.0),
                     guard: bool = True, K0: Array | None = None,
                     observer_gain: float = 1.0, qr_gains: list[Array] | None = None,
                     qr_P: list[Array] | None = None) -> DigitalRun:
    """The 3-agent system under the digital controller, learning online.

    ``leader_profile(t) -> (h*, dh*/dt, d²h*/dt²)`` is the leader reference for problems whose
    exosystem is (altitude, climb rate); otherwise the leader follows ``dv*/dt = E v*``.
    ``qr-solver`` flies ``K_0`` with exploration for ``qr_batch_s`` and then swaps to the batch
    gains ``qr_gains`` that Algorithm 1 computed from that window (by
    :func:`collect_qr_data`, whose integrals are exact; 20 Hz sampled-data integrals are too
    coarse for eq. 11, whose continuous model then mismatches the digital loop by O(Ts)).
    """
    rng = np.random.default_rng(scenario.seed)
    Ts = pr.Ts
    N = len(scenario.offsets_m)
    d = np.array(scenario.offsets_m)
    Ad, Bd = pr.discrete
    Apd, Bpd = zoh(pr.A, pr.B, Ts)
    Ed, Hd, Kl = leader_dynamics(pr, leader_profile is not None)
    obs = ObserverStep(pr.E)
    gust = BoundedGust.make(scenario.gust_W, rng)
    fgust = [BoundedGust.make(scenario.follower_gust_W, rng) for _ in range(N)]
    limits = GuardLimits() if guard else None
    K_init = K0 if K0 is not None else initial_gain(pr, discrete=True)
    Ks = [K_init.copy() for _ in range(N)]
    learners = [online_learner(kind, pr, K_init, qpi, mu_paper) for _ in range(N)]
    batch_due = kind == "qr-solver"
    v, xs, zs, zetas = initial_states(pr, scenario, leader_profile)
    v_star = v.copy()
    steps = round(T_s / Ts)
    rec = _Recorder(steps, N)
    w_hi = 0.25 * np.pi / Ts  # keep exploration well below Nyquist
    exc = [_excitation(rng, scenario.excitation, w_hi=w_hi) for _ in range(N)]
    for k in range(steps):
        t = k * Ts
        adj = schedule.at(t)
        w_vec, v_star = leader_input(t, v, v_star, Kl, gust, leader_profile)
        new_zetas = observer_update(obs, zetas, v, adj, observer_gain, Ts)
        us = follower_inputs(pr, kind, t, adj, v, xs, zs, Ks, d, exc, consensus_gains)
        rec.outputs(k, pr, v, xs, d)
        for i, L in enumerate(learners):
            gust_accel = fgust[i](t) if scenario.follower_gust_W > 0 else None
            x_next, z_next, xi_reg = follower_step(pr, Apd, Bpd, xs[i], zs[i], us[i], zetas[i],
                                                   d[i], gust_accel)
            if L is not None:
                xi = np.concatenate([xs[i], zs[i]])
                c, reason = learner_step(L, xi, us[i], xi_reg, Ks[i], Ad, Bd, limits)
                if c is not None:
                    Ks[i] = c.K.copy() if reason is None else Ks[i]
                    rec.candidate(i, k, t, c, reason)
            xs[i], zs[i] = x_next, z_next
            rec.K[i].append(Ks[i].copy())
        if batch_due and t + Ts >= qr_batch_s:
            Ks, reasons = batch_gains(qr_gains, qr_P, Ks, Ad, Bd, limits, pr.A.shape[0] + pr.q)
            for i, reason in enumerate(reasons):
                rec.gain_update(i, t, reason)
            batch_due = False
            exc = [_excitation(rng, 0.0) for _ in range(N)]
        zetas = new_zetas
        v = Ed @ v + Hd @ w_vec
        if leader_profile is None:
            v_star = Ed @ v_star
    return rec.run(np.arange(steps) * Ts, Ks, learners)


def time_to_formation(t: Array, err: Array, threshold: float) -> float:
    """First time after which every follower's |error| stays within ``threshold``; NaN if
    never."""
    bad = np.any(np.abs(err) > threshold, axis=1)
    if bad[-1]:
        return float("nan")
    idx = np.nonzero(bad)[0]
    return float(t[idx[-1] + 1]) if idx.size else float(t[0])
