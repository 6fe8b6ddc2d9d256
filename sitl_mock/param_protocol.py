"""MAVLink's parameter protocol as ArduPilot answers it (GCS_Param.cpp).

PARAM_REQUEST_LIST → every parameter in index order; PARAM_REQUEST_READ by index or by name
(an alias name is answered under that name, index 65535); PARAM_SET of a known name sets it and
the new value goes to every link, an alias also being confirmed under its own name to the link
that used it. Unknown names and NaN/inf values get no answer at all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.params import (
    PARAM_ALIASES,
    PARAM_DEFS,
    PARAM_INDEX,
    ParamError,
    ParamStore,
    param_known,
)


@dataclass
class Reply:
    """PARAM_VALUEs answering one message: first ``to_all`` (every link), then ``to_link``
    (the link it came on)."""

    to_all: list[Any] = field(default_factory=list)
    to_link: list[Any] = field(default_factory=list)


class ParamProtocol:
    """The PARAM_* messages of one vehicle: what each one changes and which PARAM_VALUEs answer
    it.

    Separate from the endpoint because it is one protocol with its own rules (indices, aliases,
    silence on unknown names) and no wire of its own: it returns the replies and the endpoint
    sends them, so it can be checked without a link."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params

    def value(self, index: int) -> Any:
        """PARAM_VALUE of the parameter at ``index``."""
        d = PARAM_DEFS[index]
        return apm.MAVLink_param_value_message(
            d.name.encode(),
            float(self.params.get(d.name)),
            int(d.ptype),
            len(PARAM_DEFS),
            index,
        )

    def alias_value(self, name: str) -> Any:
        """PARAM_VALUE under an alias name (SYSID_THISMAV, PSC_D_ACC_P...), in the alias's
        units. It is not one of the listed parameters, so its index is 65535 (MAVLink's
        "no index"): a client that asked for it by name gets its answer under that name."""
        d = PARAM_DEFS[PARAM_INDEX[PARAM_ALIASES[name].primary]]
        return apm.MAVLink_param_value_message(
            name.encode(),
            float(self.params.get(name)),
            int(d.ptype),
            len(PARAM_DEFS),
            65535,
        )

    def handle(self, msg: Any) -> Reply:
        """Act on one PARAM_REQUEST_LIST, PARAM_REQUEST_READ or PARAM_SET addressed to us."""
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            return Reply(to_link=[self.value(i) for i in range(len(PARAM_DEFS))])
        if mtype == "PARAM_REQUEST_READ":
            return Reply(to_link=self._read(msg.param_index, param_name(msg.param_id)))
        return self._set(param_name(msg.param_id), msg.param_value)

    def _read(self, index: int, name: str) -> list[Any]:
        if index >= 0:
            return [self.value(index)] if index < len(PARAM_DEFS) else []
        if name in PARAM_INDEX:
            return [self.value(PARAM_INDEX[name])]
        if name in PARAM_ALIASES:
            return [self.alias_value(name)]
        return []

    def _set(self, name: str, value: Any) -> Reply:
        if not param_known(name):
            return Reply()  # ArduPilot stays silent about unknown parameters
        try:
            self.params.set(name, float(value))
        except ParamError:
            return Reply()  # NaN/inf: ignored, like ArduPilot
        primary = PARAM_ALIASES[name].primary if name in PARAM_ALIASES else name
        reply = Reply(to_all=[self.value(PARAM_INDEX[primary])])
        if name != primary:
            reply.to_link.append(self.alias_value(name))
        return reply


def param_name(raw: Any) -> str:
    """A param_id as text (NUL-terminated ASCII on the wire)."""
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()
