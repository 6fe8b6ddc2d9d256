import subprocess
import sys

import numpy as np
import pytest

from swarm_service.control.linalg import P_of_theta, quad_basis, theta_of_P
from swarm_service.control.models import DroneParams, altitude, paper_drone, problem, robot, zoh
from swarm_service.control.riccati import care, care_residual, dare, dare_residual
from swarm_service.errors import DimensionError


def test_drone_input_gain_follows_the_paper_constants():
    p = DroneParams()
    assert p.omega_rad_s == pytest.approx(22000 * 2 * np.pi / 60)
    assert p.b == pytest.approx(4 * 3.1e-8 * p.omega_rad_s**2 / 0.08)


def test_paper_riccati_diagonal_matches_table_1_to_printed_digits():
    pr = paper_drone()
    A, B = pr.continuous
    sol = care(A, B, pr.Q, pr.R)
    assert [round(v, 2) for v in np.diag(sol.P)] == [227.77, 7.41, 36.88, 37.49]
    assert sol.residual < 1e-9
    # the slow closed-loop mode documented in models.py (~37 s time constant)
    assert 1 / -max(sol.closed_loop_eigs.real) == pytest.approx(37, rel=0.05)


@pytest.mark.parametrize("name", ["paper", "altitude", "robot"])
def test_riccati_solutions_have_tiny_residuals_and_stable_loops(name):
    pr = problem(name)
    A, B = pr.continuous
    c = care(A, B, pr.Q, pr.R)
    assert care_residual(A, B, pr.Q, pr.R, c.P) < 1e-9
    assert np.all(c.closed_loop_eigs.real < 0)
    Ad, Bd = pr.discrete
    d = dare(Ad, Bd, pr.Qd, pr.Rd)
    assert dare_residual(Ad, Bd, pr.Qd, pr.Rd, d.P) < 1e-9
    assert np.max(np.abs(d.closed_loop_eigs)) < 1


def test_altitude_config_settles_within_a_few_seconds():
    pr = altitude()
    A, B = pr.continuous
    eig = care(A, B, pr.Q, pr.R).closed_loop_eigs
    assert 1 / -max(eig.real) < 1.0  # slowest time constant < 1 s


def test_zoh_matches_the_double_integrator_closed_form():
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    B = np.array([[2.0], [0.0]])
    Ad, Bd = zoh(A, B, 0.1)
    np.testing.assert_allclose(Ad, [[1, 0], [0.1, 1]], atol=1e-14)
    np.testing.assert_allclose(Bd, [[0.2], [0.01]], atol=1e-14)


def test_regulated_successor_obeys_the_regulator_dynamics_exactly():
    pr = altitude()
    rng = np.random.default_rng(0)
    Ad, Bd = pr.discrete
    for _ in range(20):
        xi = rng.normal(size=4)
        u = rng.normal(size=1)
        drive = rng.normal(size=1)
        x_next = Ad[:2, :2] @ xi[:2] + Bd[:2] @ u
        e_hat = pr.C @ xi[:2] + drive
        z_next = pr.internal_model_step(xi[2:], e_hat)
        reg = pr.regulated_successor(np.concatenate([x_next, z_next]), drive)
        np.testing.assert_allclose(reg, Ad @ xi + Bd @ u, atol=1e-12)


def test_quadratic_basis_round_trips_through_theta():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(4, 4))
    P = M + M.T
    x = rng.normal(size=4)
    assert theta_of_P(P) @ quad_basis(x) == pytest.approx(x @ P @ x)
    np.testing.assert_allclose(P_of_theta(theta_of_P(P), 4), P, atol=1e-14)


def test_bad_shapes_name_the_matrix():
    from swarm_service.control.riccati import care as c

    with pytest.raises(DimensionError, match="Q: expected shape 2x2"):
        c(np.eye(2), np.ones((2, 1)), np.eye(3), np.eye(1))


def test_unknown_problem_lists_the_known_ones():
    with pytest.raises(KeyError, match="altitude"):
        problem("nope")


def test_robot_is_the_printed_axis_model():
    pr = robot()
    np.testing.assert_array_equal(pr.A, [[0, 1], [1, 0]])


def test_importing_control_loads_neither_pymavlink_nor_zenoh():
    code = (
        "import sys, swarm_service.control.reproduce, swarm_service.control.hdp, "
        "swarm_service.control.qr_solver, swarm_service.control.observer; "
        "bad=[m for m in sys.modules if m.split('.')[0] in ('pymavlink','zenoh')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
