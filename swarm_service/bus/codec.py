"""Versioned payload codec of the swarm bus: pure functions from typed values to bytes and back.

Every payload is one envelope (little-endian)::

    offset size  field
    0      4     magic        b"SWZB"
    4      1     version      SCHEMA_VERSION (1)
    5      1     kind         1 state, 2 telemetry, 3 gain event, 4 command
    6      1     sender_len   1..32
    7      1     flags        0 (reserved; anything else is malformed)
    8      8     seq          u64, per sender and kind, strictly increasing
    16     8     sent_at_s    f64, sender's wall clock [s] -- informational only: hosts' clocks
                              differ, so staleness is judged on *receive* time and sequence numbers
    24     4     body_len     u32, <= MAX_BODY_BYTES
    28     n     sender       ASCII agent name (see keys.validate_name)
    28+n   m     body         kind-specific, exactly body_len bytes

State body (binary, the 20-50 Hz hot path)::

    u8 role (0 leader, 1 follower) | u8 q (1..16) | u16 hops_to_leader (0xFFFF: no path)
    f64 altitude_m | f64 vz_mps | q x f64 zeta

Telemetry, gain-event and command bodies are UTF-8 JSON objects (<= MAX_BODY_BYTES); NaN and
+-inf (including overflowing literals such as ``1e999``) are rejected.

:func:`decode` returns a typed frozen :class:`Message` or raises :class:`PayloadError` with a
:class:`PayloadReason`; on *any* input bytes it raises nothing else.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from types import MappingProxyType
from typing import Generic, TypeAlias, TypeVar, cast

from swarm_service.bus.keys import MAX_NAME_LEN, Channel, InvalidNameError, validate_name
from swarm_service.errors import SwarmError

MAGIC = b"SWZB"
SCHEMA_VERSION = 1
MAX_Q = 16
MAX_BODY_BYTES = 64 * 1024
MAX_VECTOR_LEN = 1024
"""Bound on every vector inside a JSON body (gain rows, θ, diag P)."""
MAX_JSON_DEPTH = 16
"""Bound on the nesting depth of a JSON body."""
MAX_TEXT_LEN = 256
"""Bound on free-text fields (gain-event reason)."""
NO_PATH = 0xFFFF
SEQ_MAX = 2**64 - 1

_HEADER = struct.Struct("<4sBBBBQdI")
HEADER_SIZE = _HEADER.size
MAX_PAYLOAD_BYTES = HEADER_SIZE + MAX_NAME_LEN + MAX_BODY_BYTES
_STATE_FIXED = struct.Struct("<BBHdd")
_STATE_STRUCTS = tuple(struct.Struct(f"<BBHdd{q}d") for q in range(MAX_Q + 1))


class Kind(IntEnum):
    """Message kind (wire code)."""

    STATE = 1
    TELEMETRY = 2
    GAIN = 3
    COMMAND = 4


class PayloadReason(StrEnum):
    """Why a payload was refused."""

    MALFORMED = "malformed"
    """Truncated, bad magic, length mismatch, bad sender name, bad JSON or schema, reserved bits."""
    BAD_VERSION = "bad_version"
    """Schema version other than :data:`SCHEMA_VERSION`."""
    WRONG_KIND = "wrong_kind"
    """Unknown kind code, or a kind other than the one the key carries."""
    NON_FINITE = "non_finite"
    """A NaN or infinity anywhere (timestamp, state floats, JSON numbers)."""
    TOO_LARGE = "too_large"
    """Payload over :data:`MAX_PAYLOAD_BYTES`, body over :data:`MAX_BODY_BYTES`, q over 16,
    or a JSON vector over :data:`MAX_VECTOR_LEN`."""


class PayloadError(SwarmError, ValueError):
    """A payload could not be encoded or decoded; ``reason`` says which rule it broke."""

    def __init__(self, reason: PayloadReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


class Role(StrEnum):
    """Role of an agent in the swarm."""

    LEADER = "leader"
    FOLLOWER = "follower"


_ROLE_TO_WIRE = {Role.LEADER: 0, Role.FOLLOWER: 1}
_WIRE_TO_ROLE = {v: k for k, v in _ROLE_TO_WIRE.items()}

JsonValue: TypeAlias = "bool | int | float | str | list[JsonValue] | Mapping[str, JsonValue] | None"


@dataclass(frozen=True)
class State:
    """One consensus state sample of an agent."""

    role: Role
    zeta: tuple[float, ...]
    """The agent's consensus vector ζ_i (leader: its measured v = ζ_0); 1..16 entries."""
    hops_to_leader: int | None
    """Hops on the current topology to the leader (leader: 0); ``None``: no path."""
    altitude_m: float
    """Measured altitude above home [m; up-positive] (monitoring)."""
    vz_mps: float
    """Measured vertical speed [m/s; up-positive] (monitoring)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "zeta", tuple(float(x) for x in self.zeta))


@dataclass(frozen=True)
class Telemetry:
    """Free-form monitoring telemetry: a JSON object (finite numbers only)."""

    fields: Mapping[str, JsonValue]

    def __post_init__(self) -> None:
        object.__setattr__(self, "fields", MappingProxyType(dict(self.fields)))


@dataclass(frozen=True)
class GainEvent:
    """An accepted or rejected gain update of an agent's learner: what the learner worker
    reports, the agent writes to its run log (:meth:`run_log_fields`) and publishes here."""

    accepted: bool
    reason: str
    """``"accepted"`` or why the candidate was rejected (``"late"``, ``"non_finite"``, ...)."""
    k_old: tuple[float, ...]
    """Gain in force before the update (row-major, flattened)."""
    k_new: tuple[float, ...] | None
    """Candidate gain (row-major); ``None`` when it could not be represented (non-finite)."""
    theta: tuple[float, ...]
    """Critic parameters θ behind the candidate (may be empty)."""
    p_diag: tuple[float, ...]
    """Diagonal of the critic's P (may be empty)."""
    compute_time_s: float | None = None
    """Learner wall time spent on the candidate [s], if measured."""
    t_s: float | None = None
    """When the agent decided [s, its loop clock].  Not on the wire (receivers have
    ``sent_at_s``); decoded events hold ``None``."""
    samples: int | None = None
    """Samples the learner had seen when it proposed the candidate.  Not on the wire."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "k_old", tuple(float(x) for x in self.k_old))
        if self.k_new is not None:
            object.__setattr__(self, "k_new", tuple(float(x) for x in self.k_new))
        object.__setattr__(self, "theta", tuple(float(x) for x in self.theta))
        object.__setattr__(self, "p_diag", tuple(float(x) for x in self.p_diag))

    def run_log_fields(self) -> dict[str, object]:
        """The run log's ``gain`` record, under the names and units run logs have always
        used (``old_K``, ``new_K``, ``diag_P``, ``elapsed_ms``), so that ``swarm report`` reads
        old and new run folders alike."""
        return {"t_s": self.t_s, "accepted": self.accepted, "reason": self.reason,
                "old_K": list(self.k_old),
                "new_K": [] if self.k_new is None else list(self.k_new),
                "theta": list(self.theta), "diag_P": list(self.p_diag),
                "elapsed_ms": None if self.compute_time_s is None
                else self.compute_time_s * 1e3, "samples": self.samples}


class CommandName(StrEnum):
    """Commands an agent accepts on its ``cmd`` key."""

    LAND = "land"


@dataclass(frozen=True)
class Command:
    """A command addressed to the agent whose ``cmd`` key carried it."""

    name: CommandName
    args: Mapping[str, JsonValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", MappingProxyType(dict(self.args)))


Body: TypeAlias = State | Telemetry | GainEvent | Command
B = TypeVar("B", bound=Body, covariant=True)


@dataclass(frozen=True)
class MessageType:
    """One row of :data:`MESSAGES`: a wire kind, the key channel that carries it, its typed
    body and the body's codec.  Adding a message type is a body dataclass, its two codec
    functions, a :class:`Kind` code, a :class:`~swarm_service.bus.keys.Channel` and one row."""

    kind: Kind
    channel: Channel
    body: type
    encode: Callable[[Body], bytes]
    """Body -> body bytes; raises :class:`PayloadError`."""
    decode: Callable[[bytes], Body]
    """Body bytes -> body; raises :class:`PayloadError` only."""


@dataclass(frozen=True)
class Message(Generic[B]):
    """A decoded envelope and its typed body."""

    kind: Kind
    sender: str
    seq: int
    sent_at_s: float
    """Sender's wall clock at publication [s]; informational only."""
    body: B


