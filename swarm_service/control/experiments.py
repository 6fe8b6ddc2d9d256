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

from swarm_service.control.guard import GuardLimits, check_candidate
from swarm_service.control.hdp import HdpPaperLearner, QPIConfig, QPILearner, lyapunov_value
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
    nx, q, _m = pr.A.shape[0], pr.q, pr.m
    N = len(scenario.offsets_m)
    d = np.array(scenario.offsets_m)
    Ad, Bd = pr.discrete
    Apd, Bpd = zoh(pr.A, pr.B, Ts)
    H = pr.H if pr.H.shape[1] in (1, q) else np.eye(q)
    Ed, Hd = zoh(pr.E, H, Ts)
    obs = ObserverStep(pr.E)
    gust = BoundedGust.make(scenario.gust_W, rng)
    fgust = [BoundedGust.make(scenario.follower_gust_W, rng) for _ in range(N)]
    exc_amp = scenario.excitation
    limits = GuardLimits()
    K_init = K0 if K0 is not None else initial_gain(pr, discrete=True)
    Ks = [K_init.copy() for _ in range(N)]
    learners: list[QPILearner | HdpPaperLearner | None] = []
    for _ in range(N):
        if kind == "rls":
            learners.append(QPILearner(pr.Qd, pr.Rd, K_init, qpi))
        elif kind == "rls-paper":
            P0 = lyapunov_value(Ad, Bd, pr.Qd, pr.Rd, K_init, pr.gamma)
            learners.append(HdpPaperLearner(Ad, Bd, pr.Qd, pr.Rd, K_init, P0, mu_paper,
                                            pr.gamma))
        else:
            learners.append(None)
    qr_done = False
    # initial conditions
    if leader_profile is not None:
        h0, hd0, _ = leader_profile(0.0)
        v = np.array([h0, hd0])
    else:
        v = np.array([1.0, 0.0])[:q] + 0.1
    v_star = v.copy()
    xs = []
    for i in range(N):
        x = np.array(scenario.x0[i], float).copy()
        if leader_profile is not None:
            x[1] += v[0] + d[i]  # start relative to the formation point
        xs.append(x)
    zs = [np.zeros(q) for _ in range(N)]
    zetas = [np.array(scenario.zeta0, float)[:q].copy() for _ in range(N)]
    steps = round(T_s / Ts)
    t_arr = np.arange(steps) * Ts
    lead = np.zeros(steps)
    fol = np.zeros((steps, N))
    ferr = np.zeros((steps, N))
    Khist: list[list[Array]] = [[] for _ in range(N)]
    Phist: list[list[tuple[int, Array]]] = [[] for _ in range(N)]
    accepted = [0] * N
    rejected: list[dict[str, int]] = [{} for _ in range(N)]
    upd_t: list[list[float]] = [[] for _ in range(N)]
    Kl = np.array([[4.0, 3.0]]) if leader_profile is not None else 0.5 * np.eye(q)
    w_hi = 0.25 * np.pi / Ts  # keep exploration well below Nyquist
    exc = [_excitation(rng, exc_amp, w_hi=w_hi) for _ in range(N)]
    for k in range(steps):
        t = k * Ts
        adj = schedule.at(t)
        # leader
        if leader_profile is not None:
            hs, hds, hdds = leader_profile(t)
            v_star = np.array([hs, hds])
            w = hdds - float((Kl @ (v - v_star))[0]) + gust(t)
            w_vec = np.array([w])
        else:
            w_vec = -Kl @ (v - v_star)
            w_vec[-1] += gust(t)
        lead[k] = v[0]
        all_zeta = [v, *zetas]
        new_zetas = []
        for i in range(N):
            nb = [(observer_gain * adj[i + 1, j], all_zeta[j]) for j in range(N + 1)
                  if adj[i + 1, j] != 0]
            new_zetas.append(obs(zetas[i], nb, Ts))
        us = []
        for i in range(N):
            x, z = xs[i], zs[i]
            xi = np.concatenate([x, z])
            if kind == "consensus":
                pos = np.array([v[0]] + [float((pr.C @ xx)[0]) for xx in xs])
                vel = np.array([v[1]] + [float(xx[0]) for xx in xs])
                offs = np.concatenate([[0.0], d])
                a = consensus_accel(i + 1, adj, pos, vel, offs, *consensus_gains)
                u = np.array([a / pr.b])
            else:
                u = -Ks[i] @ xi + exc[i](t) * (0.0 if kind == "fixed" else 1.0)
            us.append(u)
            fol[k, i] = float((pr.C @ x)[0])
            ferr[k, i] = float((pr.C @ x)[0]) - d[i] + float((pr.F @ v)[0])
        for i in range(N):
            x, z, u = xs[i], zs[i], us[i]
            drive = pr.F @ zetas[i] - d[i]
            e_hat = pr.C @ x + drive
            x_next = Apd @ x + Bpd @ u
            if scenario.follower_gust_W > 0:
                x_next = x_next + Bpd[:, 0] * fgust[i](t) / pr.b
            z_next = pr.internal_model_step(z, e_hat)
            xi = np.concatenate([x, z])
            xi_next = np.concatenate([x_next, z_next])
            xi_reg = pr.regulated_successor(xi_next, drive)
            L = learners[i]
            if L is not None:
                c = L.observe(xi, u, xi_reg)
                if c is not None:
                    reason = check_candidate(c.K, c.P, Ks[i], Ad, Bd, limits) if guard else None
                    if reason is None:
                        L.accept(c)
                        Ks[i] = c.K.copy()
                        accepted[i] += 1
                        upd_t[i].append(t)
                    else:
                        L.reject(c)
                        rejected[i][reason] = rejected[i].get(reason, 0) + 1
                    Phist[i].append((k, c.P))
            xs[i], zs[i] = x_next, z_next
            Khist[i].append(Ks[i].copy())
        if kind == "qr-solver" and not qr_done and t + Ts >= qr_batch_s:
            # Algorithm 1 is a batch method: one gain update after the data window.
            assert qr_gains is not None, "qr-solver needs the batch gains (qr_gains)"
            for i in range(N):
                reason = (check_candidate(qr_gains[i], qr_P[i] if qr_P else np.eye(nx + q),
                                          Ks[i], Ad, Bd, limits) if guard else None)
                if reason is None:
                    Ks[i] = qr_gains[i].copy()
                    accepted[i] += 1
                    upd_t[i].append(t)
                else:
                    rejected[i][reason] = rejected[i].get(reason, 0) + 1
            qr_done = True
            exc = [_excitation(rng, 0.0) for _ in range(N)]
        zetas = new_zetas
        v = Ed @ v + Hd @ w_vec
        if leader_profile is None:
            v_star = Ed @ v_star
    samples = [getattr(L, "samples", 0) if L is not None else 0 for L in learners]
    return DigitalRun(t_arr, lead, fol, ferr, Khist, Phist, accepted, rejected, Ks, samples,
                      upd_t)


def time_to_formation(t: Array, err: Array, threshold: float) -> float:
    """First time after which every follower's |error| stays within ``threshold``; NaN if
    never."""
    bad = np.any(np.abs(err) > threshold, axis=1)
    if bad[-1]:
        return float("nan")
    idx = np.nonzero(bad)[0]
    return float(t[idx[-1] + 1]) if idx.size else float(t[0])
