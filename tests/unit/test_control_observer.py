import numpy as np

from swarm_service.control.models import altitude
from swarm_service.control.observer import (
    L_T1,
    L_T2,
    ObserverStep,
    SwitchingSchedule,
    consensus_accel,
    laplacian_to_adjacency,
    paper_schedule,
)


def test_paper_graphs_connect_each_follower_to_the_leader_half_of_the_time():
    s = paper_schedule(0.5)
    assert s.at(0.1)[1, 0] == 1 and s.at(0.1)[2, 0] == 0
    assert s.at(0.6)[2, 0] == 1 and s.at(0.6)[1, 0] == 0
    np.testing.assert_array_equal(laplacian_to_adjacency(L_T1) + laplacian_to_adjacency(L_T2),
                                  [[0, 1, 1], [1, 0, 0], [1, 0, 0]])


def test_observer_converges_to_the_leader_over_the_switching_schedule():
    pr = altitude()
    obs = ObserverStep(pr.E)
    s = paper_schedule()
    dt = 0.05
    v = np.array([2.0, 0.1])
    zeta = [np.zeros(2), np.zeros(2)]
    Ed = obs.matrices(dt)[0]
    for k in range(400):
        adj = s.at(k * dt)
        allz = [v, *zeta]
        zeta = [obs(zeta[i], [(5 * adj[i + 1, j], allz[j]) for j in range(3) if adj[i + 1, j]],
                    dt) for i in range(2)]
        v = Ed @ v
    for z in zeta:
        np.testing.assert_allclose(z, v, atol=1e-3)


def test_an_isolated_follower_predicts_with_the_exosystem():
    pr = altitude()
    obs = ObserverStep(pr.E)
    z = obs(np.array([1.0, 0.5]), [], 0.2)
    np.testing.assert_allclose(z, [1.1, 0.5])


def test_static_schedule_and_validation():
    g = np.array([[0, 0], [1, 0.0]])
    assert SwitchingSchedule.static(g).at(123.0) is not None
    try:
        SwitchingSchedule((np.array([[0, 1], [1, 0.0]]),), (1.0,))
    except ValueError as e:
        assert "leader" in str(e)
    else:
        raise AssertionError("a leader that listens must be refused")


def test_consensus_baseline_pulls_towards_the_offset_leader():
    adj = np.array([[0, 0], [1, 0.0]])
    a = consensus_accel(1, adj, np.array([2.0, 2.5]), np.array([0.0, 0.0]),
                        np.array([0.0, 1.0]), 4.0, 3.0)
    assert a > 0  # follower is 0.5 m below its formation point (2 + 1)