# --------------------------------------------------------------------------------- encoding


def kind_of(body: Body) -> Kind:
    """The :class:`Kind` that carries ``body``."""
    return _BY_BODY[type(body)].kind


def encode(body: Body, *, sender: str, seq: int, sent_at_s: float) -> bytes:
    """Encode one message.  Raises :class:`PayloadError` for a value that could not be decoded
    (non-finite numbers, oversize bodies or vectors) and :class:`InvalidNameError` for a bad
    sender name."""
    validate_name("sender", sender)
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= SEQ_MAX:
        raise PayloadError(PayloadReason.MALFORMED, f"seq must be an int in [0, 2^64), got {seq!r}")
    if not math.isfinite(sent_at_s):
        raise PayloadError(PayloadReason.NON_FINITE, f"sent_at_s is {sent_at_s!r}")
    row = _BY_BODY[type(body)]
    kind = row.kind
    payload_body = row.encode(body)
    name = sender.encode("ascii")
    header = _HEADER.pack(
        MAGIC, SCHEMA_VERSION, kind, len(name), 0, seq, float(sent_at_s), len(payload_body)
    )
    return header + name + payload_body


def _encode_state(s: Body) -> bytes:
    assert isinstance(s, State)
    q = len(s.zeta)
    if q == 0:
        raise PayloadError(PayloadReason.MALFORMED, "zeta is empty")
    if q > MAX_Q:
        raise PayloadError(PayloadReason.TOO_LARGE, f"zeta has {q} entries; at most {MAX_Q}")
    floats = (s.altitude_m, s.vz_mps, *s.zeta)
    if not all(math.isfinite(x) for x in floats):
        raise PayloadError(PayloadReason.NON_FINITE, f"state has a non-finite value: {floats}")
    hops = NO_PATH if s.hops_to_leader is None else s.hops_to_leader
    if s.hops_to_leader is not None and not 0 <= s.hops_to_leader < NO_PATH:
        raise PayloadError(
            PayloadReason.MALFORMED, f"hops_to_leader must be in [0, {NO_PATH - 1}] or None"
        )
    return _STATE_STRUCTS[q].pack(_ROLE_TO_WIRE[s.role], q, hops, *floats)


