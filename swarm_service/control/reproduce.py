"""The paper's computational experiments (Section IV), run offline for ``swarm reproduce``.

Everything here is pure computation and returns plain data; printing and plotting live in
:mod:`swarm_service.ops.reproduce`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_service.control.experiments import (
    DigitalRun,
    Scenario,
    collect_qr_data,
    initial_gain,
    simulate_digital,
    time_to_formation,
)
from swarm_service.control.hdp import QPIConfig
from swarm_service.control.linalg import Array, is_pd, rel_err
from swarm_service.control.models import problem
from swarm_service.control.observer import paper_schedule
from swarm_service.control.qr_rls import count_step_flops
from swarm_service.control.qr_solver import qr_solver, qr_solver_flops
from swarm_service.control.riccati import care, dare

PAPER = {
    "drone": {"riccati": [227.77, 7.41, 36.88, 37.49], "qr_solver": [227.76, 7.40, 36.88, 37.48],
              "rls": [199.43, 7.41, 35.64, 38.01]},
    "robot": {"riccati": [260.6, 10.32, 45.76, 43.52], "qr_solver": [260.1, 10.45, 45.75, 42.52],
              "rls": [255.52, 9.82, 46.86, 50.63]},
    "flops": {"drone": {"qr_solver": 1082, "rls": 792}, "robot": {"qr_solver": 2164, "rls": 1584}},
    "formation": {"qr_solver": {"time_s": 8.2, "error_cm": 2.64},
                  "rls": {"time_s": 15.6, "error_cm": 5.83},
                  "consensus": {"time_s": 8.6, "error_cm": 2.8}},
}
"""The paper's printed values (Tables 1-5), shown beside ours."""

FORMATION_THRESHOLD_M = 0.05
"""A follower is "in formation" while its |formation error| <= 5 cm."""


def altitude_profile(center_m: float = 2.5, amplitude_m: float = 0.5,
                     period_s: float = 30.0) -> Any:
    """The A→B→A leader reference: ``h*(t) = c - a cos(2π t / T)`` (2 m → 3 m → 2 m)."""
    w = 2 * math.pi / period_s

    def prof(t: float) -> tuple[float, float, float]:
        return (center_m - amplitude_m * math.cos(w * t), amplitude_m * w * math.sin(w * t),
                amplitude_m * w * w * math.cos(w * t))

    return prof


@dataclass
class Experiment:
    """Raw results kept for plotting."""

    summary: dict[str, Any]
    qr_history: dict[str, list[Array]]
    rls_history: dict[str, list[tuple[int, Array]]]
    rls_paper_history: dict[str, list[tuple[int, Array]]]
    p_star: dict[str, Array]
    runs: dict[str, DigitalRun]


