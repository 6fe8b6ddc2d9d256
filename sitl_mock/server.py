"""The network layer: one single-threaded ``selectors`` loop serving every instance.

Instance ``I`` listens on TCP ``base_port + 10·I``. Like ArduPilot's SITL SERIAL0
(AP_HAL_SITL/UARTDriver.cpp) it serves one client at a time: while a client is connected the
listening socket is not accepted from, so a second client's connection waits in the backlog
and is served as soon as the first one leaves. Optionally each instance also exchanges MAVLink
with UDP ``host:port + 10·I`` (ArduPilot's ``udpclient``).

Simulated time runs at ``speedup`` × the injected real clock. Physics and autopilot run on a
fixed step (``physics_hz``, 200 Hz by default), telemetry is scheduled in simulated time, so a
vehicle at speedup 10 sends ten times as many messages per wall second, exactly like SITL.
"""

from __future__ import annotations

import contextlib
import errno
import selectors
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sitl_mock.endpoint import Link, VehicleEndpoint
from sitl_mock.params import ParamError, ParamStore
from sitl_mock.signing import SigningSetupError, VehicleSigning, load_key_file
from sitl_mock.vehicle import Home, Vehicle

MAX_TCP_OUTBUF = 1 << 20
MAX_CATCHUP_S = 0.25
"""Most simulated time one loop iteration may catch up; beyond it the sim slips (counted)."""
PARAM_SAVE_PERIOD_S = 1.0


class MockError(Exception):
    """Base of sitl_mock's errors."""


class ConfigError(MockError, ValueError):
    """Bad server configuration (the CLI prints it as one line)."""


class PortInUseError(MockError, OSError):
    def __init__(self, port: int, reason: str) -> None:
        super().__init__(f"TCP port {port} is not available: {reason}")
        self.port = port


@dataclass(frozen=True)
class ServerConfig:
    instances: int = 1
    base_port: int = 5760
    sysid_base: int | None = None
    """None: MAV_SYSID = 1 + I unless the state dir says otherwise; set: it wins."""
    speedup: float = 1.0
    home: Home = field(default_factory=Home)
    udp_out: tuple[str, int] | None = None
    seed: int = 0
    state_dir: Path | None = None
    bind: str = "127.0.0.1"
    ready_delay_s: float | None = None
    physics_hz: float = 200.0
    param_overrides: tuple[tuple[int | None, str, float], ...] = ()
    """(instance or None for all, name, value) applied after loading saved parameters."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key file for every instance (the key itself is never held here)."""

    def validate(self) -> None:
        if not 1 <= self.instances <= 255:
            raise ConfigError(f"--instances must be 1..255, got {self.instances}")
        last_port = self.base_port + 10 * (self.instances - 1)
        if not self.base_port >= 1 or last_port > 65535:
            raise ConfigError(f"TCP ports {self.base_port}..{last_port} are outside 1..65535")
        sb = 1 if self.sysid_base is None else self.sysid_base
        if not sb >= 1 or sb + self.instances - 1 > 255:
            raise ConfigError(f"system ids {sb}..{sb + self.instances - 1} are outside 1..255")
        if not (self.speedup > 0 and self.speedup <= 1000):
            raise ConfigError(f"--speedup must be in (0, 1000], got {self.speedup}")
        if not 10.0 <= self.physics_hz <= 2000.0:
            raise ConfigError(f"physics rate must be 10..2000 Hz, got {self.physics_hz}")
        if self.ready_delay_s is not None and not 0.0 <= self.ready_delay_s <= 3600.0:
            raise ConfigError(f"--ready-delay must be 0..3600 s, got {self.ready_delay_s}")
        if self.udp_out is not None:
            _host, port = self.udp_out
            if not port >= 1 or port + 10 * (self.instances - 1) > 65535:
                raise ConfigError(f"--udp-out port {port} is outside 1..65535")
        for inst, _name, _value in self.param_overrides:
            if inst is not None and not 0 <= inst < self.instances:
                raise ConfigError(f"--param instance {inst} is outside 0..{self.instances - 1}")


@dataclass
class LoopStats:
    steps: int = 0
    iterations: int = 0
    slipped_s: float = 0.0
    """Simulated time skipped because the loop could not keep up."""
    max_lag_s: float = 0.0
    """Largest simulated-time backlog seen at the start of an iteration."""


class _TcpClient:
    def __init__(self, sock: socket.socket, inst: _Instance) -> None:
        self.sock = sock
        self.inst = inst
        self.outbuf = bytearray()
        self.link: Link | None = None
        self.dropped_bytes = 0


