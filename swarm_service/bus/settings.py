"""One process's Zenoh session settings from the swarm config: the one place that turns
``[zenoh]`` (and an agent's own ``zenoh_listen`` / ``zenoh_connect``) into a
:class:`~swarm_service.bus.BusConfig`, for an agent (``swarm agent``) and for the operator's
tools (``swarm monitor``, ``swarm land``).

``swarm router`` is not built here: a router is configured by its own zenoh json5 file
(:func:`swarm_service.bus.router.load_router_config`), as ``zenohd`` is.

Path values may hold ``{id}``: the agent's id, or ``operator`` for the operator's tools
(one certificate / password file per identity from one fleet file).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from swarm_service.bus.session import (
    BusConfig,
    Mode,
    TlsConfig,
    UserPasswordAuth,
    agent_acl,
    parse_endpoints,
)

if TYPE_CHECKING:
    from swarm_service.config import SwarmConfig, ZenohConfig

OPERATOR = "operator"
"""The zenoh user name (and ``{id}``) of the monitor and ``swarm land``."""


def _tls(z: ZenohConfig, identity: str) -> TlsConfig | None:
    ca = z.path(z.tls_root_ca, identity)
    if ca is None:
        return None
    cert, key = z.path(z.tls_cert, identity), z.path(z.tls_key, identity)
    return TlsConfig(Path(ca), Path(cert) if cert else None, Path(key) if key else None,
                     mtls=z.tls_mtls, verify_name_on_connect=z.tls_verify_name)


def agent_bus_config(cfg: SwarmConfig, agent_id: str) -> BusConfig:
    """Agent ``agent_id``'s session: mode, its endpoints (its own, else ``[zenoh]``'s), lease,
    reconnect back-off, user/password (its zenoh user is its id), TLS or mTLS, and the
    per-agent ACL."""
    z, me = cfg.zenoh, cfg.agent(agent_id)
    listen = me.zenoh_listen or z.listen
    connect = me.zenoh_connect or z.connect
    auth = None
    pw = z.path(z.user_password_file, me.id)
    if pw is not None:
        dictionary = z.path(z.user_password_dictionary, me.id)
        auth = UserPasswordAuth(me.id, Path(pw), Path(dictionary) if dictionary else None)
    acl = (agent_acl(cfg.name, [a.id for a in cfg.agents], z.acl_operators,
                     usernames=auth is not None, cert_common_names=z.tls_mtls)
           if z.acl else None)
    return BusConfig(mode=Mode(z.mode), connect=tuple(parse_endpoints(list(connect))),
                     listen=tuple(parse_endpoints(list(listen))) if listen else None,
                     multicast_scouting=z.multicast_scouting,
                     gossip_scouting=z.gossip_scouting, lease_s=z.lease_s,
                     reconnect_max_s=z.reconnect_max_s, auth=auth, tls=_tls(z, me.id),
                     access_control=acl)


def operator_bus_config(cfg: SwarmConfig | None, *, password_file: str | None = None,
                        connect: Sequence[str] | None = None) -> BusConfig:
    """The operator's session (user ``operator``): a peer, or a client when the swarm's are
    (it goes through the routers too); connects to every agent's listener and ``[zenoh]
    connect`` unless ``connect`` replaces them; multicast off.  The password file is
    ``password_file``, else ``zenoh.user_password_file`` when it is an ``{id}`` template.
    Without a config: a peer on ``connect`` only, no TLS."""
    mode, lease_s, tls = Mode.PEER, None, None
    endpoints: list[str] = []
    if cfg is not None:
        z = cfg.zenoh
        if password_file is None and z.user_password_file and "{id}" in z.user_password_file:
            password_file = z.path(z.user_password_file, OPERATOR)
        tls = _tls(z, OPERATOR)
        for a in cfg.agents:  # every agent's listener, then the shared connect list
            endpoints.extend(e for e in a.zenoh_listen if e not in endpoints)
        endpoints.extend(e for e in z.connect if e not in endpoints)
        lease_s = z.lease_s
        if z.mode == "client":
            mode = Mode.CLIENT
    if connect:
        endpoints = list(connect)  # explicit endpoints replace the config's
    auth = UserPasswordAuth(OPERATOR, Path(password_file)) if password_file else None
    return BusConfig(mode=mode, connect=tuple(parse_endpoints(endpoints)),
                     multicast_scouting=False, lease_s=lease_s, auth=auth, tls=tls)


def bus_config_for(cfg: SwarmConfig | None, identity: str, *,
                   password_file: str | None = None,
                   connect: Sequence[str] | None = None) -> BusConfig:
    """The session settings of the process that joins as ``identity``: an agent's id
    (:func:`agent_bus_config`; needs ``cfg``) or :data:`OPERATOR` (:func:`operator_bus_config`,
    which alone takes ``password_file`` and ``connect`` from its command line)."""
    if identity == OPERATOR:
        return operator_bus_config(cfg, password_file=password_file, connect=connect)
    if cfg is None or password_file is not None or connect is not None:
        raise ValueError("an agent's bus settings come from the swarm config only")
    return agent_bus_config(cfg, identity)