def _outcome(hist: list[tuple[int, Array]], P_ref: Array) -> tuple[str, float]:
    if not hist:
        return "stalled", float("nan")
    P = hist[-1][1]
    if not np.all(np.isfinite(P)):
        return "diverged", float("nan")
    e = rel_err(P, P_ref)
    if e <= 0.05 and is_pd(P):
        return "converged", e
    errs = [rel_err(h[1], P_ref) for h in hist if np.all(np.isfinite(h[1]))]
    if e > 1.0 or (len(errs) > 10 and e > 2 * min(errs[: len(errs) // 2])) or not is_pd(P):
        return "diverged", e
    return "stalled", e


def _diag(P: Array) -> list[float]:
    return [float(v) for v in np.diag(P)]


def run_plant(name: str, key: str, seed: int = 1) -> tuple[dict[str, Any], Experiment]:
    """Tables 1/3 for one plant: Riccati, QR-solver, literal RLS, our RLS."""
    pr = problem(name)
    A, B = pr.continuous
    ref_c = care(A, B, pr.Q, pr.R)
    Ad, Bd = pr.discrete
    ref_d = dare(Ad, Bd, pr.Qd, pr.Rd, pr.gamma)
    sched = paper_schedule()
    K0c = initial_gain(pr, discrete=False)
    sc = Scenario(excitation=0.1 if key == "drone" else 0.5, seed=seed)
    data = collect_qr_data(pr, K0c, sc, sched, T_s=5.0, interval_s=0.1)
    qr = qr_solver(data[0], K0c, pr.Q, pr.R, 10, A_nominal=A, B_nominal=B)
    # Algorithm 2 as printed: Ts = 0.1 s, mu = 0.9142, 200 samples (Figs. 5, 10), no guard.
    lit = simulate_digital(pr, "rls-paper", Scenario(excitation=0.1, seed=seed), sched, 20.0,
                           guard=False)
    outcome, lit_err = _outcome(lit.P_history[0], ref_d.P)
    lit_P = lit.P_history[0][-1][1] if lit.P_history[0] else np.full((pr.n, pr.n), np.nan)
    # Our converging learner on the same plant and sample time.
    ours = simulate_digital(pr, "rls", Scenario(excitation=0.1, seed=seed), sched, 60.0,
                            qpi=QPIConfig(mu=0.99))
    hist = ours.P_history[0]
    P_rls = hist[-1][1] if hist else np.full((pr.n, pr.n), np.nan)
    # samples needed: first candidate whose P is within 1e-2 of P*.
    need = next((k + 1 for k, P in hist if rel_err(P, ref_d.P) <= 1e-2), None)
    res = {
        "problem": name,
        "riccati": {"diag": _diag(ref_c.P), "residual": ref_c.residual,
                    "discrete_diag": _diag(ref_d.P), "discrete_residual": ref_d.residual,
                    "Ts": pr.Ts},
        "qr_solver": {"diag": _diag(qr.P), "rel_err": rel_err(qr.P, ref_c.P),
                      "iterations": qr.iterations, "data_s": 5.0, "rows": data[0].rows,
                      "unknowns": data[0].unknowns, "rank": qr.rank},
        "rls_paper": {"diag": _diag(lit_P), "rel_err": lit_err, "samples": lit.learner_samples[0],
                      "outcome": outcome, "mu": 0.9142,
                      "rejected_would_be": lit.rejected[0]},
        "rls": {"diag": _diag(P_rls), "rel_err": rel_err(P_rls, ref_d.P),
                "rel_err_continuous": rel_err(P_rls, ref_c.P),
                "samples": need if need is not None else ours.learner_samples[0],
                "samples_total": ours.learner_samples[0],
                "policy_updates": ours.accepted[0], "mu": 0.99,
                "note": "rel_err against the discrete Riccati solution of the sampled problem"},
        "paper": PAPER[key],
    }
    exp = Experiment(res, {key: qr.history}, {key: hist}, {key: lit.P_history[0]},
                     {key: ref_c.P, key + "_d": ref_d.P}, {})
    return res, exp


def run_formation(seed: int = 1, duration_s: float = 40.0) -> tuple[dict[str, Any],
                                                                      dict[str, DigitalRun]]:
    """Table 5 on the 3-agent altitude scenario (the ``altitude`` configuration)."""
    pr = problem("altitude")
    prof = altitude_profile()
    sched = paper_schedule()
    sc = Scenario(excitation=0.05, seed=seed)
    K0 = initial_gain(pr, discrete=True)
    Dbar = np.vstack([np.zeros((pr.A.shape[0], 1)), pr.G2])
    data = collect_qr_data(pr, K0, sc, sched, T_s=5.0, interval_s=0.1, leader_profile=prof,
                           observer_gain=5.0, Dbar_known=True)
    batch = [qr_solver(dd, K0, pr.Q, pr.R, 10, Dbar=Dbar) for dd in data]
    runs = {
        "qr_solver": simulate_digital(pr, "qr-solver", sc, sched, duration_s, prof,
                                      observer_gain=5.0, qr_gains=[b.K for b in batch],
                                      qr_P=[b.P for b in batch]),
        "rls": simulate_digital(pr, "rls", sc, sched, duration_s, prof, observer_gain=5.0),
        "consensus": simulate_digital(pr, "consensus", sc, sched, duration_s, prof,
                                      observer_gain=5.0),
    }
    out: dict[str, Any] = {}
    for k, r in runs.items():
        tf = time_to_formation(r.t, r.formation_err, FORMATION_THRESHOLD_M)
        after = r.t >= (tf if math.isfinite(tf) else r.t[-1] - 10.0)
        out[k] = {"time_s": tf, "error_cm": float(np.mean(np.abs(r.formation_err[after])) * 100),
                  "gain_updates": r.accepted}
    out["threshold_cm"] = FORMATION_THRESHOLD_M * 100
    out["paper"] = PAPER["formation"]
    return out, runs


def reproduce(seed: int = 1) -> tuple[dict[str, Any], Experiment]:
    """All tables; returns the JSON summary and the raw histories for plots."""
    drone, e1 = run_plant("paper", "drone", seed)
    robot, e2 = run_plant("robot", "robot", seed)
    formation, runs = run_formation(seed)
    flops = {
        "qr_solver": qr_solver_flops(drone["qr_solver"]["rows"], drone["qr_solver"]["unknowns"]),
        "rls": count_step_flops(10),
        "rls_qpi": count_step_flops(15),
        "robot": {"qr_solver": qr_solver_flops(robot["qr_solver"]["rows"],
                                               robot["qr_solver"]["unknowns"]),
                  "rls": count_step_flops(10)},
        "paper": PAPER["flops"],
        "note": ("rls: one QR-RLS array update + back-substitution for 10 unknowns (the paper's "
                 "HDP critic), counted by running the code on a counting number type; rls_qpi: "
                 "the same for our Q-function critic (15 unknowns); qr_solver: one Householder "
                 "QR iteration on the rows x unknowns of Phi (Golub & Van Loan counts)"),
    }
    summary = {"drone": drone, "robot": robot, "flops": flops, "formation": formation}
    exp = Experiment(summary, {**e1.qr_history, **e2.qr_history},
                     {**e1.rls_history, **e2.rls_history},
                     {**e1.rls_paper_history, **e2.rls_paper_history},
                     {**e1.p_star, **e2.p_star}, runs)
    return summary, exp
