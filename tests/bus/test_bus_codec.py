"""Payload codec: round trips, one test per refusal reason, and fuzzing that only PayloadError
ever escapes."""

from __future__ import annotations

import contextlib
import json
import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_service.bus.codec import (
    HEADER_SIZE,
    MAGIC,
    MAX_BODY_BYTES,
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    Command,
    CommandName,
    GainEvent,
    Kind,
    PayloadError,
    PayloadReason,
    Role,
    State,
    Telemetry,
    decode,
    decode_state,
    encode,
)
from swarm_service.bus.keys import InvalidNameError

_HEADER = struct.Struct("<4sBBBBQdI")


def _state(**kw: object) -> State:
    base: dict[str, object] = dict(
        role=Role.FOLLOWER, zeta=(2.0, 0.1), hops_to_leader=1, altitude_m=2.01, vz_mps=-0.02
    )
    base.update(kw)
    return State(**base)  # type: ignore[arg-type]


def _raw(
    *,
    magic: bytes = MAGIC,
    version: int = SCHEMA_VERSION,
    kind: int = Kind.STATE,
    flags: int = 0,
    sender: bytes = b"f1",
    seq: int = 1,
    sent_at_s: float = 1.0,
    body: bytes = b"",
    body_len: int | None = None,
) -> bytes:
    n = len(body) if body_len is None else body_len
    return _HEADER.pack(magic, version, kind, len(sender), flags, seq, sent_at_s, n) + sender + body


def _state_body(role: int = 1, q: int = 2, hops: int = 1, floats: tuple[float, ...] = ()) -> bytes:
    vals = floats or (2.0, 0.0) + (1.0,) * q
    return struct.pack(f"<BBHdd{q}d", role, q, hops, *vals)


def _reason(data: bytes, expect: Kind | None = None) -> PayloadReason:
    with pytest.raises(PayloadError) as ei:
        decode(data, expect)
    return ei.value.reason


def test_state_round_trips_with_header_fields() -> None:
    s = _state(zeta=tuple(float(i) for i in range(16)), hops_to_leader=None)
    data = encode(s, sender="f1", seq=2**64 - 1, sent_at_s=1234.5)
    msg = decode_state(data)
    assert msg.body == s
    assert (msg.kind, msg.sender, msg.seq, msg.sent_at_s) == (Kind.STATE, "f1", 2**64 - 1, 1234.5)
    assert msg.body.hops_to_leader is None


def test_state_sample_for_altitude_is_small() -> None:
    # q = 2: 28 header + 2 sender + 20 fixed + 16 zeta.
    assert len(encode(_state(), sender="f1", seq=0, sent_at_s=0.0)) == HEADER_SIZE + 2 + 36


def test_json_bodies_round_trip() -> None:
    tel = Telemetry({"altitude_m": 2.5, "misses": 3, "mode": "GUIDED", "nested": {"a": [1, 2]}})
    gain = GainEvent(
        accepted=False,
        reason="late",
        k_old=(1.0, 2.0, 3.0, 4.0),
        k_new=None,
        theta=tuple(range(10)),
        p_diag=(1.0, 2.0, 3.0, 4.0),
        compute_time_s=0.004,
    )
    cmd = Command(CommandName.LAND, {"reason": "operator"})
    for body, kind in ((tel, Kind.TELEMETRY), (gain, Kind.GAIN), (cmd, Kind.COMMAND)):
        msg = decode(encode(body, sender="ops", seq=7, sent_at_s=3.0), kind)
        assert msg.body == body
        assert msg.kind is kind


def test_garbage_is_malformed() -> None:
    assert _reason(b"") is PayloadReason.MALFORMED
    assert _reason(b"hello world, this is not a payload") is PayloadReason.MALFORMED
    assert _reason(_raw(magic=b"XXXX", body=_state_body())) is PayloadReason.MALFORMED