def _encode_json(obj: Mapping[str, object]) -> bytes:
    try:
        text = json.dumps(obj, allow_nan=False, separators=(",", ":"), default=_no_default)
    except ValueError as e:  # allow_nan=False raises ValueError on NaN/inf
        raise PayloadError(PayloadReason.NON_FINITE, str(e)) from None
    except TypeError as e:
        raise PayloadError(PayloadReason.MALFORMED, str(e)) from None
    data = text.encode("utf-8")
    if len(data) > MAX_BODY_BYTES:
        raise PayloadError(
            PayloadReason.TOO_LARGE, f"JSON body is {len(data)} bytes; at most {MAX_BODY_BYTES}"
        )
    return data


def _no_default(obj: object) -> object:
    if isinstance(obj, MappingProxyType):
        return dict(obj)
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _gain_to_json(g: GainEvent) -> dict[str, object]:
    """The wire form (t_s and samples stay local)."""
    for name, vec in (
        ("k_old", g.k_old),
        ("k_new", g.k_new),
        ("theta", g.theta),
        ("p_diag", g.p_diag),
    ):
        if vec is not None and len(vec) > MAX_VECTOR_LEN:
            raise PayloadError(
                PayloadReason.TOO_LARGE, f"{name} has {len(vec)} entries; at most {MAX_VECTOR_LEN}"
            )
    if len(g.reason) > MAX_TEXT_LEN:
        raise PayloadError(PayloadReason.TOO_LARGE, f"reason is over {MAX_TEXT_LEN} characters")
    return {
        "accepted": g.accepted,
        "reason": g.reason,
        "k_old": list(g.k_old),
        "k_new": None if g.k_new is None else list(g.k_new),
        "theta": list(g.theta),
        "p_diag": list(g.p_diag),
        "compute_time_s": g.compute_time_s,
    }


