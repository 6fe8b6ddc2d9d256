import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from swarm_service.control.experiments import Scenario, simulate_digital
from swarm_service.control.guard import GuardLimits, check_candidate
from swarm_service.control.hdp import QPIConfig, QPILearner
from swarm_service.control.linalg import is_pd, quad_basis, rel_err
from swarm_service.control.models import altitude, problem, zoh
from swarm_service.control.observer import paper_schedule
from swarm_service.control.qr_solver import IntegralData, qr_solver
from swarm_service.control.riccati import care, dare
from swarm_service.errors import NotExcitingError, NotStabilisingError


def random_plant(rng, n, m):
    """A random controllable plant (checked) with a stabilising initial LQR gain."""
    while True:
        A = rng.normal(size=(n, n))
        B = rng.normal(size=(n, m))
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
        if np.linalg.matrix_rank(ctrb, tol=1e-3) == n:
            return A, B


def integral_data(A, B, K0, T=4.0, interval=0.1, dt=2e-3, amp=1.0, seed=0):
    """Continuous data for eq. (11) with exact (RK4) integrals, no exogenous input."""
    rng = np.random.default_rng(seed)
    n, m = B.shape
    w = rng.uniform(0.5, 20, (m, 10))
    ph = rng.uniform(0, 6.3, (m, 10))

    def u_of(t, x):
        return -K0 @ x + amp * np.sin(w * t + ph).sum(axis=1) / 10

    def f(t, s):
        x = s[:n]
        u = u_of(t, x)
        return np.concatenate([A @ x + B @ u, np.kron(x, x), np.kron(x, u)])

    s = np.concatenate([rng.normal(size=n), np.zeros(n * n + n * m)])
    t = 0.0
    rows = []
    for _ in range(int(T / interval)):
        x0 = s[:n].copy()
        s[n:] = 0
        for _ in range(int(interval / dt)):
            k1 = f(t, s)
            k2 = f(t + dt / 2, s + dt / 2 * k1)
            k3 = f(t + dt / 2, s + dt / 2 * k2)
            k4 = f(t + dt, s + dt * k3)
            s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += dt
        rows.append((quad_basis(s[:n]) - quad_basis(x0), s[n : n + n * n].copy(),
                     s[n + n * n :].copy()))
    d, gxx, gxu = (np.array(c) for c in zip(*rows, strict=True))
    return IntegralData(d, gxx, gxu, np.zeros((len(rows), 0)), n, m, 0)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 3), m=st.integers(1, 2), seed=st.integers(0, 10_000))
def test_qr_solver_recovers_the_riccati_solution_on_random_plants(n, m, seed):
    rng = np.random.default_rng(seed)
    A, B = random_plant(rng, n, m)
    Q = np.eye(n)
    R = np.eye(m)
    K0 = care(A, B, 10 * Q, R).K  # stabilising, not optimal
    ref = care(A, B, Q, R)
    res = qr_solver(integral_data(A, B, K0, seed=seed), K0, Q, R, 12, A_nominal=A, B_nominal=B)
    assert rel_err(res.P, ref.P) < 1e-4
    assert is_pd(res.P)


def test_qr_solver_refuses_data_without_excitation():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    K0 = care(A, B, np.eye(2), np.eye(1)).K
    data = integral_data(A, B, K0, amp=0.0)
    with pytest.raises(NotExcitingError, match="not exciting"):
        qr_solver(data, K0, np.eye(2), np.eye(1))


def test_qr_solver_refuses_a_destabilising_initial_gain():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(NotStabilisingError, match="not stabilising"):
        qr_solver(integral_data(A, B, np.zeros((1, 2))), np.array([[-1.0, 0.0]]), np.eye(2),
                  np.eye(1), A_nominal=A, B_nominal=B)


