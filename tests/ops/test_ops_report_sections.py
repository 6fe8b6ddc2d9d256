"""The run summary's sections, each from the records it reads (``swarm report`` composes them)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_service.ops.report import (
    WINDOW_S,
    deadline_section,
    formation_section,
    gain_error_section,
    gain_update_section,
    leader_summary,
    true_model_section,
)


def test_rejected_gain_updates_are_counted_by_reason_in_the_order_they_first_occurred() -> None:
    gains = [{"accepted": False, "reason": "late"}, {"accepted": True},
             {"accepted": False, "reason": "not_pd"}, {"accepted": False, "reason": "late"}]
    s = gain_update_section(gains)
    assert s == {"gain_updates_accepted": 1, "gain_updates_rejected": 3,
                 "rejected_by_reason": {"late": 2, "not_pd": 1}}
    assert list(s["rejected_by_reason"]) == ["late", "not_pd"]


def test_a_follower_never_in_formation_is_judged_on_the_second_half_of_its_flight() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    e = np.where(t < 5.0, 0.0, 0.2)  # in formation first, then lost it for good
    s = formation_section(t, e)
    assert math.isnan(s["time_to_formation_s"])
    assert s["formation_rms_error_m"] == pytest.approx(0.2)


def test_a_follower_in_formation_is_judged_from_the_time_it_got_there() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    s = formation_section(t, np.where(t < 4.0, 1.0, 0.01))
    # in formation once the moving-RMS window no longer holds the large errors
    assert s["time_to_formation_s"] == pytest.approx(4.0 + WINDOW_S, abs=0.15)
    assert s["formation_rms_error_m"] == pytest.approx(0.01)


def test_no_telemetry_gives_no_formation_figures_and_no_leader_row() -> None:
    s = formation_section(np.array([]), np.array([]))
    assert math.isnan(s["time_to_formation_s"]) and math.isnan(s["formation_rms_error_m"])
    assert leader_summary("leader", []) == {}


def test_gain_error_is_relative_to_k_star_and_nan_when_shapes_differ() -> None:
    K_star = np.array([2.0, 0.0])
    assert gain_error_section(np.array([1.0, 0.0]), K_star)["gain_rel_err"] == 0.5
    assert math.isnan(gain_error_section(np.array([1.0]), K_star)["gain_rel_err"])
    assert math.isnan(gain_error_section(np.array([]), np.array([]))["gain_rel_err"])


def test_the_true_model_columns_appear_only_for_a_run_on_the_mock_with_a_matching_gain() -> None:
    K = np.array([1.0, 1.0])
    assert true_model_section(K, None) == {}
    assert true_model_section(K, np.ones((1, 3))) == {}
    s = true_model_section(K, np.array([[2.0, 2.0]]))
    assert s == {"gain_rel_err_true_model": 0.5, "K_true_model": [2.0, 2.0]}


def test_the_deadline_record_comes_from_the_last_telemetry_or_defaults_to_clean() -> None:
    assert deadline_section({}) == {"deadline_misses": 0, "learner_frozen": False}
    assert deadline_section({"deadline_misses": 3.0, "learner_frozen": 1}) == {
        "deadline_misses": 3, "learner_frozen": True}


def test_a_follower_that_got_there_in_the_last_moments_of_its_flight_does_not_count() -> None:
    t = np.arange(0.0, 31.0, 0.1)
    e = np.where(t < 28.7, 0.3, 0.01)  # in formation at ~30.7 s of a 31 s log
    s = formation_section(t, e)
    assert s["time_to_formation_s"] == pytest.approx(28.7 + WINDOW_S, abs=0.15)
    assert s["in_formation"] is False
    held = formation_section(t, np.where(t < 20.0, 0.3, 0.01))
    assert held["in_formation"] is True