class _Instance:
    def __init__(self, index: int, endpoint: VehicleEndpoint, listen: socket.socket) -> None:
        self.index = index
        self.endpoint = endpoint
        self.listen = listen
        self.client: _TcpClient | None = None
        self.udp: socket.socket | None = None
        self.udp_link: Link | None = None

    @property
    def vehicle(self) -> Vehicle:
        return self.endpoint.vehicle


class Server:
    """All simulated vehicles of one process. Use as a context manager, then ``run``."""

    def __init__(self, cfg: ServerConfig, clock: Callable[[], float] = time.monotonic) -> None:
        cfg.validate()
        self.cfg = cfg
        self.clock = clock
        self.sel = selectors.DefaultSelector()
        self.instances: list[_Instance] = []
        self.stats = LoopStats()
        self.dt = 1.0 / cfg.physics_hz
        self.sim_time_s = 0.0
        self._last_save = 0.0
        self._open = False

    # ------------------------------------------------------------------ lifetime
    def __enter__(self) -> Server:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _make_store(self, i: int) -> ParamStore:
        cfg = self.cfg
        sysid = (1 if cfg.sysid_base is None else cfg.sysid_base) + i
        path = None if cfg.state_dir is None else cfg.state_dir / f"instance{i}" / "params.json"
        store = ParamStore(defaults={"MAV_SYSID": sysid}, path=path)
        store.load()
        if cfg.sysid_base is not None:
            store.set("MAV_SYSID", sysid)
        if cfg.ready_delay_s is not None:
            store.set("SIM_ARM_DELAY", cfg.ready_delay_s)
        for inst, name, value in cfg.param_overrides:
            if inst is None or inst == i:
                store.set(name, value)
        store.set("SIM_LINK_DROP_S", 0.0)
        return store

    def open(self) -> None:
        """Bind every port first (all or none), then build the vehicles."""
        cfg = self.cfg
        listens: list[socket.socket] = []
        try:
            for i in range(cfg.instances):
                port = cfg.base_port + 10 * i
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                listens.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind((cfg.bind, port))
                except OSError as e:
                    raise PortInUseError(port, e.strerror or str(e)) from None
                s.listen(5)
                s.setblocking(False)
            stores = [self._make_store(i) for i in range(cfg.instances)]
            signings = self._make_signing()
        except (OSError, ParamError, ConfigError):
            for s in listens:
                s.close()
            raise
        boot_unix_us = int(time.time() * 1e6)
        for i, (s, store) in enumerate(zip(listens, stores, strict=True)):
            vehicle = Vehicle(store, home=cfg.home, seed=cfg.seed, instance=i)
            ep = VehicleEndpoint(vehicle, i, cfg.seed, signing=signings[i])
            ep.boot_unix_us = boot_unix_us
            inst = _Instance(i, ep, s)
            self.sel.register(s, selectors.EVENT_READ, ("listen", inst))
            if cfg.udp_out is not None:
                host, port = cfg.udp_out
                u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                u.setblocking(False)
                u.connect((host, port + 10 * i))
                inst.udp = u
                inst.udp_link = ep.add_link(
                    f"udp:{host}:{port + 10 * i}", self._udp_writer(u), link_id=1
                )
                self.sel.register(u, selectors.EVENT_READ, ("udp", inst))
            self.instances.append(inst)
        self._open = True

    def close(self) -> None:
        """Close every socket and write every parameter store. Safe to call twice."""
        if not self._open:
            return
        self._open = False
        for inst in self.instances:
            if inst.client is not None:
                self._drop_client(inst.client, reregister=False)
            for s in (inst.listen, inst.udp):
                if s is not None:
                    with contextlib.suppress(KeyError, ValueError):
                        self.sel.unregister(s)
                    s.close()
            inst.vehicle.params.save()
            if inst.endpoint.signing is not None:
                inst.endpoint.signing.save()
        self.sel.close()

    def _make_signing(self) -> list[VehicleSigning | None]:
        cfg = self.cfg
        if cfg.signing_key_file is None:
            return [None] * cfg.instances
        try:
            key = load_key_file(cfg.signing_key_file)
            return [
                VehicleSigning(
                    key,
                    timestamp_path=None
                    if cfg.state_dir is None
                    else cfg.state_dir / f"instance{i}" / "signing_timestamp",
                )
                for i in range(cfg.instances)
            ]
        except SigningSetupError as e:
            raise ConfigError(str(e)) from None

    def signing_stats(self) -> list[dict[str, int]] | None:
        """Per instance: signing counters plus SETUP_SIGNING frames ignored (None: off)."""
        if self.cfg.signing_key_file is None:
            return None
        out = []
        for inst in self.instances:
            ep = inst.endpoint
            assert ep.signing is not None
            d = ep.signing.stats.as_dict()
            d["setup_signing_ignored"] = ep.setup_signing_ignored
            out.append(d)
        return out

    # ------------------------------------------------------------------ I/O
    def _udp_writer(self, u: socket.socket) -> Callable[[bytes], None]:
        def write(buf: bytes) -> None:
            with contextlib.suppress(OSError):  # nobody listening yet (ECONNREFUSED) is normal
                u.send(buf)

        return write

    def _tcp_writer(self, c: _TcpClient) -> Callable[[bytes], None]:
        def write(buf: bytes) -> None:
            if c.sock.fileno() < 0:
                return
            if len(c.outbuf) + len(buf) > MAX_TCP_OUTBUF:
                c.dropped_bytes += len(buf)  # peer not reading: drop whole messages
                return
            if not c.outbuf:
                try:
                    n = c.sock.send(buf)
                except (BlockingIOError, InterruptedError):
                    n = 0
                except OSError:
                    return  # reset; the read side will notice and drop the client
                if n == len(buf):
                    return
                buf = buf[n:]
                self.sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, ("tcp", c))
            c.outbuf += buf

        return write

    def _accept(self, inst: _Instance) -> None:
        try:
            sock, addr = inst.listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = _TcpClient(sock, inst)
        inst.client = c
        c.link = inst.endpoint.add_link(f"tcp:{addr[0]}:{addr[1]}", self._tcp_writer(c))
        self.sel.unregister(inst.listen)  # one client at a time, like SERIAL0
        self.sel.register(sock, selectors.EVENT_READ, ("tcp", c))

    def _drop_client(self, c: _TcpClient, reregister: bool = True) -> None:
        inst = c.inst
        if c.link is not None:
            inst.endpoint.remove_link(c.link)
        with contextlib.suppress(KeyError, ValueError):
            self.sel.unregister(c.sock)
        c.sock.close()
        inst.client = None
        if reregister:
            self.sel.register(inst.listen, selectors.EVENT_READ, ("listen", inst))

    def _on_tcp(self, c: _TcpClient, mask: int) -> None:
        if mask & selectors.EVENT_WRITE and c.outbuf:
            try:
                n = c.sock.send(c.outbuf)
                del c.outbuf[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._drop_client(c)
                return
            if not c.outbuf:
                self.sel.modify(c.sock, selectors.EVENT_READ, ("tcp", c))
        if mask & selectors.EVENT_READ:
            try:
                data = c.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop_client(c)
                return
            if not data:
                self._drop_client(c)
                return
            assert c.link is not None
            c.inst.endpoint.receive(c.link, data)

    def _on_udp(self, inst: _Instance) -> None:
        assert inst.udp is not None and inst.udp_link is not None
        for _ in range(64):
            try:
                data = inst.udp.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                if e.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue
                return
            inst.endpoint.receive(inst.udp_link, data)

    def poll_io(self, timeout_s: float) -> None:
        for key, mask in self.sel.select(timeout=max(timeout_s, 0.0)):
            kind, obj = key.data
            if kind == "listen":
                self._accept(obj)
            elif kind == "tcp":
                self._on_tcp(obj, mask)
            else:
                self._on_udp(obj)

    # ------------------------------------------------------------------ time
    def advance(self, sim_target_s: float) -> None:
        """Step every vehicle on the fixed physics step up to ``sim_target_s``."""
        lag = sim_target_s - self.sim_time_s
        self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
        if lag > MAX_CATCHUP_S:
            skip = lag - MAX_CATCHUP_S
            self.stats.slipped_s += skip
            sim_target_s -= skip
        dt = self.dt
        while self.sim_time_s + dt <= sim_target_s + 1e-12:
            for inst in self.instances:
                inst.vehicle.step(dt)
                inst.endpoint.tick()
            self.sim_time_s += dt
            self.stats.steps += 1

    def run(self, should_stop: Callable[[], bool], duration_s: float | None = None) -> None:
        """Serve until ``should_stop()`` is true (checked at least every 50 ms) or for
        ``duration_s`` wall seconds."""
        speed = self.cfg.speedup
        t0 = self.clock()
        slipped_before = self.stats.slipped_s
        while not should_stop():
            now = self.clock()
            if duration_s is not None and now - t0 >= duration_s:
                break
            self.stats.iterations += 1
            # simulated clock = speedup × wall time, minus what we had to give up
            target = (now - t0) * speed - (self.stats.slipped_s - slipped_before)
            self.advance(target)
            if now - self._last_save >= PARAM_SAVE_PERIOD_S:
                self._last_save = now
                self.save_dirty()
            wait = (self.sim_time_s + self.dt - target) / speed
            self.poll_io(min(wait, 0.05))

    def save_dirty(self) -> None:
        now = self.clock()
        for inst in self.instances:
            if inst.vehicle.params.dirty:
                inst.vehicle.params.save()
            if inst.endpoint.signing is not None:
                inst.endpoint.signing.save_if_due(now)
