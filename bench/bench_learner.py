"""Learner cost: wall time and flops of one QR-solver iteration and one QR-RLS sample step,
beside a plain-numpy covariance-RLS / normal-equations baseline run in the same process.

Usage: python bench/bench_learner.py [--json] [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np

from swarm_service.control.experiments import Scenario, collect_qr_data, initial_gain
from swarm_service.control.models import problem
from swarm_service.control.observer import paper_schedule
from swarm_service.control.qr_rls import QRRLS, count_step_flops
from swarm_service.control.qr_solver import build_phi, householder_lstsq, qr_solver_flops


def _times(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e6)
    return out


def _stats(us: list[float]) -> dict[str, float]:
    s = sorted(us)
    return {"median_us": statistics.median(s), "p99_us": s[int(0.99 * (len(s) - 1))]}


def bench(repeat: int) -> dict[str, object]:
    rng = np.random.default_rng(0)
    n = 10
    xs = [rng.normal(size=n).tolist() for _ in range(repeat)]
    ds = rng.normal(size=repeat).tolist()
    est = QRRLS(n, 0.99, 1e-3)
    it = iter(range(repeat))

    def rls_step() -> None:
        i = next(it)
        est.update(xs[i], ds[i])
        est.theta()

    rls = _stats(_times(rls_step, repeat))
    # baseline: textbook covariance RLS in numpy (P matrix, gain vector), same data
    Pm = np.eye(n) * 1e3
    th = np.zeros(n)
    xa = [np.array(x) for x in xs]
    it2 = iter(range(repeat))

    def cov_rls() -> None:
        nonlocal Pm, th
        i = next(it2)
        x = xa[i]
        Px = Pm @ x
        k = Px / (0.99 + x @ Px)
        th = th + k * (ds[i] - x @ th)
        Pm = (Pm - np.outer(k, Px)) / 0.99

    base = _stats(_times(cov_rls, repeat))
    pr = problem("paper")
    K0 = initial_gain(pr, discrete=False)
    data = collect_qr_data(pr, K0, Scenario(excitation=0.1), paper_schedule())[0]

    def qr_iter() -> None:
        Phi, y = build_phi(data, K0, pr.Q, pr.R)
        householder_lstsq(Phi, y)

    def ne_iter() -> None:
        Phi, y = build_phi(data, K0, pr.Q, pr.R)
        np.linalg.solve(Phi.T @ Phi, Phi.T @ y)

    agent = _agent_learner(repeat)
    qr = _stats(_times(qr_iter, max(50, repeat // 20)))
    ne = _stats(_times(ne_iter, max(50, repeat // 20)))
    return {
        "machine": f"{platform.machine()} {platform.processor() or ''} "
                   f"python {platform.python_version()} numpy {np.__version__}".strip(),
        "rls_step_us_median": rls["median_us"], "rls_step_us_p99": rls["p99_us"],
        "rls_flops": count_step_flops(n), "rls_flops_paper": 792,
        "baseline_cov_rls_us_median": base["median_us"],
        "baseline_ratio": rls["median_us"] / base["median_us"],
        "qr_solver_iter_us_median": qr["median_us"], "qr_solver_iter_us_p99": qr["p99_us"],
        "qr_solver_flops": qr_solver_flops(data.rows, data.unknowns),
        "qr_solver_flops_paper": 1082,
        "baseline_normal_equations_us_median": ne["median_us"],
        "qr_solver_baseline_ratio": qr["median_us"] / ne["median_us"],
        "qr_solver_shape": [data.rows, data.unknowns],
        **agent,
    }


def _agent_learner(repeat: int) -> dict[str, object]:
    """The agent's default learner (``rls``: LSTD-Q policy iteration on the QR-RLS array) on
    the agent's own problem (actuator-lag state, 20 Hz): wall time of one ``observe`` (what the
    learner thread does per control tick), including the policy improvements it proposes."""
    import tempfile
    from pathlib import Path

    from swarm_service import config
    from swarm_service.agent.runner import build_problem, initial_gain, make_learner
    from swarm_service.ops.demo import demo_config

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "swarm.toml"
        p.write_text(demo_config(2, 20000, [31001, 31002], Path(d), "rls", 0.05))
        cfg = config.load(p)
    pr = build_problem(cfg)
    lr = make_learner(cfg, pr, initial_gain(pr))
    assert lr is not None
    Ad, Bd = pr.discrete
    rng = np.random.default_rng(2)
    xi = rng.normal(size=pr.n) * 0.1
    n_exo = int(getattr(lr, "n_exo", 0))  # the formation point's climb rate, as the agent
    v = np.zeros(n_exo)                   # gives it (held over each step)
    steps = []
    for _ in range(max(repeat // 5, 200)):
        u = -lr.K @ xi + 0.2 * rng.normal(size=1)
        xn = Ad @ xi + Bd @ u + 1e-3 * rng.normal(size=pr.n)
        v = v + 0.01 * rng.normal(size=n_exo)
        steps.append((np.concatenate([xi, v]), u, np.concatenate([xn, v])))
        xi = xn if np.linalg.norm(xn) < 5 else rng.normal(size=pr.n) * 0.1
    proposals = 0
    us = []
    for a, b, c in steps:
        t0 = time.perf_counter()
        cand = lr.observe(a, b, c)
        us.append((time.perf_counter() - t0) * 1e6)
        if cand is not None:
            proposals += 1
            lr.accept(cand)
    st = _stats(us)
    return {"agent_learner_observe_us_median": st["median_us"],
            "agent_learner_observe_us_p99": st["p99_us"],
            "agent_learner_observe_us_mean": statistics.fmean(us),
            "agent_learner_proposals": proposals, "agent_learner_samples": len(us),
            "agent_learner_unknowns": int(getattr(getattr(lr, "rls", None), "n", 0) or 0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=5000)
    a = ap.parse_args()
    r = bench(a.repeat)
    if a.json:
        print(json.dumps(r))
        return
    print(f"machine: {r['machine']}")
    print(f"QR-RLS sample step (10 unknowns, update + back-substitution): "
          f"median {r['rls_step_us_median']:.1f} us, p99 {r['rls_step_us_p99']:.1f} us, "
          f"{r['rls_flops']} flops (paper 792)")
    print(f"  numpy covariance-RLS baseline: median {r['baseline_cov_rls_us_median']:.1f} us "
          f"-> ratio ours/baseline {r['baseline_ratio']:.2f}")
    print(f"QR-solver iteration (Phi {r['qr_solver_shape'][0]}x{r['qr_solver_shape'][1]}): "
          f"median {r['qr_solver_iter_us_median']:.1f} us, p99 {r['qr_solver_iter_us_p99']:.1f} us,"
          f" {r['qr_solver_flops']} flops (paper 1082)")
    print(f"  normal-equations baseline: median {r['baseline_normal_equations_us_median']:.1f} us "
          f"-> ratio {r['qr_solver_baseline_ratio']:.2f}")
    print(f"agent learner (rls = LSTD-Q on QR-RLS, {r['agent_learner_unknowns']} unknowns) per "
          f"sample: median {r['agent_learner_observe_us_median']:.0f} us, p99 "
          f"{r['agent_learner_observe_us_p99']:.0f} us, mean "
          f"{r['agent_learner_observe_us_mean']:.0f}"
          f" us ({r['agent_learner_proposals']} policy updates in {r['agent_learner_samples']})")


if __name__ == "__main__":
    main()
