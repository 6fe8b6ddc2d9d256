"""Fixtures for bus tests: free loopback ports, peer configs, a fake monotonic clock and a raw
zenoh session for injecting hostile payloads."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Callable, Iterator

import pytest

from swarm_service.bus.session import BusConfig, Endpoint, Protocol


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback(port: int) -> Endpoint:
    return Endpoint(Protocol.TCP, "127.0.0.1", port)


class FakeClock:
    """A monotonic clock the test moves by hand (read from zenoh's threads, so a lock)."""

    def __init__(self, t: float = 1000.0) -> None:
        self._t = t
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt: float) -> None:
        with self._lock:
            self._t += dt


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def hub_port() -> int:
    return free_port()


@pytest.fixture
def peer_config(hub_port: int) -> Callable[..., BusConfig]:
    """``peer_config(hub=True)`` listens on the hub port; ``peer_config()`` listens on another
    free loopback port (so gossip can mesh the peers) and connects to the hub."""

    def make(hub: bool = False, **kw: object) -> BusConfig:
        if hub:
            return BusConfig(listen=(loopback(hub_port),), lease_s=1.0, **kw)  # type: ignore[arg-type]
        return BusConfig(
            listen=(loopback(free_port()),),
            connect=(loopback(hub_port),),
            lease_s=1.0,
            **kw,  # type: ignore[arg-type]
        )

    return make


@pytest.fixture
def raw_session(hub_port: int) -> Iterator[Callable[[str, bytes], None]]:
    """A plain zenoh peer that connects to the hub on its first use (so the hub, opened in the
    test body, is already listening); yields ``put(key, payload)``.  Before the first put on
    each key it waits for a matching subscriber, so nothing is lost to discovery."""
    import time

    import zenoh

    sessions: list[zenoh.Session] = []
    pubs: dict[str, zenoh.Publisher] = {}

    def session() -> zenoh.Session:
        if not sessions:
            zc = zenoh.Config()
            for k, v in {
                "mode": "peer",
                "scouting/multicast/enabled": False,
                "listen/endpoints": [],
                "connect/endpoints": [f"tcp/127.0.0.1:{hub_port}"],
            }.items():
                zc.insert_json5(k, json.dumps(v))
            sessions.append(zenoh.open(zc))
        return sessions[0]

    def put(key: str, payload: bytes) -> None:
        pub = pubs.get(key)
        if pub is None:
            # BLOCK, not zenoh's default DROP: a burst of hostile payloads (one of 70 kB) must
            # all reach the bus under test even on a loaded 2-core machine, or the per-reason
            # counts it is asked for cannot be exact.
            pub = session().declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 5.0
            while not pub.matching_status.matching:
                assert time.monotonic() < deadline, f"no subscriber matched {key}"
                time.sleep(0.01)
            pubs[key] = pub
        pub.put(payload)

    try:
        yield put
    finally:
        for s in sessions:
            s.close()
