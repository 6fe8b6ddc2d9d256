"""Plausibility of neighbours' states (issue #14, item 2): every field the agent uses, for the
leader's own state and for followers' relayed estimates; per-reason counts; quarantine of a
neighbour that keeps lying.  Pure, on explicit times."""

from __future__ import annotations

import math

import pytest

from swarm_service.agent.plausibility import (
    NeighbourFilter,
    PlausibilityLimits,
    Reason,
    implausible,
)
from swarm_service.bus.codec import Role, State

LIM = PlausibilityLimits(min_altitude_m=0.5, max_altitude_m=30.0, max_speed_mps=10.0,
                         max_jump_m=5.0)


def lead(alt: float, vz: float = 0.0, zeta: tuple[float, ...] | None = None,
         hops: int | None = 0, role: Role = Role.LEADER) -> State:
    return State(role, zeta if zeta is not None else (alt, vz), hops, alt, vz)


def follower(zeta0: float, alt: float, hops: int | None = 1, zeta1: float = 0.0) -> State:
    return State(Role.FOLLOWER, (zeta0, zeta1), hops, alt, 0.0)


def test_a_true_leader_state_and_a_follower_relaying_it_are_believed() -> None:
    assert implausible(True, lead(4.0, 0.5), 2, LIM) is None
    assert implausible(True, lead(4.2, 0.5), 2, LIM, prev=(4.0, 4.0, 0.0), own_zeta0_m=4.0,
                       dt_s=0.05) is None
    # a follower's own altitude is its formation slot, not its estimate: no consistency rule
    assert implausible(False, follower(4.0, 5.0), 2, LIM, own_zeta0_m=4.1, dt_s=0.05) is None
    assert implausible(False, follower(4.0, 12.0, hops=None), 2, LIM) is None  # no path: ok
    assert implausible(False, follower(4.0, 5.0, hops=9), 2, LIM) is None  # a stale loop: the
    # caller counts hop counts above N-1 as no path; they are not a lie


def test_the_adversarys_state_true_altitude_and_zeta_40_m_off_is_refused() -> None:
    assert implausible(True, lead(4.0, zeta=(44.0, 0.0)), 2, LIM) is Reason.ZETA  # > 32 m
    assert implausible(True, lead(4.0, zeta=(24.0, 0.0)), 2, LIM) is Reason.INCONSISTENT
    assert implausible(True, lead(4.0, zeta=(4.0, 6.0)), 2, LIM) is Reason.INCONSISTENT
    assert implausible(True, lead(4.0, zeta=(4.3, 0.4)), 2, LIM) is None  # filtering slack


def test_every_field_is_held_to_the_envelope_and_the_speed_limit() -> None:
    cases = [
        (lead(40.0), Reason.ALTITUDE), (lead(-3.0), Reason.ALTITUDE),
        (lead(float("nan")), Reason.ALTITUDE),
        (lead(4.0, 25.0), Reason.CLIMB_RATE), (lead(4.0, float("inf")), Reason.CLIMB_RATE),
        (follower(-5.0, 4.0), Reason.ZETA), (follower(4.0, 4.0, zeta1=11.0), Reason.ZETA),
        (follower(float("nan"), 4.0), Reason.ZETA),
        (State(Role.FOLLOWER, (4.0,), 1, 4.0, 0.0), Reason.ZETA_SHAPE),
    ]
    for st, why in cases:
        assert implausible(st.role is Role.LEADER, st, 2, LIM) is why, st
    # the margin: take-off and landing below min_altitude_m, overshoot above the ceiling
    assert implausible(True, lead(0.0), 2, LIM) is None
    assert implausible(True, lead(31.5), 2, LIM) is None


def test_roles_and_hop_counts_cannot_be_faked() -> None:
    assert implausible(False, lead(4.0), 2, LIM) is Reason.ROLE  # a follower says "leader"
    assert implausible(False, follower(4.0, 5.0, hops=0), 2, LIM) is Reason.ROLE  # fake link
    assert implausible(True, lead(4.0, hops=1), 2, LIM) is Reason.ROLE
    assert implausible(True, lead(4.0, role=Role.FOLLOWER, hops=1), 2, LIM) is Reason.ROLE


