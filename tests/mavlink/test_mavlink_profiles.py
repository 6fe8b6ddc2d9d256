"""Autopilot profiles as pure objects: selection, modes, in-control, limits, landing."""

from __future__ import annotations

import math

import pytest

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.cache import TelemetryCache
from swarm_service.mavlink.errors import CommandUnsupported
from swarm_service.mavlink.profiles import (
    ARDUCOPTER_GUIDED,
    DEFAULT_PROFILE,
    PROFILES,
    PX4_OFFBOARD,
    mode_name,
    select_profile,
)
from swarm_service.mavlink.profiles.px4 import px4_custom_mode
from swarm_service.mavlink.telemetry import CommandAck, Heartbeat, LocalPosition

ARMED = 128 | 1


def hb(autopilot: int, custom_mode: int, armed: bool = True, vehicle_type: int = 2) -> Heartbeat:
    return Heartbeat(sysid=1, compid=1, vehicle_type=vehicle_type, autopilot=autopilot,
                     base_mode=ARMED if armed else 1, custom_mode=custom_mode, system_status=4)


def test_the_heartbeats_autopilot_field_chooses_the_profile() -> None:
    assert select_profile(3) is ARDUCOPTER_GUIDED
    assert select_profile(12) is PX4_OFFBOARD
    assert select_profile(0) is DEFAULT_PROFILE is ARDUCOPTER_GUIDED  # as before profiles


def test_an_override_wins_over_the_heartbeat_and_a_bad_one_names_the_choices() -> None:
    assert select_profile(3, "px4") is PX4_OFFBOARD
    assert select_profile(12, "ardupilot") is ARDUCOPTER_GUIDED
    assert select_profile(12, "auto") is PX4_OFFBOARD
    with pytest.raises(ValueError, match=r"'auto', 'ardupilot', 'px4'.*'inav'"):
        select_profile(3, "inav")


def test_every_profile_is_registered_under_its_key_with_a_distinct_autopilot_id() -> None:
    assert all(key == p.key for key, p in PROFILES.items())
    assert len({p.mav_autopilot for p in PROFILES.values()}) == len(PROFILES)


def test_arducopter_is_in_control_armed_in_guided_only() -> None:
    p = ARDUCOPTER_GUIDED
    assert p.in_control(hb(3, 4)) and p.in_control_mode(hb(3, 4, armed=False))
    assert not p.in_control(hb(3, 4, armed=False))
    assert not p.in_control(hb(3, 5))  # LOITER
    assert p.mode_name(hb(3, 4)) == "GUIDED" and p.mode_name(hb(3, 99)) == "MODE_99"
    assert p.mode_name(hb(3, 4, vehicle_type=1)) == "CUSTOM_4"  # a plane's 4 is not GUIDED


def test_px4_is_in_control_armed_in_offboard_read_from_bits_16_to_23() -> None:
    p = PX4_OFFBOARD
    offboard = px4_custom_mode(6)
    assert offboard == 6 << 16
    assert p.in_control(hb(12, offboard)) and not p.in_control(hb(12, offboard, armed=False))
    assert p.in_control_mode(hb(12, offboard | 0x0000FFFF))  # other bytes do not matter
    assert p.in_control_mode(hb(12, px4_custom_mode(6, 3)))  # nor does a sub mode
    assert not p.in_control_mode(hb(12, px4_custom_mode(4, 3)))  # AUTO.LOITER
    assert not p.in_control_mode(hb(12, 6))  # ArduCopter's numbering is not PX4's
    assert p.mode_name(hb(12, px4_custom_mode(4, 6))) == "AUTO.LAND"


def test_a_heartbeat_is_named_by_its_own_flight_stack() -> None:
    assert mode_name(hb(3, 4)) == "GUIDED" == hb(3, 4).mode_name
    assert hb(12, px4_custom_mode(6)).mode_name == "OFFBOARD"
    assert hb(0, 4).mode_name == "CUSTOM_4"  # no profile answers to MAV_AUTOPILOT_GENERIC


