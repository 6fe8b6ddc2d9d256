"""Key expressions of one swarm, and the names that go into them.

Every key lives under one swarm prefix::

    swarm/<swarm>/<agent>/state        consensus state samples (hot path)
    swarm/<swarm>/<agent>/telemetry    monitoring telemetry (JSON body)
    swarm/<swarm>/<agent>/gain         gain-update events (JSON body)
    swarm/<swarm>/<agent>/cmd          commands *to* <agent> (e.g. land)
    swarm/<swarm>/<agent>/alive        liveliness token of <agent>

For ``state``, ``telemetry`` and ``gain`` the ``<agent>`` segment names the *sender*, and a
receiver drops a payload whose envelope names another sender.  For ``cmd`` it names the
*target*.  Names are restricted to a safe charset so that no name can smuggle a key-expression
operator (``*``, ``**``, ``$*``), a separator (``/``) or a selector (``?``, ``#``) into a key.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

from swarm_service.errors import SwarmError

ROOT = "swarm"
MAX_NAME_LEN = 32
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class InvalidNameError(SwarmError, ValueError):
    """A swarm or agent name is not usable in a key expression; the message says why."""


class Channel(StrEnum):
    """The last key segment: what a key carries."""

    STATE = "state"
    TELEMETRY = "telemetry"
    GAIN = "gain"
    CMD = "cmd"


ALIVE_SEGMENT = "alive"


def validate_name(what: str, name: object) -> str:
    """Return ``name`` if it is a valid swarm/agent name, else raise :class:`InvalidNameError`.

    Valid: 1..32 characters from ``[A-Za-z0-9_.-]``, starting with a letter or digit.
    ``what`` ("swarm", "agent", ...) is used in the message.
    """
    if not isinstance(name, str):
        raise InvalidNameError(f"{what} name must be a string, got {type(name).__name__}")
    if not name:
        raise InvalidNameError(f"{what} name is empty")
    if len(name) > MAX_NAME_LEN:
        raise InvalidNameError(
            f"{what} name {name[:40]!r}... is {len(name)} characters long; at most {MAX_NAME_LEN}"
        )
    if _NAME_RE.fullmatch(name) is None:
        bad = sorted({c for c in name if not (c.isascii() and (c.isalnum() or c in "_.-"))})
        if bad:
            detail = "contains " + ", ".join(repr(c) for c in bad)
        else:
            detail = "must start with a letter or digit"
        raise InvalidNameError(
            f"{what} name {name!r} {detail}; allowed: letters, digits, '_', '.', '-'"
        )
    return name


@dataclass(frozen=True)
class SwarmKeys:
    """Key expressions of one swarm.  ``SwarmKeys("alpha").key("f1", Channel.STATE)``."""

    swarm: str

    def __post_init__(self) -> None:
        validate_name("swarm", self.swarm)

    @property
    def prefix(self) -> str:
        """``swarm/<swarm>``."""
        return f"{ROOT}/{self.swarm}"

    def key(self, agent: str, channel: Channel | str) -> str:
        """``swarm/<swarm>/<agent>/<channel>`` for one agent."""
        validate_name("agent", agent)
        return f"{self.prefix}/{agent}/{Channel(channel).value}"

    def alive(self, agent: str) -> str:
        """Liveliness token key of one agent: ``swarm/<swarm>/<agent>/alive``."""
        validate_name("agent", agent)
        return f"{self.prefix}/{agent}/{ALIVE_SEGMENT}"

    def all_of(self, channel: Channel | str) -> str:
        """Wildcard over every agent: ``swarm/<swarm>/*/<channel>``."""
        return f"{self.prefix}/*/{Channel(channel).value}"

    def all_alive(self) -> str:
        """Wildcard over every agent's liveliness token: ``swarm/<swarm>/*/alive``."""
        return f"{self.prefix}/*/{ALIVE_SEGMENT}"

    def parse(self, key: str) -> tuple[str, str] | None:
        """Split a concrete key of this swarm into ``(agent, last_segment)``.

        Returns ``None`` for a key outside this swarm, of the wrong depth, or with an agent
        segment that is not a valid name.  ``last_segment`` is a :class:`Channel` value or
        ``"alive"``; it is not checked here.
        """
        parts = key.split("/")
        if len(parts) != 4 or parts[0] != ROOT or parts[1] != self.swarm:
            return None
        agent, last = parts[2], parts[3]
        try:
            validate_name("agent", agent)
        except InvalidNameError:
            return None
        return agent, last
