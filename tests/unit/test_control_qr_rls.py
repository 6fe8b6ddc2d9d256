import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_service.control.qr_rls import QRRLS, count_step_flops


def ewls(X, d, mu, delta, theta0):
    """Exact exponentially weighted LS with the prior, solved directly (reference)."""
    N, n = X.shape
    w = mu ** np.arange(N - 1, -1, -1)
    A = np.vstack([X * np.sqrt(w)[:, None], np.sqrt(mu**N * delta) * np.eye(n)])
    b = np.concatenate([d * np.sqrt(w), np.sqrt(mu**N * delta) * theta0])
    return np.linalg.lstsq(A, b, rcond=None)[0]


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 8),
    N=st.integers(1, 60),
    mu=st.floats(0.8, 1.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_qr_rls_equals_exact_exponentially_weighted_least_squares(n, N, mu, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(N, n))
    d = rng.normal(size=N)
    theta0 = rng.normal(size=n)
    est = QRRLS(n, mu, delta=0.5)
    est.reset(theta0)
    for x, y in zip(X, d, strict=True):
        est.update(x.tolist(), float(y))
    np.testing.assert_allclose(est.theta(), ewls(X, d, mu, 0.5, theta0), rtol=1e-7, atol=1e-9)


def test_a_priori_error_is_returned_by_the_post_array():
    est = QRRLS(3, 0.99, delta=1.0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=3)
        before = np.array(est.theta())
        e = est.update(x.tolist(), 1.0)
        assert e == pytest.approx(1.0 - before @ x, rel=1e-9, abs=1e-12)


def test_unexcited_directions_give_nan_not_an_exception():
    est = QRRLS(3, 0.5, delta=1e-300)
    est.R[2][2] = 0.0
    assert all(np.isnan(est.theta()))


def test_state_round_trip_keeps_the_estimate():
    est = QRRLS(4, 0.98, 1e-3)
    rng = np.random.default_rng(2)
    for _ in range(30):
        est.update(rng.normal(size=4).tolist(), float(rng.normal()))
    again = QRRLS.from_state(est.state())
    assert again.theta() == est.theta()


def test_flop_count_is_counted_from_the_code_and_within_the_paper_budget():
    # 10 unknowns is the paper's HDP critic; analytic count 3n^2 + 15n + n^2 + n(n+1)/2 + n
    n = 10
    assert count_step_flops(n) == 3 * n * n + 15 * n + n * n + n * (n + 1) // 2 + n
    assert count_step_flops(n) <= 800


def test_forgetting_factor_out_of_range_is_refused():
    with pytest.raises(ValueError, match="mu"):
        QRRLS(3, 1.5)