# --------------------------------------------------------------------------------- decoding


def decode(data: bytes | bytearray | memoryview, expect: Kind | None = None) -> Message[Body]:
    """Decode one payload; ``expect`` refuses any other kind (``wrong_kind``).

    Raises only :class:`PayloadError`, whatever ``data`` holds.
    """
    try:
        return _decode(data, expect)
    except PayloadError:
        raise
    except Exception as e:  # a bug in a rule above must still not escape as another type
        raise PayloadError(PayloadReason.MALFORMED, f"undecodable ({type(e).__name__})") from e


def decode_state(data: bytes | bytearray | memoryview) -> Message[State]:
    """Decode a payload that must be a state sample."""
    msg = decode(data, Kind.STATE)
    assert isinstance(msg.body, State)
    return cast("Message[State]", msg)


def _decode(data: bytes | bytearray | memoryview, expect: Kind | None) -> Message[Body]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise PayloadError(PayloadReason.MALFORMED, f"not bytes: {type(data).__name__}")
    buf = bytes(data)
    n = len(buf)
    if n > MAX_PAYLOAD_BYTES:
        raise PayloadError(
            PayloadReason.TOO_LARGE, f"payload is {n} bytes; at most {MAX_PAYLOAD_BYTES}"
        )
    if n < HEADER_SIZE:
        raise PayloadError(PayloadReason.MALFORMED, f"truncated: {n} bytes < header {HEADER_SIZE}")
    magic, version, kind_code, sender_len, flags, seq, sent_at_s, body_len = _HEADER.unpack_from(
        buf
    )
    if magic != MAGIC:
        raise PayloadError(PayloadReason.MALFORMED, f"bad magic {magic!r}")
    if version != SCHEMA_VERSION:
        raise PayloadError(
            PayloadReason.BAD_VERSION, f"schema version {version}, expected {SCHEMA_VERSION}"
        )
    try:
        kind = Kind(kind_code)
    except ValueError:
        raise PayloadError(PayloadReason.WRONG_KIND, f"unknown kind code {kind_code}") from None
    if expect is not None and kind is not expect:
        raise PayloadError(PayloadReason.WRONG_KIND, f"{kind.name} where {expect.name} expected")
    if flags != 0:
        raise PayloadError(PayloadReason.MALFORMED, f"reserved flags set: {flags:#04x}")
    if body_len > MAX_BODY_BYTES:
        raise PayloadError(
            PayloadReason.TOO_LARGE, f"body_len {body_len}; at most {MAX_BODY_BYTES}"
        )
    if not 1 <= sender_len <= MAX_NAME_LEN:
        raise PayloadError(PayloadReason.MALFORMED, f"sender_len {sender_len}")
    if n != HEADER_SIZE + sender_len + body_len:
        raise PayloadError(
            PayloadReason.MALFORMED,
            f"length {n} != header {HEADER_SIZE} + sender {sender_len} + body {body_len}",
        )
    try:
        raw_sender = buf[HEADER_SIZE : HEADER_SIZE + sender_len].decode("ascii")
        sender = validate_name("sender", raw_sender)
    except (UnicodeDecodeError, InvalidNameError) as e:
        raise PayloadError(PayloadReason.MALFORMED, f"bad sender id: {e}") from None
    if not math.isfinite(sent_at_s):
        raise PayloadError(PayloadReason.NON_FINITE, f"sent_at_s is {sent_at_s!r}")
    body = BY_KIND[kind].decode(buf[HEADER_SIZE + sender_len :])
    return Message(kind=kind, sender=sender, seq=seq, sent_at_s=sent_at_s, body=body)


