"""Fixtures for sitl_mock tests: free port blocks, an in-process server on a thread, a
pymavlink client with bounded waits, and real ``sitl-mock`` subprocesses."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from sitl_mock.server import Server, ServerConfig


def free_port_block(instances: int = 1, attempts: int = 50) -> int:
    """A base port P such that P + 10·I is free for every I (checked by binding)."""
    for _ in range(attempts):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * (instances - 1) > 65535:
            continue
        ok = True
        for i in range(instances):
            with socket.socket() as t:
                try:
                    t.bind(("127.0.0.1", base + 10 * i))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free port block found")


@contextmanager
def running_server(cfg: ServerConfig) -> Iterator[Server]:
    srv = Server(cfg)
    srv.open()
    stop = threading.Event()
    th = threading.Thread(target=srv.run, args=(stop.is_set,), daemon=True)
    th.start()
    try:
        yield srv
    finally:
        stop.set()
        th.join(10)
        srv.close()
        assert not th.is_alive()


class Client:
    """A pymavlink TCP client with waits that always time out."""

    def __init__(self, port: int, source_system: int = 255, source_component: int = 190) -> None:
        self.m: Any = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{port}",
            source_system=source_system,
            source_component=source_component,
            retries=20,
        )
        self.target_system = 1

    def close(self) -> None:
        self.m.close()

    def drain(self) -> None:
        while self.m.recv_match(blocking=False) is not None:
            pass

    def wait(
        self,
        mtype: str | list[str],
        cond: Callable[[Any], bool] | None = None,
        timeout: float = 5.0,
    ) -> Any:
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {mtype} matching the condition within {timeout} s")
            msg = self.m.recv_match(type=mtype, blocking=True, timeout=min(left, 0.5))
            if msg is not None and (cond is None or cond(msg)):
                return msg

    def fresh(self, mtype: str, timeout: float = 5.0) -> Any:
        """The next ``mtype`` sent after this call (older buffered ones are discarded)."""
        self.drain()
        return self.wait(mtype, timeout=timeout)

    def heartbeat(self) -> Any:
        hb = self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
        self.target_system = hb.get_srcSystem()
        return hb

    def send_heartbeat(self) -> None:
        self.m.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def command(self, cmd: int, *params: float, timeout: float = 5.0) -> int:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.target_system, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout=timeout)
        return int(ack.result)

    def command_int(self, cmd: int, frame: int, *params: float, timeout: float = 5.0) -> int:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.m.mav.command_int_send(
            self.target_system,
            1,
            frame,
            cmd,
            0,
            0,
            p[0],
            p[1],
            p[2],
            p[3],
            int(p[4]),
            int(p[5]),
            p[6],
        )
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout=timeout)
        return int(ack.result)

    def set_param(self, name: str, value: float, attempts: int = 20) -> None:
        """PARAM_SET until the PARAM_VALUE echo shows ``value`` (works on lossy links)."""
        for _ in range(attempts):
            self.m.mav.param_set_send(
                self.target_system, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
            )
            try:
                self.wait(
                    "PARAM_VALUE",
                    lambda m: m.param_id == name and abs(m.param_value - value) < 1e-6,
                    timeout=0.3,
                )
                return
            except AssertionError:
                continue
        raise AssertionError(f"PARAM_SET {name}={value} never confirmed")

    def set_interval(self, msg_id: int, hz: float) -> int:
        us = -1 if hz < 0 else (0 if hz == 0 else 1e6 / hz)
        return self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)

    def set_mode(self, mode: int) -> int:
        return self.command(
            mavutil.mavlink.MAV_CMD_DO_SET_MODE,
            mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            mode,
        )

    def arm(self, timeout: float = 10.0) -> None:
        """Arm, retrying while the pre-arm checks still fail (EKF start)."""
        end = time.monotonic() + timeout
        while True:
            r = self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if r == 0:
                return
            if time.monotonic() > end:
                raise AssertionError(f"arming kept failing (result {r})")
            time.sleep(0.05)

    def local_position(self, timeout: float = 5.0) -> Any:
        return self.fresh("LOCAL_POSITION_NED", timeout)

    def accel(self, az_ned: float, ax: float = 0.0, ay: float = 0.0) -> None:
        self.m.mav.set_position_target_local_ned_send(
            0,
            self.target_system,
            1,
            mavutil.mavlink.MAV_FRAME_LOCAL_NED,
            3135,
            0,
            0,
            0,
            0,
            0,
            0,
            ax,
            ay,
            az_ned,
            0,
            0,
        )


@pytest.fixture
def connect() -> Iterator[Callable[..., Client]]:
    clients: list[Client] = []

    def factory(port: int, **kw: Any) -> Client:
        c = Client(port, **kw)
        clients.append(c)
        return c

    yield factory
    for c in clients:
        c.close()


class ServerFactory:
    """Starts in-process servers (speedup 5, 1 s ready delay unless told otherwise)."""

    def __init__(self) -> None:
        self._running: dict[int, Any] = {}

    def __call__(self, **kw: Any) -> Server:
        kw.setdefault("instances", 1)
        kw.setdefault("speedup", 5.0)
        kw.setdefault("ready_delay_s", 1.0)
        kw.setdefault("base_port", free_port_block(kw["instances"]))
        cm = running_server(ServerConfig(**kw))
        srv = cm.__enter__()
        self._running[id(srv)] = cm
        return srv

    def stop(self, srv: Server) -> None:
        cm = self._running.pop(id(srv), None)
        if cm is not None:
            cm.__exit__(None, None, None)

    def stop_all(self) -> None:
        for cm in reversed(list(self._running.values())):
            cm.__exit__(None, None, None)
        self._running.clear()


@pytest.fixture
def server() -> Iterator[ServerFactory]:
    f = ServerFactory()
    yield f
    f.stop_all()


def mock_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl_mock", *args]


class MockProcess:
    """A real ``sitl-mock`` subprocess; stopped with SIGTERM, then killed, by the fixture."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(
            mock_argv(*args),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, **(env or {})},
        )

    def wait_port(self, port: int, timeout: float = 15.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"sitl-mock exited early: {self.proc.communicate()}")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.05)
        raise AssertionError(f"port {port} never opened")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return int(self.proc.returncode)


@pytest.fixture
def mock_process() -> Iterator[Callable[..., MockProcess]]:
    procs: list[MockProcess] = []

    def factory(*args: str, env: dict[str, str] | None = None) -> MockProcess:
        p = MockProcess(list(args), env)
        procs.append(p)
        return p

    yield factory
    for p in procs:
        p.stop()
        for f in (p.proc.stdout, p.proc.stderr):
            if f is not None:
                f.close()


@pytest.fixture
def state_dir(tmp_path: Path) -> Path:
    return tmp_path / "state"
