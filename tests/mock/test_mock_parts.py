"""The vehicle's and the endpoint's parts on their own: no vehicle step, no link."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.arming import LAND_DETECT_S, Arming
from sitl_mock.modes import Mode
from sitl_mock.param_protocol import ParamProtocol
from sitl_mock.params import PARAM_DEFS, ParamStore
from sitl_mock.rc import RC_OVERRIDE_TIMEOUT_S, RcThrottle


def test_arming_runs_disarmed_landed_flying_landed() -> None:
    a = Arming(ParamStore())
    assert a.arm(Mode.LAND, ekf_ready=True, force=False) == "Arm: Mode not armable"
    assert a.arm(Mode.GUIDED, ekf_ready=False, force=False) == "PreArm: Need Position Estimate"
    assert a.arm(Mode.GUIDED, ekf_ready=True, force=False) is None
    assert a.armed and a.land_complete
    assert not a.takeoff(Mode.GUIDED, alt_m=0.0, altitude_m=0.0)
    assert a.takeoff(Mode.GUIDED, alt_m=2.0, altitude_m=0.0) and not a.land_complete
    assert a.disarm(force=False, on_ground=False) == "Disarm: vehicle is flying"
    dt = 0.125  # exact in binary: LAND_DETECT_S is reached on the step it is due
    for _ in range(round(LAND_DETECT_S / dt) - 1):
        a.detect_landing(on_ground=True, descending=True, taking_off=False, dt=dt)
    assert not a.land_complete
    a.detect_landing(on_ground=True, descending=True, taking_off=False, dt=dt)
    assert a.land_complete and a.armed


def test_arming_on_the_ground_lifts_off_with_the_stick_and_disarms_after_the_delay() -> None:
    store = ParamStore()
    store.set("DISARM_DELAY", 1.0)
    a = Arming(store)
    a.arm(Mode.STABILIZE, ekf_ready=True, force=False)
    assert a.on_ground(Mode.STABILIZE, 1000, landing=False, dt=0.5).disarm_reason is None
    assert a.on_ground(Mode.STABILIZE, 1000, landing=False, dt=0.5).disarm_reason == "auto-disarm"
    assert a.on_ground(Mode.LAND, 1000, landing=True, dt=0.0).disarm_reason == "landed"
    step = a.on_ground(Mode.STABILIZE, 1700, landing=False, dt=0.0)
    assert step.lift_off and not a.land_complete


def test_param_protocol_answers_without_a_link() -> None:
    store = ParamStore()
    pp = ParamProtocol(store)
    listed = pp.handle(apm.MAVLink_param_request_list_message(1, 1))
    assert len(listed.to_link) == len(PARAM_DEFS) and not listed.to_all
    alias = pp.handle(apm.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1))
    assert [m.param_index for m in alias.to_link] == [65535]
    assert pp.handle(apm.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, 9)).to_all == []
    s = pp.handle(apm.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 2.5, 9))
    assert [m.param_id for m in s.to_all] == ["GUID_TIMEOUT"] and not s.to_link
    assert store.get("GUID_TIMEOUT") == 2.5


def test_rc_override_holds_until_released_or_silent() -> None:
    rc = RcThrottle()
    rc.override(1700, now_s=0.0)
    rc.override(65535, now_s=1.0)
    rc.update(now_s=RC_OVERRIDE_TIMEOUT_S)
    assert rc.pwm == 1700
    rc.update(now_s=RC_OVERRIDE_TIMEOUT_S + 0.01)
    assert rc.pwm == 1000
    rc.override(1600, now_s=10.0)
    rc.override(0, now_s=10.5)
    assert rc.pwm == 1000
