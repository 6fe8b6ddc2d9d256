"""Command builders and the COMMAND_ACK state machine, driven by explicit clock values."""

from __future__ import annotations

import math

import pytest

from swarm_service.mavlink import commands as cmds
from swarm_service.mavlink.errors import (
    CommandDenied,
    CommandFailed,
    CommandRejected,
    CommandTemporarilyRejected,
    CommandTimeout,
    CommandUnsupported,
)
from swarm_service.mavlink.profiles import ARDUCOPTER_GUIDED, PX4_OFFBOARD
from swarm_service.mavlink.telemetry import CommandAck


def _ack(result: int, command: int = 400, sysid: int = 1, progress: int = 0) -> CommandAck:
    return CommandAck(
        sysid=sysid,
        compid=1,
        command=command,
        result=result,
        progress=progress,
        result_param2=0,
        target_system=1,
        target_component=191,
    )


def _waiter(retries: int = 2) -> cmds.AckWaiter:
    return cmds.AckWaiter(
        cmds.arm(),
        target_system=1,
        own_system=1,
        own_component=191,
        timeout_s=1.0,
        retries=retries,
        in_progress_timeout_s=5.0,
    )


def test_builders_fill_the_documented_params() -> None:
    guided = ARDUCOPTER_GUIDED.control_mode_command()
    assert guided.command == 176 and guided.params[:2] == (1.0, 4.0)
    px4 = PX4_OFFBOARD.control_mode_command()
    assert px4.params[:3] == (1.0, 6.0, 0.0)
    assert cmds.arm().params[:2] == (1.0, 0.0)
    assert cmds.arm(force=True).params[:2] == (1.0, 21196.0)
    assert cmds.disarm().params[0] == 0.0
    takeoff = cmds.takeoff(2.0)
    assert takeoff.command == 22 and takeoff.params[6] == 2.0 and math.isnan(takeoff.params[3])
    interval = cmds.message_interval(32, 25.0)
    assert interval.command == 511 and interval.params[:2] == (32.0, 40000.0)
    assert cmds.request_autopilot_version().params[0] == 148.0
    assert cmds.land().command == 21


def test_accepted_ack_finishes_after_one_send() -> None:
    w = _waiter()
    assert w.step(0.0) == cmds.SendCommand(0)
    assert w.step(0.5) == cmds.WaitUntil(1.0)
    assert w.feed(_ack(0), 0.6) is True
    assert w.attempts == 1


def test_missing_ack_resends_with_incremented_confirmation_then_times_out() -> None:
    w = _waiter(retries=2)
    assert w.step(0.0) == cmds.SendCommand(0)
    assert w.step(1.0) == cmds.SendCommand(1)
    assert w.step(2.0) == cmds.SendCommand(2)
    with pytest.raises(CommandTimeout) as info:
        w.step(3.0)
    assert info.value.attempts == 3 and "arm" in str(info.value)


def test_in_progress_stops_resending_and_extends_the_deadline() -> None:
    w = _waiter(retries=2)
    w.step(0.0)
    assert w.feed(_ack(5, progress=40), 0.5) is False
    assert w.progress == 40
    assert w.step(1.5) == cmds.WaitUntil(5.5)  # no resend while in progress
    assert w.feed(_ack(0), 4.0) is True


def test_in_progress_without_final_ack_times_out() -> None:
    w = _waiter()
    w.step(0.0)
    w.feed(_ack(5), 0.1)
    with pytest.raises(CommandTimeout):
        w.step(5.2)


@pytest.mark.parametrize(
    ("result", "cls", "retry"),
    [
        (1, CommandTemporarilyRejected, True),
        (2, CommandDenied, False),
        (3, CommandUnsupported, False),
        (4, CommandFailed, True),
    ],
)
def test_each_rejection_result_raises_its_own_class(
    result: int, cls: type[CommandRejected], retry: bool
) -> None:
    w = _waiter()
    w.step(0.0)
    with pytest.raises(cls) as info:
        w.feed(_ack(result), 0.2)
    assert isinstance(info.value, CommandRejected)
    assert info.value.result == result
    assert info.value.command == "arm"
    assert info.value.retry_may_succeed is retry


def test_acks_for_other_commands_or_systems_are_ignored() -> None:
    w = _waiter()
    w.step(0.0)
    assert w.feed(_ack(4, command=176), 0.1) is False
    assert w.feed(_ack(4, sysid=2), 0.1) is False
    foreign = CommandAck(1, 1, 400, 4, 0, 0, target_system=9, target_component=191)
    assert w.feed(foreign, 0.1) is False
    assert w.feed(_ack(0), 0.2) is True


def test_bad_takeoff_altitude_and_rate_are_rejected() -> None:
    with pytest.raises(ValueError, match="altitude_m"):
        cmds.takeoff(0.0)
    with pytest.raises(ValueError, match="rate_hz"):
        cmds.message_interval(32, math.inf)
