"""Zenoh adapter: key expressions, versioned payload codec with validation, session config
(peer / client / router, TLS, user/password, ACL), liveliness, and the agent-facing bus.

Importing this package does not import zenoh; opening a bus or a session does.
"""

from swarm_service.bus.bus import (
    AgentBus,
    BusCounters,
    DropReason,
    Inbox,
    MembershipEvent,
    SwarmWatcher,
)
from swarm_service.bus.codec import (
    Command,
    CommandName,
    GainEvent,
    Kind,
    Message,
    PayloadError,
    PayloadReason,
    Role,
    State,
    Telemetry,
    decode,
    encode,
)
from swarm_service.bus.keys import Channel, InvalidNameError, SwarmKeys, validate_name
from swarm_service.bus.session import (
    BusConfig,
    BusError,
    Endpoint,
    Mode,
    Protocol,
    TlsConfig,
    UserPasswordAuth,
    agent_acl,
    open_session,
    parse_endpoint,
    parse_endpoints,
)

__all__ = [
    "AgentBus",
    "BusConfig",
    "BusCounters",
    "BusError",
    "Channel",
    "Command",
    "CommandName",
    "DropReason",
    "Endpoint",
    "GainEvent",
    "Inbox",
    "InvalidNameError",
    "Kind",
    "MembershipEvent",
    "Message",
    "Mode",
    "PayloadError",
    "PayloadReason",
    "Protocol",
    "Role",
    "State",
    "SwarmKeys",
    "SwarmWatcher",
    "Telemetry",
    "TlsConfig",
    "UserPasswordAuth",
    "agent_acl",
    "decode",
    "encode",
    "open_session",
    "parse_endpoint",
    "parse_endpoints",
    "validate_name",
]