def test_jumps_against_the_sender_and_against_our_own_estimate_are_bounded_by_dt() -> None:
    prev = (2.0, 2.0, 0.0)
    assert implausible(True, lead(9.0), 2, LIM, prev=prev, dt_s=0.05) is Reason.JUMP_SENDER
    assert implausible(True, lead(9.0), 2, LIM, prev=prev, dt_s=0.5) is None  # 5 + 10·0.5
    relay = follower(24.0, 25.0)  # a relay whose estimate is 20 m from ours
    assert implausible(False, relay, 2, LIM, own_zeta0_m=4.0, dt_s=0.05) is Reason.JUMP_ESTIMATE
    assert implausible(False, relay, 2, LIM, own_zeta0_m=4.0, dt_s=2.0) is None


def test_each_sample_is_judged_once_and_counted_by_reason() -> None:
    f = NeighbourFilter("lead", 2, LIM)
    bad = lead(4.0, zeta=(24.0, 0.0))
    for now in (0.0, 0.05, 0.1):  # read on three ticks, one sample
        assert not f.accept("lead", 7, bad, 0.0, now, 4.0)
    assert f.accept("lead", 8, lead(4.0), 0.1, 0.1, 4.0)
    assert f.accept("lead", 8, lead(4.0), 0.1, 0.15, 4.0)
    assert f.counts[Reason.INCONSISTENT] == 1 and f.implausible_total == 1
    assert f.by_sender == {"lead": 1}


def test_a_neighbour_that_keeps_lying_is_quarantined_then_heard_again() -> None:
    f = NeighbourFilter("lead", 2, LIM)
    t = 0.0
    assert f.accept("f2", 1, follower(4.0, 5.0), t, t, 4.0)
    for seq in range(2, 7):  # five lies in 0.25 s
        t += 0.05
        assert not f.accept("f2", seq, follower(4.0, 5.0, hops=0), t, t, 4.0)
    assert f.quarantined(t) == {"f2"} and f.quarantines == 1
    (ev,) = f.take_events()
    assert ev.sender == "f2" and ev.until_s == pytest.approx(t + LIM.quarantine_s)
    assert ev.reasons == {"role": 5}
    assert f.take_events() == []  # reported once
    t += 0.05
    assert not f.accept("f2", 7, follower(4.0, 5.0), t, t, 4.0)  # true, but not followed
    assert f.ignored_quarantined == 1
    assert f.accept("lead", 1, lead(4.0), t, t, 4.0)  # the others are
    t = ev.until_s + 0.05
    assert f.quarantined(t) == frozenset()
    assert f.accept("f2", 8, follower(4.0, 5.0), t, t, 4.0)


def test_lies_spread_wider_than_the_window_do_not_quarantine() -> None:
    f = NeighbourFilter("lead", 2, LIM)
    for k in range(10):
        t = 1.0 * k  # one a second: at most 3 in any 2 s window
        assert not f.accept("f2", k, follower(4.0, 5.0, hops=0), t, t, 4.0)
    assert f.quarantines == 0 and f.counts[Reason.ROLE] == 10


def test_a_receiver_whose_first_guess_is_far_off_accepts_the_leader_after_a_while() -> None:
    """Followers start believing they are in formation; if the leader is 20 m from that
    guess, its states are jumps for (20 - 5) / 10 = 1.5 s, then believed (and the quarantine
    that meanwhile costs is shorter than the hold-to-land gap)."""
    lim = PlausibilityLimits(0.5, 30.0, 10.0, 5.0, quarantine_after=10**6)
    f = NeighbourFilter("lead", 2, lim)
    ok_at = next(k * 0.05 for k in range(200)
                 if f.accept("lead", k, lead(24.0), k * 0.05, k * 0.05, 4.0))
    assert ok_at == pytest.approx(1.5, abs=0.051)


def test_limits_are_validated() -> None:
    with pytest.raises(ValueError, match="max_speed_mps"):
        PlausibilityLimits(0.5, 30.0, 0.0, 5.0)
    with pytest.raises(ValueError, match="min_altitude_m"):
        PlausibilityLimits(30.0, 0.5, 10.0, 5.0)
    with pytest.raises(ValueError, match="quarantine_after"):
        PlausibilityLimits(0.5, 30.0, 10.0, 5.0, quarantine_after=0)
    assert math.isclose(LIM.jump_allowance_m(0.5), 10.0)