def test_control_mode_commands_are_do_set_mode_in_each_stacks_numbering() -> None:
    guided = ARDUCOPTER_GUIDED.control_mode_command()
    assert (guided.name, guided.command, guided.params[:2]) == ("set_mode GUIDED", 176, (1.0, 4.0))
    offboard = PX4_OFFBOARD.control_mode_command()
    assert offboard.command == 176 and offboard.params[:3] == (1.0, 6.0, 0.0)


def test_each_profile_names_its_setpoint_timeout_parameter_and_reads_it() -> None:
    assert ARDUCOPTER_GUIDED.setpoint_timeout_param == "GUID_TIMEOUT"
    assert PX4_OFFBOARD.setpoint_timeout_param == "COM_OF_LOSS_T"
    px4 = {"MPC_ACC_UP_MAX": 4.0, "MPC_ACC_DOWN_MAX": 3.0, "MPC_Z_VEL_MAX_UP": 3.0,
           "MPC_Z_VEL_MAX_DN": 1.0, "COM_OF_LOSS_T": 1.0}
    lim = PX4_OFFBOARD.read_limits(px4.get)
    assert (lim.accel_up_mps2, lim.accel_down_mps2, lim.descent_max_mps) == (4.0, 3.0, 1.0)
    assert lim.setpoint_timeout_s == 1.0 and lim.source == "autopilot"
    lim = ARDUCOPTER_GUIDED.read_limits({"PSC_JERK_Z": 5.0, "GUID_TIMEOUT": 3.0}.get)
    assert lim.setpoint_timeout_s == 3.0 and lim.source == "partly read"


def test_px4_limits_stop_asking_after_two_unanswered_names() -> None:
    asked: list[str] = []

    def nothing(name: str) -> None:
        asked.append(name)

    lim = PX4_OFFBOARD.read_limits(nothing)
    assert lim.source == "fallback" and asked == ["MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX"]


class _Commands:
    """A CommandLink that rejects MAV_CMD_NAV_LAND as unsupported and accepts the rest."""

    def __init__(self) -> None:
        self.sent: list[cmds.CommandSpec] = []

    def command_long(self, spec: cmds.CommandSpec) -> CommandAck:
        self.sent.append(spec)
        if spec.command == cmds.MAV_CMD_NAV_LAND:
            raise CommandUnsupported(spec.name, 3)
        return CommandAck(1, 1, spec.command, 0, 0, 0, 1, 191)


def test_arducopter_lands_by_mode_where_nav_land_is_unsupported_px4_does_not() -> None:
    link = _Commands()
    ARDUCOPTER_GUIDED.land(link)
    assert [s.name for s in link.sent] == ["land", "set_mode LAND"]
    assert link.sent[1].params[:2] == (1.0, 9.0)
    with pytest.raises(CommandUnsupported):
        PX4_OFFBOARD.land(_Commands())


def test_the_telemetry_cache_keeps_the_autopilots_news_and_its_ages() -> None:
    cache = TelemetryCache(autopilot_component=1)
    assert math.isinf(cache.heartbeat_age_s(10.0))
    gcs = Heartbeat(sysid=1, compid=1, vehicle_type=6, autopilot=8, base_mode=0,
                    custom_mode=0, system_status=4)
    cache.absorb(gcs, 10.0)
    assert cache.last_heartbeat is None  # MAV_AUTOPILOT_INVALID: not the autopilot
    cache.absorb(hb(3, 4), 10.0)
    pos = LocalPosition(1, 1, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0)
    cache.absorb(pos, 10.5)
    gimbal = LocalPosition(1, 154, 0.0, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0)
    cache.absorb(gimbal, 10.6)
    assert cache.last_position == pos and cache.foreign_positions == 1
    assert cache.heartbeat_age_s(11.0) == pytest.approx(1.0)
    cache.setpoint_sent(10.75)
    cache.setpoint_sent(10.8)  # no new position since: not a sample
    assert list(cache.position_to_setpoint_s) == [(10.75, pytest.approx(0.25))]
    cache.forget_link()
    assert cache.last_heartbeat is None and math.isinf(cache.position_age_s(12.0))