def test_truncated_and_length_mismatch_are_malformed() -> None:
    good = encode(_state(), sender="f1", seq=1, sent_at_s=1.0)
    for cut in (1, HEADER_SIZE - 1, HEADER_SIZE + 1, len(good) - 1):
        assert _reason(good[:cut]) is PayloadReason.MALFORMED
    assert _reason(good + b"\x00") is PayloadReason.MALFORMED


def test_other_schema_version_is_bad_version() -> None:
    assert _reason(_raw(version=2, body=_state_body())) is PayloadReason.BAD_VERSION


def test_unknown_or_unexpected_kind_is_wrong_kind() -> None:
    assert _reason(_raw(kind=9, body=_state_body())) is PayloadReason.WRONG_KIND
    tel = encode(Telemetry({"a": 1}), sender="f1", seq=1, sent_at_s=1.0)
    assert _reason(tel, Kind.STATE) is PayloadReason.WRONG_KIND


def test_nan_and_inf_anywhere_are_non_finite() -> None:
    nan, inf = math.nan, math.inf
    assert _reason(_raw(sent_at_s=nan, body=_state_body())) is PayloadReason.NON_FINITE
    for floats in ((nan, 0.0, 1.0, 1.0), (2.0, inf, 1.0, 1.0), (2.0, 0.0, 1.0, -inf)):
        body = _state_body(floats=floats)
        assert _reason(_raw(body=body)) is PayloadReason.NON_FINITE
    for text in (b'{"a": NaN}', b'{"a": [Infinity]}', b'{"a": -Infinity}', b'{"a": 1e999}'):
        assert _reason(_raw(kind=Kind.TELEMETRY, body=text)) is PayloadReason.NON_FINITE


def test_encoding_refuses_non_finite_values() -> None:
    with pytest.raises(PayloadError) as ei:
        encode(_state(zeta=(math.nan, 0.0)), sender="f1", seq=1, sent_at_s=1.0)
    assert ei.value.reason is PayloadReason.NON_FINITE
    with pytest.raises(PayloadError) as ei:
        encode(Telemetry({"x": math.inf}), sender="f1", seq=1, sent_at_s=1.0)
    assert ei.value.reason is PayloadReason.NON_FINITE


def test_huge_payloads_and_vectors_are_too_large() -> None:
    assert _reason(b"\x00" * (MAX_PAYLOAD_BYTES + 1)) is PayloadReason.TOO_LARGE
    assert _reason(_raw(body=_state_body(q=17))) is PayloadReason.TOO_LARGE
    assert _reason(_raw(body_len=MAX_BODY_BYTES + 1)) is PayloadReason.TOO_LARGE
    with pytest.raises(PayloadError) as ei:
        encode(Telemetry({"blob": "x" * MAX_BODY_BYTES}), sender="f1", seq=1, sent_at_s=1.0)
    assert ei.value.reason is PayloadReason.TOO_LARGE
    with pytest.raises(PayloadError) as ei:
        encode(_state(zeta=(0.0,) * 17), sender="f1", seq=1, sent_at_s=1.0)
    assert ei.value.reason is PayloadReason.TOO_LARGE
    gain = {
        "accepted": True,
        "reason": "ok",
        "k_old": [0.0] * 2000,
        "k_new": [],
        "theta": [],
        "p_diag": [],
        "compute_time_s": None,
    }
    body = json.dumps(gain).encode()
    assert _reason(_raw(kind=Kind.GAIN, body=body)) is PayloadReason.TOO_LARGE


def test_bad_sender_ids_and_schema_violations_are_malformed() -> None:
    body = _state_body()
    for sender in (b"a/b", b"*", b"$*", b"f1?x", b"\xff\xfe", b"-lead"):
        assert _reason(_raw(sender=sender, body=body)) is PayloadReason.MALFORMED
    assert _reason(_raw(flags=1, body=body)) is PayloadReason.MALFORMED
    assert _reason(_raw(body=_state_body(role=7))) is PayloadReason.MALFORMED
    assert _reason(_raw(body=_state_body(q=0, floats=(1.0, 1.0)))) is PayloadReason.MALFORMED
    for text in (
        b"[1, 2]",
        b"{",
        b'{"a": 1',
        b'{"\\ud800": 1}',
        b"\xff{}",
        b"[" * 30000 + b"]" * 30000,
        b'{"n": ' + b"9" * 5000 + b"}",
    ):
        assert _reason(_raw(kind=Kind.TELEMETRY, body=text)) in (
            PayloadReason.MALFORMED,
            PayloadReason.NON_FINITE,
        )
    assert _reason(_raw(kind=Kind.COMMAND, body=b'{"command": "selfdestruct", "args": {}}')) is (
        PayloadReason.MALFORMED
    )
    assert _reason(_raw(kind=Kind.GAIN, body=b'{"accepted": true}')) is PayloadReason.MALFORMED


