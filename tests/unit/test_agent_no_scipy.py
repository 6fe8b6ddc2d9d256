"""The agent's run-time path is numpy-only (scipy costs ~27 MB resident per agent process):
its kernels agree with scipy's, and building and stepping a follower never imports scipy."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_service.control.linalg import expm, solve_triangular
from swarm_service.control.models import altitude, altitude_lagged
from swarm_service.control.riccati import dare, dare_doubling, dare_residual


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6), st.floats(1e-3, 30.0), st.integers(0, 2**31 - 1))
def test_expm_matches_scipy(n, scale, seed):
    A = np.random.default_rng(seed).normal(size=(n, n))
    A *= scale / max(np.linalg.norm(A, 1), 1e-12)
    E, R = expm(A), sla.expm(A)
    assert np.linalg.norm(E - R) <= 1e-11 * max(1.0, np.linalg.norm(R))


@pytest.mark.parametrize("lower", [True, False])
def test_solve_triangular_matches_scipy(lower):
    rng = np.random.default_rng(3)
    T = rng.normal(size=(12, 12)) + 6 * np.eye(12)
    T = np.tril(T) if lower else np.triu(T)
    for b in (rng.normal(size=12), rng.normal(size=(12, 5))):
        np.testing.assert_allclose(solve_triangular(T, b, lower=lower),
                                   sla.solve_triangular(T, b, lower=lower), rtol=1e-10)


@pytest.mark.parametrize("pr", [altitude(Ts=0.05), altitude_lagged(0.05, Ts=0.05),
                                altitude(Ts=0.02)])
def test_doubling_dare_agrees_with_the_schur_reference(pr):
    Ad, Bd = pr.discrete
    ref = dare(Ad, Bd, pr.Qd, pr.Rd)
    got = dare(Ad, Bd, pr.Qd, pr.Rd, method="doubling")
    assert np.linalg.norm(got.P - ref.P) <= 1e-9 * np.linalg.norm(ref.P)
    assert dare_residual(Ad, Bd, pr.Qd, pr.Rd, got.P) < 1e-10
    assert np.max(np.abs(got.closed_loop_eigs)) < 1.0


def test_doubling_dare_refuses_an_unstabilisable_plant():
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode is not reachable
    with pytest.raises(ArithmeticError):
        dare_doubling(A, B, np.eye(2), np.eye(1))


def test_building_and_stepping_a_follower_loads_no_scipy(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        import numpy as np
        from swarm_service import config
        from swarm_service.agent.runner import Agent, AgentOptions
        from swarm_service.agent.controller import VerticalState
        from swarm_service.bus import AgentBus
        from swarm_service.mavlink.link import VehicleLink
        from swarm_service.ops.demo import demo_config
        cfg_path = Path({str(tmp_path)!r}) / "swarm.toml"
        cfg_path.write_text(demo_config(3, 21000, [31001, 31002, 31003],
                                        Path({str(tmp_path)!r}) / "state", "rls", 0.05))
        cfg = config.load(cfg_path)
        a = Agent(cfg, AgentOptions("f1", log_path=Path({str(tmp_path)!r}) / "f1.jsonl"))
        tick = a.prepare_flight(VerticalState(2.0, 0.0))
        lr = a.worker.learner
        rng = np.random.default_rng(1)
        pr = tick.model.pr
        Ad, Bd = pr.discrete
        xi, proposals = rng.normal(size=pr.n), 0
        v = np.zeros(lr.n_exo)  # the formation point's climb rate (exogenous input)
        for k in range(600):
            u = -lr.K @ xi + 0.3 * rng.normal(size=1)
            xi_next = Ad @ xi + Bd @ u + 1e-3 * rng.normal(size=pr.n)
            v = v + 0.01 * rng.normal(size=lr.n_exo)
            c = lr.observe(np.concatenate([xi, v]), u, np.concatenate([xi_next, v]))
            if c is not None:
                proposals += 1
                lr.accept(c)
            xi = xi_next if np.linalg.norm(xi_next) < 10 else rng.normal(size=pr.n)
        assert proposals > 0, "the learner never proposed a gain"
        out = tick.follower.step(VerticalState(2.1, 0.1), 0.05, 1.0, [(1.0, np.zeros(2))], True)
        assert np.isfinite(out.a_up_mps2)
        loaded = sorted(m for m in sys.modules if m == "scipy" or m.startswith("scipy."))
        print("SCIPY", len(loaded), loaded[:3])
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "SCIPY 0 []" in r.stdout, r.stdout
