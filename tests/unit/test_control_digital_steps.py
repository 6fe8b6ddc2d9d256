"""The steps :func:`simulate_digital` is made of, each against what it must equal."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_service.control.experiments import (
    Scenario,
    batch_gains,
    follower_inputs,
    follower_step,
    initial_gain,
    initial_states,
    leader_input,
    observer_update,
)
from swarm_service.control.guard import GuardLimits
from swarm_service.control.models import altitude, problem, zoh
from swarm_service.control.observer import ObserverStep
from swarm_service.control.reproduce import altitude_profile


@pytest.mark.parametrize("name", ["paper", "robot", "altitude"])
def test_the_learners_sample_obeys_the_augmented_regulator_dynamics(name: str) -> None:
    """ξ̃+ = Ā_d ξ + B̄_d u to rounding, whatever ζ and the offset: the sample the learners
    identify (ξ, u, ξ̃+) carries no exosystem term."""
    pr = problem(name)
    rng = np.random.default_rng(3)
    Apd, Bpd = zoh(pr.A, pr.B, pr.Ts)
    Ad, Bd = pr.discrete
    x, z = rng.normal(size=pr.A.shape[0]), rng.normal(size=pr.q)
    u, zeta = rng.normal(size=pr.m), rng.normal(size=pr.q)
    x_next, _, xi_reg = follower_step(pr, Apd, Bpd, x, z, u, zeta, 0.7, None)
    np.testing.assert_allclose(x_next, Apd @ x + Bpd @ u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xi_reg, Ad @ np.concatenate([x, z]) + Bd @ u, atol=1e-9)


def test_a_follower_gust_enters_with_the_input_scaled_by_b() -> None:
    pr = altitude()
    Apd, Bpd = zoh(pr.A, pr.B, pr.Ts)
    x, z, u, zeta = np.array([0.1, 2.0]), np.zeros(pr.q), np.array([0.0]), np.zeros(pr.q)
    calm, _, _ = follower_step(pr, Apd, Bpd, x, z, u, zeta, 0.0, None)
    gusty, _, _ = follower_step(pr, Apd, Bpd, x, z, u, zeta, 0.0, 2.0 * pr.b)
    np.testing.assert_allclose(gusty - calm, Bpd[:, 0] * 2.0, rtol=1e-12)


def test_a_profiled_leader_tracks_its_profile_with_feed_forward() -> None:
    prof = altitude_profile()
    Kl = np.array([[4.0, 3.0]])
    h, hd, hdd = prof(3.0)
    v = np.array([h + 0.1, hd])
    w, v_star = leader_input(3.0, v, np.zeros(2), Kl, lambda t: 0.0, prof)
    np.testing.assert_array_equal(v_star, [h, hd])
    assert w == pytest.approx([hdd - 0.4])


def test_followers_start_at_their_formation_points_on_a_profile() -> None:
    pr, prof = altitude(), altitude_profile()
    sc = Scenario()
    v, xs, zs, zetas = initial_states(pr, sc, prof)
    for x, x0, d in zip(xs, sc.x0, sc.offsets_m, strict=True):
        assert x[1] == pytest.approx(x0[1] + v[0] + d)
    assert all(not z.any() for z in zs) and len(zetas) == len(xs)


def test_an_observer_without_neighbours_only_predicts() -> None:
    pr = altitude()
    obs = ObserverStep(pr.E)
    zetas = [np.array([1.0, 0.5]), np.array([2.0, 0.0])]
    adj = np.zeros((3, 3))
    out = observer_update(obs, zetas, np.zeros(2), adj, 1.0, pr.Ts)
    Ed, _ = zoh(pr.E, np.eye(2), pr.Ts)
    for z0, z1 in zip(zetas, out, strict=True):
        np.testing.assert_allclose(z1, Ed @ z0, atol=1e-12)


def test_a_fixed_gain_flies_without_exploration() -> None:
    pr = altitude()
    K = initial_gain(pr, discrete=True)
    xs, zs = [np.array([0.1, 1.0])], [np.array([0.2, 0.0])]
    us = follower_inputs(pr, "fixed", 1.0, np.zeros((2, 2)), np.zeros(2), xs, zs, [K],
                         np.array([1.0]), [lambda t: 5.0], (4.0, 3.0))
    np.testing.assert_array_equal(us[0], -K @ np.concatenate([xs[0], zs[0]]))


def test_a_rejected_batch_gain_keeps_the_gain_flown() -> None:
    pr = altitude()
    Ad, Bd = pr.discrete
    K = initial_gain(pr, discrete=True)
    bad = np.full_like(K, np.nan)
    Ks, reasons = batch_gains([bad, K * 1.01], None, [K, K], Ad, Bd, GuardLimits(), pr.n)
    assert reasons[0] is not None and reasons[1] is None
    assert Ks[0] is K and Ks[1] is not K
    np.testing.assert_array_equal(Ks[1], K * 1.01)
    unguarded, none = batch_gains([bad], None, [K], Ad, Bd, None, pr.n)
    assert none == [None] and np.isnan(unguarded[0]).all()