def run_qpi(Ad, Bd, Qd, Rd, K0, steps, seed, noise=0.05, cfg=None):
    rng = np.random.default_rng(seed)
    n = Ad.shape[0]
    L = QPILearner(Qd, Rd, K0, cfg)
    K = K0.copy()
    x = rng.normal(size=n)
    accepted_P = []
    for _ in range(steps):
        u = -K @ x + noise * rng.normal(size=Bd.shape[1])
        xn = Ad @ x + Bd @ u
        c = L.observe(x, u, xn)
        if c is not None:
            if check_candidate(c.K, c.P, K, Ad, Bd, GuardLimits()) is None:
                L.accept(c)
                K = c.K
                accepted_P.append(c.P)
            else:
                L.reject(c)
        x = xn
        if np.linalg.norm(x) > 1e3:
            x = rng.normal(size=n)
    return K, L, accepted_P


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 4), seed=st.integers(0, 10_000))
@example(n=4, seed=696)
def test_q_learner_converges_to_the_dare_gain_on_random_plants(n, seed):
    rng = np.random.default_rng(seed)
    A, B = random_plant(rng, n, 1)
    Ad, Bd = zoh(A, B, 0.05)
    Qd, Rd = 0.05 * np.eye(n), 0.05 * np.eye(1)
    K0 = dare(Ad, Bd, 10 * Qd, Rd).K
    ref = dare(Ad, Bd, Qd, Rd)
    # nearly uncontrollable draws (an optimal pole at |z| > 0.995) are not a fair test of any
    # learner in 800 samples; they are filtered, not failed
    assume(np.max(np.abs(ref.closed_loop_eigs)) < 0.995 and np.linalg.norm(ref.K) < 100)
    # 1600 samples: on slow draws (n=4, seed=696: K0's closed-loop pole at 0.955) the critic of
    # K0 is not positive definite for the first ~1000 samples, as its slowest mode is barely
    # excited by the exploration; 800 failed there (found by a random CI draw)
    K, _L, _ = run_qpi(Ad, Bd, Qd, Rd, K0, 1600, seed)
    assert rel_err(K, ref.K) < 1e-3


def test_accepted_value_matrices_stay_symmetric_positive_definite_over_10k_updates():
    pr = altitude()
    Ad, Bd = pr.discrete
    K0 = dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10).K
    # measurement-like noise on the successor makes candidates imperfect; the guard and the
    # learner must still only ever hand out SPD value matrices
    rng = np.random.default_rng(5)
    L = QPILearner(pr.Qd, pr.Rd, K0, QPIConfig(min_change=0.0))
    K = K0
    x = np.array([0.0, 0.5, 0.0, 0.0])
    accepted = 0
    for _ in range(10_000):
        u = -K @ x + 0.05 * rng.normal(size=1)
        xn = Ad @ x + Bd @ u + 1e-3 * rng.normal(size=4)
        c = L.observe(x, u, xn)
        if c is not None:
            if check_candidate(c.K, c.P, K, Ad, Bd, GuardLimits()) is None:
                assert np.allclose(c.P, c.P.T)
                assert is_pd(c.P)
                L.accept(c)
                K = c.K
                accepted += 1
            else:
                L.reject(c)
        x = xn
    assert accepted >= 2  # not vacuous: the invariant was checked on real updates
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1


def test_guard_rejects_each_kind_of_bad_candidate():
    pr = altitude()
    Ad, Bd = pr.discrete
    good = dare(Ad, Bd, pr.Qd, pr.Rd)
    lim = GuardLimits()
    assert check_candidate(good.K, good.P, good.K, Ad, Bd, lim) is None
    assert check_candidate(good.K * np.nan, good.P, good.K, Ad, Bd, lim) == "non_finite"
    assert check_candidate(good.K, -good.P, good.K, Ad, Bd, lim) == "not_pd"
    assert check_candidate(-good.K, good.P, good.K, Ad, Bd, lim) == "destabilising"
    assert check_candidate(good.K * 0.0, good.P, good.K * 1e-3, Ad, Bd, lim) in (
        "destabilising", "trust_region")


def test_learner_state_round_trips_for_the_gain_store():
    pr = altitude()
    Ad, Bd = pr.discrete
    K0 = dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10).K
    _K, L, _ = run_qpi(Ad, Bd, pr.Qd, pr.Rd, K0, 300, 1)
    L2 = QPILearner(pr.Qd, pr.Rd, K0)
    L2.restore(L.state())
    np.testing.assert_array_equal(L2.K, L.K)


@pytest.mark.slow
def test_online_rls_on_the_paper_drone_reaches_one_percent():
    pr = problem("paper")
    Ad, Bd = pr.discrete
    ref = dare(Ad, Bd, pr.Qd, pr.Rd)
    run = simulate_digital(pr, "rls", Scenario(excitation=0.1), paper_schedule(), 30.0)
    assert run.accepted[0] >= 3
    assert rel_err(run.P_history[0][-1][1], ref.P) <= 1e-2


