"""Zenoh session configuration: a typed :class:`BusConfig` -> ``zenoh.Config``, and a context
manager that opens a session and always closes it.

The translation is split in two: :func:`config_entries` is a pure function from a
:class:`BusConfig` to ``{zenoh config path: JSON value}`` (unit-tested without zenoh), and
:func:`to_zenoh_config` is the thin shell that inserts them into a ``zenoh.Config``.  zenoh is
imported only inside functions that need it, so importing this module loads nothing.

Zenoh 1.x config paths used (checked against eclipse-zenoh 1.10.2's default config tree):

- ``mode``: ``"peer"`` | ``"client"`` | ``"router"``
- ``connect/endpoints``, ``listen/endpoints``: lists of ``<proto>/<host>:<port>``
- ``scouting/multicast/enabled``: we default to ``false`` (explicit endpoints; a peer found by
  multicast would bypass any ACL); ``scouting/gossip/enabled`` stays on so that peers that
  connect to one listener find each other (a peer_to_peer peer does *not* forward data between
  two other peers: every peer must listen for the gossip mesh to form)
- ``transport/link/tx/lease`` [ms] and ``transport/link/tx/keep_alive`` (keep-alives per lease)
- ``connect/retry/{period_init_ms, period_max_ms, period_increase_factor}`` (reconnecting)
- ``transport/link/tls/{root_ca_certificate, listen_certificate, listen_private_key,
  connect_certificate, connect_private_key, enable_mtls, verify_name_on_connect}``
- ``transport/auth/usrpwd/{user, password, dictionary_file}``
- ``access_control`` (the whole ACL object: enabled, default_permission, rules, subjects,
  policies)
"""

from __future__ import annotations

import ipaddress
import json
import re
import stat
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarm_service.errors import ConfigError, SwarmError

if TYPE_CHECKING:
    import zenoh


class BusError(SwarmError, RuntimeError):
    """Zenoh refused an operation (open, declare, publish); the message names it."""


class Mode(StrEnum):
    """Zenoh node mode."""

    PEER = "peer"
    CLIENT = "client"
    ROUTER = "router"


class Protocol(StrEnum):
    """Link protocols we accept in endpoints."""

    TCP = "tcp"
    UDP = "udp"
    TLS = "tls"
    QUIC = "quic"


_HOSTNAME_RE = re.compile(r"(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                          r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")  # fmt: skip