def test_encoding_refuses_a_bad_sender_name() -> None:
    with pytest.raises(InvalidNameError):
        encode(_state(), sender="f1/state", seq=1, sent_at_s=1.0)


@settings(max_examples=3000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_raise_only_payload_error(data: bytes) -> None:
    with contextlib.suppress(PayloadError):
        decode(data)


def _valid_payloads() -> list[bytes]:
    return [
        encode(_state(), sender="f1", seq=5, sent_at_s=10.0),
        encode(
            _state(zeta=(1.0,) * 16, role=Role.LEADER, hops_to_leader=0),
            sender="lead",
            seq=9,
            sent_at_s=11.0,
        ),
        encode(
            Telemetry({"altitude_m": 2.0, "list": [1, 2.5, None, True]}),
            sender="f2",
            seq=1,
            sent_at_s=2.0,
        ),
        encode(
            GainEvent(True, "accepted", (1.0, 2.0), (1.1, 2.1), (3.0,), (4.0,), 0.001),
            sender="f2",
            seq=3,
            sent_at_s=2.0,
        ),
        encode(Command(CommandName.LAND), sender="operator", seq=1, sent_at_s=2.0),
    ]


@settings(max_examples=3000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(
    st.sampled_from(_valid_payloads()),
    st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=8),
    st.integers(0, 200),
    st.binary(max_size=64),
)
def test_mutated_valid_payloads_raise_only_payload_error(
    payload: bytes, flips: list[tuple[int, int]], cut: int, tail: bytes
) -> None:
    buf = bytearray(payload)
    for pos, value in flips:
        buf[pos % len(buf)] = value
    mutated = bytes(buf[: max(0, len(buf) - cut)]) + tail
    try:
        msg = decode(mutated)
    except PayloadError:
        return
    # Whatever got through is fully typed and finite.
    assert msg.sender and 0 <= msg.seq < 2**64 and math.isfinite(msg.sent_at_s)
    if isinstance(msg.body, State):
        assert all(math.isfinite(x) for x in msg.body.zeta)
        assert 1 <= len(msg.body.zeta) <= 16


def test_every_kind_has_one_message_row_with_its_channel_and_codec() -> None:
    from swarm_service.bus.codec import BY_CHANNEL, BY_KIND, MESSAGES

    assert {m.kind for m in MESSAGES} == set(Kind) and len(MESSAGES) == len(Kind)
    assert {m.channel.value for m in MESSAGES} == set(BY_CHANNEL)
    for m in MESSAGES:
        assert BY_KIND[m.kind] is m and BY_CHANNEL[m.channel.value] is m


def test_one_gain_event_for_the_wire_and_the_run_log() -> None:
    ev = GainEvent(True, "accepted", (1.0, 2.0), (1.5, 2.5), (3.0,), (4.0,), 0.002,
                   t_s=12.5, samples=40)
    back = decode(encode(ev, sender="f1", seq=1, sent_at_s=1.0)).body
    assert isinstance(back, GainEvent) and back.k_new == ev.k_new and back.t_s is None
    assert ev.run_log_fields() == {
        "t_s": 12.5, "accepted": True, "reason": "accepted", "old_K": [1.0, 2.0],
        "new_K": [1.5, 2.5], "theta": [3.0], "diag_P": [4.0], "elapsed_ms": 2.0,
        "samples": 40}