def test_lstd_learner_is_exact_on_noise_free_data_and_converges():
    from swarm_service.control.hdp import LstdQLearner

    pr = altitude()
    Ad, Bd = pr.discrete
    K0 = dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10).K
    ref = dare(Ad, Bd, pr.Qd, pr.Rd)
    rng = np.random.default_rng(4)
    L = LstdQLearner(pr.Qd, pr.Rd, K0, QPIConfig(mu=0.998, warmup=40,
                                                  min_samples_per_policy=20, window=400))
    K = K0
    x = np.array([0.0, 0.5, 0.0, 0.0])
    first = None
    for _ in range(600):
        u = -K @ x + 0.05 * rng.normal(size=1)
        xn = Ad @ x + Bd @ u
        c = L.observe(x, u, xn)
        if c is not None and check_candidate(c.K, c.P, K, Ad, Bd, GuardLimits()) is None:
            if first is None:
                # the first candidate is exactly one policy-iteration step from K0
                from swarm_service.control.hdp import lyapunov_value

                PK = lyapunov_value(Ad, Bd, pr.Qd, pr.Rd, K0)
                K1 = np.linalg.solve(pr.Rd + Bd.T @ PK @ Bd, Bd.T @ PK @ Ad)
                np.testing.assert_allclose(c.K, K1, rtol=1e-6)
                np.testing.assert_allclose(c.P, PK, rtol=1e-6)
                first = c
            L.accept(c)
            K = c.K
        x = xn
    assert rel_err(K, ref.K) < 1e-6


def test_lstd_learner_is_consistent_under_process_noise_where_the_residual_form_is_not():
    """With noise on the successor only (process noise), LSTD recovers the Q-function of the
    policy; the Bellman-residual least squares of QPILearner is biased."""
    from swarm_service.control.hdp import LstdQLearner, lyapunov_value

    pr = altitude()
    Ad, Bd = pr.discrete
    K0 = dare(Ad, Bd, pr.Qd * 0.1, pr.Rd * 10).K
    PK = lyapunov_value(Ad, Bd, pr.Qd, pr.Rd, K0)
    cfg = QPIConfig(mu=1.0, warmup=10**9, window=10)
    lstd = LstdQLearner(pr.Qd, pr.Rd, K0, cfg)
    resid = QPILearner(pr.Qd, pr.Rd, K0, cfg)
    rng = np.random.default_rng(0)
    x = np.zeros(4)
    for _ in range(20000):
        u = -K0 @ x + 0.3 * rng.normal(size=1)
        w = np.zeros(4)
        w[:2] = 0.01 * rng.normal(size=2)  # process noise on the plant (z is computed)
        xn = Ad @ x + Bd @ u + w
        lstd.observe(x, u, xn)
        resid.observe(x, u, xn)
        x = xn
    e_lstd = rel_err(lstd.value_matrix(), PK)
    e_resid = rel_err(resid.value_matrix(), PK)
    assert e_lstd < 0.1
    assert e_resid > 3 * e_lstd


@pytest.mark.slow
def test_linear_features_keep_the_lstd_critic_unbiased_under_a_constant_disturbance():
    """A constant disturbance moves the closed loop's equilibrium off zero; the relative
    value then has linear terms.  With them in the basis the LSTD-Q learner still finds the
    Riccati gain; without them it is biased (measured 1 % against 48 %)."""
    from swarm_service.agent.runner import initial_gain
    from swarm_service.control.hdp import LstdQLearner, QPIConfig
    from swarm_service.control.models import altitude_lagged

    pr = altitude_lagged(0.05, q_accel=0.5)
    Ad, Bd = pr.discrete
    K_star = dare(Ad, Bd, pr.Qd, pr.Rd).K
    errs = {}
    for lin in (False, True):
        rng = np.random.default_rng(1)
        lr = LstdQLearner(pr.Qd, pr.Rd, initial_gain(pr), QPIConfig(
            mu=0.998, warmup=100, min_samples_per_policy=40, window=1000,
            linear_features=lin))
        x = np.zeros(pr.n)
        d = np.zeros(pr.n)
        d[1] = 0.05
        for k in range(3000):
            u = -lr.K @ x + 0.2 * np.sin(0.3 * k) * np.sin(0.011 * k * k % 7) \
                + 0.05 * rng.normal(size=1)
            xn = Ad @ x + Bd @ u + d + 1e-4 * rng.normal(size=pr.n)
            c = lr.observe(x, u, xn)
            if c is not None and np.all(np.linalg.eigvalsh(c.P) > 0) and \
                    np.max(np.abs(np.linalg.eigvals(Ad - Bd @ c.K))) < 1:
                lr.accept(c)
            x = xn
        errs[lin] = float(np.linalg.norm(lr.K - K_star) / np.linalg.norm(K_star))
    assert errs[True] < 0.05
    assert errs[False] > 0.2