@dataclass(frozen=True)
class Endpoint:
    """A zenoh locator ``<protocol>/<host>:<port>``; ``host`` is an IPv4/IPv6 address or a DNS
    name, ``port`` 0 means "any free port" (listen only)."""

    protocol: Protocol
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.protocol.value}/{host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``tcp/127.0.0.1:7447``, ``tls/host:7447``, ``udp/[::1]:7447``, ``quic/...``.

    Raises :class:`ConfigError` naming what is wrong.
    """
    if not isinstance(text, str):
        raise ConfigError(f"endpoint must be a string, got {type(text).__name__}")
    proto, sep, address = text.partition("/")
    if not sep:
        raise ConfigError(f"endpoint {text!r}: expected <protocol>/<host>:<port>")
    try:
        protocol = Protocol(proto)
    except ValueError:
        allowed = ", ".join(p.value for p in Protocol)
        raise ConfigError(
            f"endpoint {text!r}: protocol {proto!r} is not one of {allowed}"
        ) from None
    if any(c in address for c in "?#/ "):
        raise ConfigError(f"endpoint {text!r}: unexpected '?', '#', '/' or space in address")
    if address.startswith("["):
        host, sep, rest = address[1:].partition("]")
        if not sep or not rest.startswith(":"):
            raise ConfigError(f"endpoint {text!r}: IPv6 address must be written [addr]:port")
        port_text = rest[1:]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ConfigError(f"endpoint {text!r}: {host!r} is not an IPv6 address") from None
    else:
        host, sep, port_text = address.rpartition(":")
        if not sep or not host:
            raise ConfigError(f"endpoint {text!r}: expected <host>:<port> after the protocol")
        if _HOSTNAME_RE.fullmatch(host) is None:
            raise ConfigError(f"endpoint {text!r}: {host!r} is not a valid host name or address")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ConfigError(f"endpoint {text!r}: port {port_text!r} is not in 0..65535")
    return Endpoint(protocol, host, int(port_text))


def parse_endpoints(texts: Iterable[str]) -> tuple[Endpoint, ...]:
    """Parse several endpoints (e.g. repeated ``--zenoh-connect`` flags)."""
    return tuple(parse_endpoint(t) for t in texts)


@dataclass(frozen=True)
class TlsConfig:
    """TLS for ``tls/`` (and ``quic/``) links.  One certificate/key pair per agent serves both
    for listening and, with mTLS, for connecting."""

    root_ca_path: Path
    """CA that signed every peer's certificate [PEM]."""
    certificate_path: Path | None = None
    """This node's certificate [PEM]; required to listen on TLS or with mTLS."""
    private_key_path: Path | None = None
    """This node's private key [PEM]; required with ``certificate_path``."""
    mtls: bool = False
    """Require and present client certificates (mutual TLS)."""
    verify_name_on_connect: bool = True
    """Check the listener's certificate name against the host we connect to."""


@dataclass(frozen=True)
class UserPasswordAuth:
    """Zenoh user/password authentication.  The password is read from a file, never taken from
    the command line; the file must not be readable by group or others."""

    user: str
    password_file: Path
    dictionary_file: Path | None = None
    """``user:password`` lines of everyone allowed to connect *to* this node; without it this
    node authenticates itself to others but accepts unauthenticated incoming links."""


@dataclass(frozen=True)
class BusConfig:
    """How one process joins the swarm's zenoh network."""

    mode: Mode = Mode.PEER
    connect: tuple[Endpoint, ...] = ()
    listen: tuple[Endpoint, ...] | None = None
    """``None``: the mode's default -- peer: ``tcp/127.0.0.1:0`` (loopback, any free port, so
    local peers can mesh via gossip), client: none.  ``()``: no listener.  A router must name
    its listen endpoints."""
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    lease_s: float | None = None
    """Link lease [s]: a silent peer is declared gone (liveliness DELETE) after this; zenoh's
    default is 10 s."""
    keep_alive_per_lease: int | None = None
    """Keep-alive messages per lease (zenoh default 4)."""
    reconnect_max_s: float | None = None
    """Longest wait between attempts to reach a lost connect endpoint (a router) [s]; zenoh's
    default backs off 1 s, 2 s, 4 s.  1 s rejoins within a second of a link coming back."""
    tls: TlsConfig | None = None
    auth: UserPasswordAuth | None = None
    access_control: Mapping[str, Any] | None = field(default=None, hash=False)
    """A zenoh ``access_control`` object (see :func:`agent_acl`); requires multicast off."""

    def __post_init__(self) -> None:
        validate_bus_config(self)

    def effective_listen(self) -> tuple[Endpoint, ...]:
        """The listen endpoints after applying the mode default."""
        if self.listen is not None:
            return self.listen
        if self.mode is Mode.PEER:
            return (Endpoint(Protocol.TCP, "127.0.0.1", 0),)
        return ()


def _check_mode(cfg: BusConfig) -> str | None:
    if not isinstance(cfg.mode, Mode):
        return f"bus mode must be one of peer, client, router, got {cfg.mode!r}"
    return None


def _check_endpoint_types(cfg: BusConfig) -> str | None:
    # Endpoints are parsed once, at the edge; a string here would be sniffed later.
    for name in ("connect", "listen"):
        eps = getattr(cfg, name)
        if eps is None:
            continue
        if not isinstance(eps, tuple) or not all(isinstance(e, Endpoint) for e in eps):
            return f"bus {name} must be a tuple of Endpoint (use parse_endpoints)"
    return None


def _check_connect_ports(cfg: BusConfig) -> str | None:
    for ep in cfg.connect:
        if ep.port == 0:
            return f"bus connect endpoint {ep}: port 0 is only valid for listening"
    return None


def _check_mode_endpoints(cfg: BusConfig) -> str | None:
    """A client reaches the swarm only through a router it connects to; a router is only
    reachable on what it listens on."""
    if cfg.mode is Mode.CLIENT and not cfg.connect:
        return "bus mode client needs at least one connect endpoint (a router)"
    if cfg.mode is Mode.ROUTER and not cfg.effective_listen():
        return "bus mode router needs at least one listen endpoint"
    return None


_LINK_TIMING_BOUNDS: tuple[tuple[str, float, float, str], ...] = (
    ("lease_s", 0.1, 3600.0, " s"),
    ("reconnect_max_s", 0.1, 600.0, " s"),
    ("keep_alive_per_lease", 1, 100, ""),
)
"""(field, lowest, highest, unit) of the optional link timings; ``None`` keeps zenoh's."""


def _check_link_timing(cfg: BusConfig) -> str | None:
    for name, lo, hi, unit in _LINK_TIMING_BOUNDS:
        value = getattr(cfg, name)
        if value is not None and not lo <= value <= hi:
            return f"bus {name} must be in [{lo:g}, {hi:g}]{unit}, got {value!r}"
    return None


def _uses_tls(endpoints: Iterable[Endpoint]) -> bool:
    return any(e.protocol in (Protocol.TLS, Protocol.QUIC) for e in endpoints)


def _check_tls(cfg: BusConfig) -> str | None:
    """TLS settings are there when a link needs them, and a listener (or an mTLS client) has
    the certificate and key it must present."""
    if cfg.tls is None:
        if _uses_tls((*cfg.connect, *cfg.effective_listen())):
            return "bus endpoints use tls/quic but no [tls] settings are given"
        return None
    t = cfg.tls
    if (t.certificate_path is None) != (t.private_key_path is None):
        return "bus tls certificate_path and private_key_path go together"
    if (_uses_tls(cfg.effective_listen()) or t.mtls) and t.certificate_path is None:
        what = "mtls" if t.mtls else "listening on tls/quic"
        return f"bus tls: {what} needs certificate_path and private_key_path"
    return None


def _check_auth(cfg: BusConfig) -> str | None:
    if cfg.auth is not None and not cfg.auth.user:
        return "bus auth user is empty"
    return None


def _check_access_control(cfg: BusConfig) -> str | None:
    if cfg.access_control is None:
        return None
    if cfg.multicast_scouting:
        return ("bus access_control is set but multicast_scouting is on: a peer discovered by "
                "multicast would bypass the ACL; turn multicast scouting off")
    if not isinstance(cfg.access_control, Mapping):
        return "bus access_control must be a mapping (zenoh ACL object)"
    return None


_BUS_CONFIG_CHECKS: tuple[Callable[[BusConfig], str | None], ...] = (
    _check_mode,
    _check_endpoint_types,
    _check_connect_ports,
    _check_mode_endpoints,
    _check_link_timing,
    _check_tls,
    _check_auth,
    _check_access_control,
)
"""One check per field or concern, in the order the fields are reported: later checks may
rely on earlier ones (the endpoint checks on the mode and on endpoints being
:class:`Endpoint`)."""


def validate_bus_config(cfg: BusConfig) -> None:
    """Raise :class:`ConfigError` naming the first bad field of ``cfg``."""
    for check in _BUS_CONFIG_CHECKS:
        problem = check(cfg)
        if problem is not None:
            raise ConfigError(problem)


def check_private_file(path: Path, what: str) -> None:
    """Raise :class:`ConfigError` unless ``path`` is a regular file that group and others
    cannot access (as ssh does for private keys)."""
    try:
        st = path.stat()
    except OSError as e:
        raise ConfigError(f"{what} file {str(path)!r}: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{what} file {str(path)!r} is not a regular file")
    if st.st_mode & 0o077:
        raise ConfigError(
            f"{what} file {str(path)!r} is accessible by group/others "
            f"(mode {stat.S_IMODE(st.st_mode):03o}); chmod 600 it"
        )


def read_secret(path: Path, what: str = "password") -> str:
    """Read a one-line secret from ``path``; refuse a file readable by group or others."""
    check_private_file(path, what)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{what} file {str(path)!r}: {e}") from None
    secret = text.rstrip("\r\n")
    if not secret or "\n" in secret:
        raise ConfigError(f"{what} file {str(path)!r} must hold exactly one non-empty line")
    return secret


def _existing(path: Path, what: str) -> str:
    if not path.is_file():
        raise ConfigError(f"bus {what} {str(path)!r} does not exist or is not a file")
    return str(path.resolve())


def config_entries(cfg: BusConfig) -> dict[str, object]:
    """The zenoh config as ``{path: JSON value}``.  Reads the password file; pure otherwise."""
    out: dict[str, object] = {
        "mode": cfg.mode.value,
        "connect/endpoints": [str(e) for e in cfg.connect],
        "listen/endpoints": [str(e) for e in cfg.effective_listen()],
        "scouting/multicast/enabled": cfg.multicast_scouting,
        "scouting/gossip/enabled": cfg.gossip_scouting,
    }
    if cfg.lease_s is not None:
        lease_ms = round(cfg.lease_s * 1000.0)
        out["transport/link/tx/lease"] = lease_ms
        # A short lease means "detect a fade quickly"; recovering quickly needs the session
        # handshake to give up as quickly (its default of 10 s would hang on a link that
        # fades during the attempt) and the reconnect back-off to stay short.
        handshake_ms = max(1000, 2 * lease_ms)
        out["transport/unicast/open_timeout"] = handshake_ms
        out["transport/unicast/accept_timeout"] = handshake_ms
        out["connect/retry"] = {"period_init_ms": min(1000, lease_ms),
                                "period_max_ms": max(1000, 2 * lease_ms),
                                "period_increase_factor": 2}
    if cfg.keep_alive_per_lease is not None:
        out["transport/link/tx/keep_alive"] = cfg.keep_alive_per_lease
    if cfg.reconnect_max_s is not None:
        ms = round(cfg.reconnect_max_s * 1000.0)
        out["connect/retry"] = {"period_init_ms": min(1000, ms), "period_max_ms": ms,
                                "period_increase_factor": 2}  # fmt: skip
    if cfg.tls is not None:
        t = cfg.tls
        tls = "transport/link/tls/"
        out[tls + "root_ca_certificate"] = _existing(t.root_ca_path, "tls root_ca_path")
        if t.certificate_path is not None and t.private_key_path is not None:
            cert = _existing(t.certificate_path, "tls certificate_path")
            key = _existing(t.private_key_path, "tls private_key_path")
            out[tls + "listen_certificate"] = cert
            out[tls + "listen_private_key"] = key
            if t.mtls:
                out[tls + "connect_certificate"] = cert
                out[tls + "connect_private_key"] = key
        out[tls + "enable_mtls"] = t.mtls
        out[tls + "verify_name_on_connect"] = t.verify_name_on_connect
    if cfg.auth is not None:
        a = cfg.auth
        out["transport/auth/usrpwd/user"] = a.user
        out["transport/auth/usrpwd/password"] = read_secret(a.password_file)
        if a.dictionary_file is not None:
            check_private_file(a.dictionary_file, "user/password dictionary")
            out["transport/auth/usrpwd/dictionary_file"] = str(a.dictionary_file.resolve())
    if cfg.access_control is not None:
        out["access_control"] = dict(cfg.access_control)
    return out


def to_zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """Build a ``zenoh.Config`` from ``cfg`` (starting from zenoh's defaults)."""
    import zenoh

    zc = zenoh.Config()
    for path, value in config_entries(cfg).items():
        try:
            zc.insert_json5(path, json.dumps(value))
        except zenoh.ZError as e:
            raise ConfigError(f"zenoh refused config {path!r}: {e}") from None
    return zc


@contextmanager
def open_session(cfg: BusConfig) -> Iterator[zenoh.Session]:
    """Open a zenoh session for ``cfg`` and close it explicitly on exit, whatever happens
    (zenoh's callback threads would otherwise keep the process alive)."""
    import zenoh

    zc = to_zenoh_config(cfg)
    try:
        session = zenoh.open(zc)
    except zenoh.ZError as e:
        raise BusError(f"zenoh open failed ({cfg.mode.value}, connect "
                       f"{[str(c) for c in cfg.connect]}): {e}") from None  # fmt: skip
    try:
        yield session
    finally:
        session.close()


def agent_acl(
    swarm: str,
    agents: Iterable[str],
    operators: Iterable[str] = (),
    *,
    usernames: bool = True,
    cert_common_names: bool = False,
) -> dict[str, Any]:
    """A zenoh ``access_control`` object for one swarm where every agent (and operator) is
    identified by its name: as its zenoh *user name* (user/password auth, ``usernames``), as
    the common name of its TLS certificate (mutual TLS, ``cert_common_names``), or both at
    once (then a link must show both: zenoh ANDs the lists of one subject):

    - each agent may publish (``put``) and declare liveliness tokens only under its own
      ``swarm/<swarm>/<agent>/**``, and may subscribe to everything in the swarm;
    - each operator may publish ``cmd`` to every agent, subscribe to everything and declare its
      own liveliness token;
    - everything else is denied (``default_permission: deny``): a link that shows no known
      name (no password, no certificate of ours) may do nothing.

    Rules are applied on ingress of the node that loads the ACL (a router, or every peer).
    Subject ids: ``user-<name>``, ``cert-<name>`` or ``id-<name>`` (both).
    """
    if not (usernames or cert_common_names):
        raise ConfigError("agent_acl: name the identity to match (usernames and/or "
                          "cert_common_names)")
    from swarm_service.bus.keys import Channel, SwarmKeys, validate_name

    keys = SwarmKeys(swarm)
    agent_names = [validate_name("agent", a) for a in agents]
    operator_names = [validate_name("operator", o) for o in operators]
    everything = f"{keys.prefix}/**"
    rules: list[dict[str, Any]] = [
        {
            # What this node sends to anyone in the swarm: data, tokens, declarations.
            "id": "swarm-egress",
            "messages": ["put", "delete", "liveliness_token", "declare_subscriber",
                         "declare_liveliness_subscriber", "liveliness_query", "query", "reply"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [everything],
        },
        {
            # Everyone authenticated may subscribe to the whole swarm.
            "id": "swarm-subscribe",
            "messages": ["declare_subscriber", "declare_liveliness_subscriber",
                         "liveliness_query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [everything],
        },
    ]  # fmt: skip
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name in (*agent_names, *operator_names):
        writes = [f"{keys.prefix}/{name}/**"]
        if name in operator_names:
            writes.append(keys.all_of(Channel.CMD))
        rules.append(
            {
                "id": f"write-{name}",
                "messages": ["put", "delete", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": writes,
            }
        )
        prefix = "id" if usernames and cert_common_names else "user" if usernames else "cert"
        subject: dict[str, Any] = {"id": f"{prefix}-{name}"}
        if usernames:
            subject["usernames"] = [name]
        if cert_common_names:
            subject["cert_common_names"] = [name]
        subjects.append(subject)
        policies.append(
            {
                "id": f"policy-{name}",
                "rules": ["swarm-egress", "swarm-subscribe", f"write-{name}"],
                "subjects": [subject["id"]],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
