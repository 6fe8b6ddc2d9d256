"""A Zenoh router through the Python bindings (no ``zenohd`` binary needed), with a
liveliness view of the agents connected to it.

:func:`router_config_entries` is the pure part (what we insert over the file's settings);
:func:`load_router_config` reads a zenohd-style json5 file (``zenoh.Config.from_file``, the
same files ``zenohd -c`` accepts) and applies them; :class:`RouterNode` opens the session and
tracks ``swarm/<swarm>/<agent>/alive`` tokens.  zenoh is imported only inside functions.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarm_service.bus.keys import ALIVE_SEGMENT, SwarmKeys
from swarm_service.bus.session import BusError, Endpoint, Protocol
from swarm_service.errors import ConfigError

if TYPE_CHECKING:
    import zenoh

DEFAULT_LISTEN = Endpoint(Protocol.TCP, "0.0.0.0", 7447)
"""zenohd's default port; IPv4 any-address (companion computers rarely route IPv6)."""


def router_config_entries(
    *, from_file: bool, listen: Sequence[Endpoint], lease_s: float | None
) -> dict[str, object]:
    """Settings forced over a router config: mode ``router`` always; ``--listen`` replaces the
    file's listen endpoints; without a file, multicast scouting is off and the default
    listener is :data:`DEFAULT_LISTEN`."""
    out: dict[str, object] = {"mode": "router"}
    if listen:
        out["listen/endpoints"] = [str(e) for e in listen]
    elif not from_file:
        out["listen/endpoints"] = [str(DEFAULT_LISTEN)]
    if not from_file:
        out["scouting/multicast/enabled"] = False
    if lease_s is not None:
        if not 0.1 <= lease_s <= 3600.0:
            raise ConfigError(f"--lease-s: expected a number in [0.1, 3600], found {lease_s}")
        out["transport/link/tx/lease"] = round(lease_s * 1000.0)
    for e in listen:
        if e.port == 0:
            raise ConfigError(f"--listen {e}: a router needs a fixed port for clients to reach")
    return out


def load_router_config(
    path: Path | None, listen: Sequence[Endpoint] = (), lease_s: float | None = None
) -> zenoh.Config:
    """A ``zenoh.Config`` for a router: ``path`` (json5, as for ``zenohd -c``) or zenoh's
    defaults, with :func:`router_config_entries` applied."""
    import zenoh

    if path is not None:
        if not path.is_file():
            raise ConfigError(f"router config {str(path)!r} does not exist or is not a file")
        try:
            zc = zenoh.Config.from_file(str(path))
        except zenoh.ZError as e:
            raise ConfigError(f"router config {str(path)!r}: {e}") from None
    else:
        zc = zenoh.Config()
    for key, value in router_config_entries(
        from_file=path is not None, listen=listen, lease_s=lease_s
    ).items():
        try:
            zc.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise ConfigError(f"zenoh refused router config {key!r}: {e}") from None
    if zc.get_json("scouting/multicast/enabled") == "true" and _acl_enabled(zc):
        raise ConfigError(
            f"router config {str(path)!r}: access_control is enabled but multicast scouting is "
            "on; a peer discovered by multicast would bypass the ACL"
        )
    return zc


def _acl_enabled(zc: zenoh.Config) -> bool:
    try:
        acl = json.loads(zc.get_json("access_control"))
    except (ValueError, TypeError):
        return False
    return isinstance(acl, dict) and acl.get("enabled") is True


def parse_alive_key(key: str) -> tuple[str, str] | None:
    """``swarm/<swarm>/<agent>/alive`` -> ``(swarm, agent)``; anything else ``None``."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "swarm" or parts[3] != ALIVE_SEGMENT:
        return None
    try:
        SwarmKeys(parts[1]).key(parts[2], "state")
    except (ConfigError, ValueError):
        return None
    return parts[1], parts[2]


@dataclass(frozen=True)
class AliveEvent:
    swarm: str
    agent: str
    joined: bool
    at_unix_s: float
    """Wall-clock time the router saw the token appear or go [s since the epoch]."""


class RouterNode:
    """A zenoh router session plus a liveliness view: ``with RouterNode(zc) as r:``.

    ``swarm`` limits the view to one swarm's tokens (default: every swarm).
    """

    def __init__(
        self, config: zenoh.Config, swarm: str | None = None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:  # fmt: skip
        self._config = config
        self._swarm = swarm
        self._wall = wall_clock
        self._lock = threading.Lock()
        self._alive: dict[tuple[str, str], float] = {}
        self._events: deque[AliveEvent] = deque(maxlen=1024)
        self._session: zenoh.Session | None = None
        self._keep: list[Any] = []
        self.ignored_keys = 0

    def __enter__(self) -> RouterNode:
        import zenoh

        try:
            session = zenoh.open(self._config)
        except zenoh.ZError as e:
            raise BusError(f"zenoh router open failed: {e}") from None
        self._session = session
        try:
            key = f"swarm/{self._swarm}/*/alive" if self._swarm else "swarm/*/*/alive"
            self._keep.append(
                session.liveliness().declare_subscriber(key, self._on_alive, history=True)
            )
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        session, self._session = self._session, None
        self._keep.clear()
        if session is not None:
            session.close()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        import zenoh

        try:
            parsed = parse_alive_key(str(sample.key_expr))
            if parsed is None:
                self.ignored_keys += 1
                return
            joined = sample.kind == zenoh.SampleKind.PUT
            now = self._wall()
            with self._lock:
                was = parsed in self._alive
                if joined and not was:
                    self._alive[parsed] = now
                elif not joined and was:
                    del self._alive[parsed]
                else:
                    return
                self._events.append(AliveEvent(parsed[0], parsed[1], joined, now))
        except Exception:  # never raise on zenoh's thread; counted
            self.ignored_keys += 1

    @property
    def zid(self) -> str:
        if self._session is None:
            raise BusError("router is not open")
        return str(self._session.info.zid())

    def listen_endpoints(self) -> list[str]:
        raw = self._config.get_json("listen/endpoints")
        try:
            value = json.loads(raw)
        except ValueError:
            return []
        if isinstance(value, dict):  # per-mode form {"router": [...], ...}
            value = value.get("router", [])
        return [str(v) for v in value] if isinstance(value, list) else []

    def take_events(self) -> list[AliveEvent]:
        with self._lock:
            out = list(self._events)
            self._events.clear()
        return out

    def alive(self) -> dict[tuple[str, str], float]:
        """``{(swarm, agent): since_unix_s}`` of the tokens present now."""
        with self._lock:
            return dict(self._alive)