def _decode_state(b: bytes) -> Body:
    if len(b) < _STATE_FIXED.size:
        raise PayloadError(PayloadReason.MALFORMED, f"state body is {len(b)} bytes")
    role_code, q, hops, _, _ = _STATE_FIXED.unpack_from(b)
    if q > MAX_Q:
        raise PayloadError(PayloadReason.TOO_LARGE, f"q = {q}; at most {MAX_Q}")
    if q == 0:
        raise PayloadError(PayloadReason.MALFORMED, "q = 0")
    st = _STATE_STRUCTS[q]
    if len(b) != st.size:
        raise PayloadError(
            PayloadReason.MALFORMED, f"state body is {len(b)} bytes; q = {q} needs {st.size}"
        )
    role = _WIRE_TO_ROLE.get(role_code)
    if role is None:
        raise PayloadError(PayloadReason.MALFORMED, f"unknown role code {role_code}")
    values = st.unpack(b)
    floats = values[3:]
    if not all(math.isfinite(x) for x in floats):
        raise PayloadError(PayloadReason.NON_FINITE, "state carries NaN or infinity")
    return State(
        role=role,
        zeta=floats[2:],
        hops_to_leader=None if hops == NO_PATH else hops,
        altitude_m=floats[0],
        vz_mps=floats[1],
    )


class _NonFinite(ValueError):
    pass


def _reject_constant(name: str) -> float:
    raise _NonFinite(f"JSON constant {name}")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise _NonFinite(f"JSON number {text[:40]} overflows to {x}")
    return x


def _decode_json(b: bytes) -> dict[str, JsonValue]:
    try:
        obj = json.loads(
            b.decode("utf-8"), parse_constant=_reject_constant, parse_float=_finite_float
        )
    except _NonFinite as e:
        raise PayloadError(PayloadReason.NON_FINITE, str(e)) from None
    except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError, int digits
        raise PayloadError(PayloadReason.MALFORMED, f"bad JSON body: {str(e)[:120]}") from None
    if not isinstance(obj, dict):
        raise PayloadError(PayloadReason.MALFORMED, f"JSON body is a {type(obj).__name__}")
    _check_json_tree(obj, 0)
    return obj


def _check_json_tree(obj: JsonValue, depth: int) -> None:
    """Bound the nesting depth and refuse strings that cannot be re-encoded as UTF-8 (Python's
    JSON parser accepts lone surrogates such as ``"\\ud800"``; printing one later would raise
    in the monitor)."""
    if depth > MAX_JSON_DEPTH:
        raise PayloadError(PayloadReason.MALFORMED, f"JSON nested deeper than {MAX_JSON_DEPTH}")
    if isinstance(obj, str):
        _check_text(obj)
    elif isinstance(obj, list):
        for v in obj:
            _check_json_tree(v, depth + 1)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_text(k)
            _check_json_tree(v, depth + 1)


def _check_text(text: str) -> None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise PayloadError(PayloadReason.MALFORMED, "JSON string with a lone surrogate") from None


def _float_vector(
    obj: Mapping[str, JsonValue], key: str, *, nullable: bool = False
) -> tuple[float, ...] | None:
    v = obj.get(key)
    if v is None and nullable and key in obj:
        return None
    if not isinstance(v, list):
        raise PayloadError(PayloadReason.MALFORMED, f"gain event {key!r} must be a list")
    if len(v) > MAX_VECTOR_LEN:
        raise PayloadError(PayloadReason.TOO_LARGE, f"gain event {key!r} has {len(v)} entries")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise PayloadError(PayloadReason.MALFORMED, f"gain event {key!r} must hold numbers")
    out = tuple(float(x) for x in v)  # type: ignore[arg-type]
    if not all(math.isfinite(x) for x in out):  # huge ints overflow float()
        raise PayloadError(PayloadReason.NON_FINITE, f"gain event {key!r} is not finite")
    return out


_GAIN_KEYS = frozenset(
    {"accepted", "reason", "k_old", "k_new", "theta", "p_diag", "compute_time_s"}
)


def _gain_from_json(obj: dict[str, JsonValue]) -> GainEvent:
    if set(obj) != _GAIN_KEYS:
        raise PayloadError(
            PayloadReason.MALFORMED, f"gain event keys {sorted(obj)} != {sorted(_GAIN_KEYS)}"
        )
    accepted, reason, ct = obj["accepted"], obj["reason"], obj["compute_time_s"]
    if not isinstance(accepted, bool):
        raise PayloadError(PayloadReason.MALFORMED, "gain event 'accepted' must be a bool")
    if not isinstance(reason, str) or len(reason) > MAX_TEXT_LEN:
        raise PayloadError(PayloadReason.MALFORMED, "gain event 'reason' must be a short string")
    if ct is not None and (isinstance(ct, bool) or not isinstance(ct, int | float)):
        raise PayloadError(PayloadReason.MALFORMED, "gain event 'compute_time_s' must be a number")
    if ct is not None and not math.isfinite(float(ct)):
        raise PayloadError(PayloadReason.NON_FINITE, "gain event 'compute_time_s' is not finite")
    k_old = _float_vector(obj, "k_old")
    theta = _float_vector(obj, "theta")
    p_diag = _float_vector(obj, "p_diag")
    assert k_old is not None and theta is not None and p_diag is not None
    return GainEvent(
        accepted=accepted,
        reason=reason,
        k_old=k_old,
        k_new=_float_vector(obj, "k_new", nullable=True),
        theta=theta,
        p_diag=p_diag,
        compute_time_s=None if ct is None else float(ct),
    )


def _command_from_json(obj: dict[str, JsonValue]) -> Command:
    if set(obj) != {"command", "args"}:
        raise PayloadError(PayloadReason.MALFORMED, f"command keys {sorted(obj)}")
    name, args = obj["command"], obj["args"]
    if not isinstance(args, dict):
        raise PayloadError(PayloadReason.MALFORMED, "command 'args' must be an object")
    if not isinstance(name, str):
        raise PayloadError(PayloadReason.MALFORMED, "command name must be a string")
    try:
        cmd = CommandName(name)
    except ValueError:
        raise PayloadError(PayloadReason.MALFORMED, f"unknown command {str(name)[:40]!r}") from None
    return Command(name=cmd, args=args)


def _encode_telemetry(t: Body) -> bytes:
    assert isinstance(t, Telemetry)
    return _encode_json(dict(t.fields))


def _encode_gain(g: Body) -> bytes:
    assert isinstance(g, GainEvent)
    return _encode_json(_gain_to_json(g))


def _encode_command(c: Body) -> bytes:
    assert isinstance(c, Command)
    return _encode_json({"command": c.name.value, "args": dict(c.args)})


MESSAGES: tuple[MessageType, ...] = (
    MessageType(Kind.STATE, Channel.STATE, State, _encode_state, _decode_state),
    MessageType(Kind.TELEMETRY, Channel.TELEMETRY, Telemetry, _encode_telemetry,
                lambda b: Telemetry(_decode_json(b))),
    MessageType(Kind.GAIN, Channel.GAIN, GainEvent, _encode_gain,
                lambda b: _gain_from_json(_decode_json(b))),
    MessageType(Kind.COMMAND, Channel.CMD, Command, _encode_command,
                lambda b: _command_from_json(_decode_json(b))),
)
"""Every message type of the bus: kind, channel, body and codec on one row."""
BY_KIND: Mapping[Kind, MessageType] = MappingProxyType({m.kind: m for m in MESSAGES})
BY_CHANNEL: Mapping[str, MessageType] = MappingProxyType(
    {m.channel.value: m for m in MESSAGES})
_BY_BODY: Mapping[type, MessageType] = MappingProxyType({m.body: m for m in MESSAGES})


__all__ = [
    "BY_CHANNEL",
    "BY_KIND",
    "HEADER_SIZE",
    "MAGIC",
    "MAX_BODY_BYTES",
    "MAX_PAYLOAD_BYTES",
    "MAX_Q",
    "MESSAGES",
    "SCHEMA_VERSION",
    "Body",
    "Command",
    "CommandName",
    "GainEvent",
    "Kind",
    "Message",
    "MessageType",
    "PayloadError",
    "PayloadReason",
    "Role",
    "State",
    "Telemetry",
    "decode",
    "decode_state",
    "encode",
    "kind_of",
]
